"""Actuator layer: torque command → rotor-speed target → motor voltage; pure.

τ_yaw = l_t F_h(ω_h) cos φ_v and τ_pitch = l_m F_v(ω_v) (eq. 7-10) are inverted
for the speed target; the target is rate-limited (without it the voltages go
bang-bang and limit-cycle, docs/design.md §7) and tracked by a proportional speed
loop on the tachometer around the rotor's steady-state voltage (an
acceleration feedforward was tried: it turns estimate noise into volts). The rotor model is the nominal one (Tastemirov et al. 2017); the
inner loop corrects its errors as part of the disturbance.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from trms_rt.control.model import RotorParameters, TrmsParameters, steady_speed_rad_s


class RotorGains(NamedTuple):
    """Constants of one rotor's actuator path."""

    arm_m: float
    linear_speed: float  # ω0 of the regularised inverse, rad/s
    k_pos: float
    k_neg: float
    omega_min: float
    omega_max: float
    speed_gain: float  # V·s/rad
    max_step: float  # rad/s per sample while |ω| falls (inf = no limit)
    max_rise: float  # rad/s per sample while |ω| rises
    reverse_scale: float  # both limits × this while the rotor turns backwards
    visc: float  # steady-voltage coefficients: V = visc ω + drag |ω| ω
    drag: float
    v_lim: float
    v_step: float  # V per sample the command may change (inf = no limit)
    ff_step: float = 0.0  # rad/s per sample of the reference's speed target (0 = no two-degree-of-freedom target)


def rotor_gains(
    r: RotorParameters,
    arm_m: float,
    speed_gain: float,
    rate_limit: float,
    v_lim: float,
    ts_s: float,
    linear_speed: float = 0.0,
    rise_limit: float = 0.0,
    reverse_scale: float = 1.0,
    voltage_rate_limit: float = 0.0,
    feedforward_rate_limit: float = 0.0,
) -> RotorGains:
    """Discrete constants of one rotor's voltage law (``voltage_rate_limit`` in V/s, 0 = off).

    ``feedforward_rate_limit`` (rad/s², 0 = off) turns on the two-degree-of-freedom target
    (:func:`reference_speed`).
    """
    k = r.resistance_ohm / (r.torque_constant * r.input_gain)
    w_max = steady_speed_rad_s(r, v_lim)
    return RotorGains(
        arm_m,
        linear_speed,
        r.thrust_pos,
        r.thrust_neg,
        -w_max,
        w_max,
        speed_gain,
        rate_limit * ts_s if rate_limit > 0 else math.inf,
        rise_limit * ts_s if rise_limit > 0 else math.inf,
        reverse_scale,
        r.viscous * k + r.back_emf / r.input_gain,
        r.drag * k,
        v_lim,
        voltage_rate_limit * ts_s if voltage_rate_limit > 0 else math.inf,
        feedforward_rate_limit * ts_s,
    )


def actuator_gains(
    p: TrmsParameters,
    speed_gain: tuple[float, float],
    rate_limit: tuple[float, float],
    v_lim: float,
    ts_s: float,
    linear_speed: tuple[float, float] = (0.0, 0.0),
    rise_limit: tuple[float, float] = (0.0, 0.0),
    reverse_scale: tuple[float, float] = (1.0, 1.0),
    voltage_rate_limit: tuple[float, float] = (0.0, 0.0),
    feedforward_rate_limit: tuple[float, float] = (0.0, 0.0),
) -> tuple[RotorGains, RotorGains]:
    """[tail, main] constants from the nominal model."""
    return (
        rotor_gains(
            p.tail,
            p.l_t,
            speed_gain[0],
            rate_limit[0],
            v_lim,
            ts_s,
            linear_speed[0],
            rise_limit[0],
            reverse_scale[0],
            voltage_rate_limit[0],
            feedforward_rate_limit[0],
        ),
        rotor_gains(
            p.main,
            p.l_m,
            speed_gain[1],
            rate_limit[1],
            v_lim,
            ts_s,
            linear_speed[1],
            rise_limit[1],
            reverse_scale[1],
            voltage_rate_limit[1],
            feedforward_rate_limit[1],
        ),
    )


def speed_target(g: RotorGains, torque_Nm: float, lever: float) -> tuple[float, bool]:
    """Rotor speed producing ``torque_Nm`` through lever arm ``lever`` (eq. 9-10 inverted), clamped.

    The inverse is regularised near zero: it inverts F = k (|ω| + ω0) ω, which
    is linear for |ω| ≪ ω0 and eq. 9-10 for |ω| ≫ ω0. The plain square root
    has infinite slope at zero thrust, so the tail, which holds yaw near zero
    thrust, turned every small torque change into a speed swing through zero
    and a limit cycle coupled through the rotor reactions (k_t, k_m).

    Returns the speed in rad/s and whether it was clamped to the reachable range.
    """
    force = torque_Nm / lever
    k = g.k_pos if force >= 0.0 else g.k_neg
    w0 = g.linear_speed
    mag = 0.5 * (math.sqrt(w0 * w0 + 4.0 * abs(force) / k) - w0)
    w = mag if force >= 0.0 else -mag
    if w > g.omega_max:
        return g.omega_max, True
    if w < g.omega_min:
        return g.omega_min, True
    return w, False


def reference_speed(g: RotorGains, torque_Nm: float, lever: float, previous: float) -> float:
    """The speed target of the torque on the learning reference, moved at most ``g.ff_step`` from ``previous``.

    The two-degree-of-freedom target: the feedforward part of the torque command (what the
    loop would command if the rig were on its learning reference) gets its own speed target,
    which a smooth, learned μ moves as fast as the rotor allows; the speed-rate limits of
    :func:`voltage` then act only on the feedback's deviation from it, which carries the
    estimate's noise that limit-cycles without them.
    """
    w, _ = speed_target(g, torque_Nm, lever)
    return min(max(w, previous - g.ff_step), previous + g.ff_step)


def voltage(
    g: RotorGains, target_prev: float, target: float, omega_meas: float, ts_s: float
) -> tuple[float, float, bool]:
    """Voltage that drives the rotor to the rate-limited ``target``.

    Returns
    -------
    (target_limited, voltage_V, saturated)
    """
    step = target - target_prev
    # |ω| rising spins the rotor up: its reaction torque on the other axis has the sign
    # of ω̇·ω, and the two directions are limited separately (docs/design.md §6)
    up = g.max_rise if step * target_prev > 0 or (target_prev == 0 and step != 0) else g.max_step
    if target_prev < 0.0:
        up *= g.reverse_scale  # reverse thrust is weaker: the same torque change needs a larger speed change
    if step > up:
        target = target_prev + up
    elif step < -up:
        target = target_prev - up
    u = g.visc * target + g.drag * abs(target) * target + g.speed_gain * (target - omega_meas)
    if u > g.v_lim:
        return target, g.v_lim, True
    if u < -g.v_lim:
        return target, -g.v_lim, True
    return target, u, False


def slew_voltage(g: RotorGains, previous_V: float, command_V: float) -> tuple[float, bool]:
    """``command_V`` moved at most ``g.v_step`` from ``previous_V``; and whether it was limited.

    A last guard on the command itself: the speed-target rate limits already keep
    normal commands slower, but a bad tachometer value or an estimate spike would
    otherwise swing the motor from −2.5 V to +2.5 V in one sample.
    """
    if command_V > previous_V + g.v_step:
        return previous_V + g.v_step, True
    if command_V < previous_V - g.v_step:
        return previous_V - g.v_step, True
    return command_V, False


def applied_torques(
    gains: tuple[RotorGains, RotorGains],
    omega_tail: float,
    omega_main: float,
    pitch_rad: float,
    linear_speed: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float]:
    """Propeller torques [yaw, pitch] in N·m implied by measured rotor speeds (eq. 7-10).

    The thrust is F = k (|ω| + ω0) ω with ``linear_speed`` ω0 [tail, main], rad/s: 0 gives
    eq. 9-10, the rotors' own ``linear_speed`` the map that :func:`speed_target` inverts.
    """
    t, m = gains
    w0_t, w0_m = linear_speed
    fh = (t.k_pos if omega_tail >= 0 else t.k_neg) * (abs(omega_tail) + w0_t) * omega_tail
    fv = (m.k_pos if omega_main >= 0 else m.k_neg) * (abs(omega_main) + w0_m) * omega_main
    return t.arm_m * fh * math.cos(pitch_rad), m.arm_m * fv
