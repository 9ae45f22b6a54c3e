"""The inner-loop controller: estimator + compensator + actuator layer; pure.

The controller is the only holder of their state. The ILC feedforward μ is an
input of every step (the trial runner owns the learning); see :mod:`trms_rt.control.ilc`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

from trms_rt.config import Config, PlantConfig, StructureConfig
from trms_rt.control.actuator import (
    RotorGains,
    actuator_gains,
    applied_torques,
    reference_speed,
    slew_voltage,
    speed_target,
    voltage,
)
from trms_rt.control.estimator import (
    AxisEstimatorState,
    EstimatorGains,
    compensate,
    estimate_axis,
    estimator_gains,
    initial_axis_state,
)
from trms_rt.control.model import derive_parameters
from trms_rt.signals import Measurement


class ControllerParams(NamedTuple):
    """Everything constant during a run, derived once from the config (nominal model only)."""

    estimator: tuple[EstimatorGains, EstimatorGains]
    input_gain: tuple[float, float]
    rotors: tuple[RotorGains, RotorGains]
    torque_output: bool
    measured_torque: bool
    applied_linear_speed: tuple[float, float]  # ω0 [tail, main] of the thrust map φ̂ counts; 0 = eq. 9-10
    reaction_gains: tuple[float, float]  # (k_m on yaw, k_t on pitch) counted as applied torque, else 0
    ts: float


class ControllerState(NamedTuple):
    """Memory carried from one 100 Hz step to the next."""

    yaw: AxisEstimatorState
    pitch: AxisEstimatorState
    speed_target: tuple[float, float]  # [tail, main] rad/s
    torque_cmd: tuple[float, float]  # last [yaw, pitch] torque command, N·m
    rotor_speed: tuple[float, float]  # last measured [tail, main] rad/s
    voltage: tuple[float, float] = (0.0, 0.0)  # last [tail, main] command, V
    reference_speed: tuple[float, float] | None = None  # last two-degree-of-freedom target [tail, main], rad/s
    reference_disturbance: tuple[float, float] | None = None  # d̂ low-passed once more [yaw, pitch], rad/s²


class ReferenceSample(NamedTuple):
    """The learning reference at one sample: what the two-degree-of-freedom target is computed on."""

    angle_rad: tuple[float, float]  # [yaw, pitch]
    rate_rad_s: tuple[float, float]  # [yaw, pitch]


class ControlOutput(NamedTuple):
    """One step's result, also what gets logged."""

    command: tuple[float, float]  # [tail, main] V, or [yaw, pitch] N·m in torque mode
    torque_cmd: tuple[float, float]  # N·m
    disturbance_estimate: tuple[float, float]  # φ̂, rad/s²
    rate: tuple[float, float]  # rad/s
    saturated: tuple[bool, bool]


def nominal_plant(plant: PlantConfig) -> PlantConfig:
    """``plant`` without its robustness knobs: what the rig may differ by, and the controller must not know."""
    return dataclasses.replace(
        plant,
        inertia_scale=1.0,
        thrust_scale=1.0,
        friction_scale=1.0,
        rotor_inertia_scale=1.0,
        reverse_thrust_scale=1.0,
        structure=StructureConfig(),
    )


def controller_params(cfg: Config) -> ControllerParams:
    """Build the controller's constants from the *nominal* plant (robustness scales ignored)."""
    nominal = derive_parameters(nominal_plant(cfg.plant))
    c, e, a = cfg.control, cfg.control.estimator, cfg.control.actuator
    literal = e.mode == "paper_literal"
    est = (
        estimator_gains(
            c.gamma1[0], c.gamma2[0], e.rate_filter_hz[0], e.disturbance_filter_hz[0], c.sample_time_s, literal
        ),
        estimator_gains(
            c.gamma1[1], c.gamma2[1], e.rate_filter_hz[1], e.disturbance_filter_hz[1], c.sample_time_s, literal
        ),
    )
    rotors = actuator_gains(
        nominal,
        a.speed_gain_V_s_per_rad,
        a.speed_rate_limit_rad_s2,
        a.voltage_limit_V,
        c.sample_time_s,
        a.thrust_linear_speed_rad_s,
        a.speed_rise_rate_limit_rad_s2,
        a.reverse_rate_scale,
        a.voltage_rate_limit_V_s,
        a.feedforward_rate_limit_rad_s2,
    )
    # an axis whose estimate may not cancel the other rotor's reaction counts it as applied torque
    reactions = (
        0.0 if e.reaction_compensation == "both" else nominal.k_m,
        0.0 if e.reaction_compensation in ("pitch", "both") else nominal.k_t,
    )
    return ControllerParams(
        est,
        c.input_gain_kgm2,
        rotors,
        a.output == "torque",
        e.applied_torque in ("measured", "measured_regularised"),
        a.thrust_linear_speed_rad_s if e.applied_torque == "measured_regularised" else (0.0, 0.0),
        reactions,
        c.sample_time_s,
    )


def initial_controller_state(meas: Measurement) -> ControllerState:
    """Controller memory at the start of a run, from the first measurement."""
    return ControllerState(
        initial_axis_state(meas.yaw),
        initial_axis_state(meas.pitch),
        (meas.omega_tail, meas.omega_main),
        (0.0, 0.0),
        (meas.omega_tail, meas.omega_main),
    )


def controller_step(
    p: ControllerParams,
    s: ControllerState,
    m: Measurement,
    feedforward: tuple[float, float],
    reference: ReferenceSample | None = None,
) -> tuple[ControllerState, ControlOutput]:
    """One inner-loop step: estimate φ̂ (eq. 24), compensate (eq. 14), map to voltages.

    Parameters
    ----------
    m : Measurement
        Encoder angles (rad) and tachometer speeds (rad/s) of this sample.
    feedforward : (float, float)
        ILC feedforward μ_k(i) [yaw, pitch], rad/s².
    reference : ReferenceSample, optional
        The learning reference at this sample; a rotor with a two-degree-of-freedom target
        (``control.actuator.feedforward_rate_limit_rad_s2``) uses it, without it every target is
        rate-limited whole.
    """
    mg_y, mg_p = p.input_gain
    if p.torque_output:
        applied = s.torque_cmd
    elif p.measured_torque:
        applied = applied_torques(p.rotors, m.omega_tail, m.omega_main, m.pitch, p.applied_linear_speed)
    else:
        applied = s.torque_cmd
    k_m, k_t = p.reaction_gains
    if k_m or k_t:
        # A rotor reaction (k_m ω̇_v cos φ_v on yaw, k_t ω̇_h on pitch) counted as applied torque
        # is not cancelled by that axis' loop. Cancelling both closed a k_m·k_t loop through the
        # two rotors that limit-cycled; the weak tail must not fight the main rotor's reaction.
        wdot_t = (m.omega_tail - s.rotor_speed[0]) / p.ts
        wdot_m = (m.omega_main - s.rotor_speed[1]) / p.ts
        applied = (applied[0] + k_m * wdot_m * math.cos(m.pitch), applied[1] + k_t * wdot_t)
    ey, phi_y, rate_y = estimate_axis(p.estimator[0], s.yaw, m.yaw, applied[0] / mg_y, feedforward[0])
    ep, phi_p, rate_p = estimate_axis(p.estimator[1], s.pitch, m.pitch, applied[1] / mg_p, feedforward[1])
    tau_y = compensate(feedforward[0], phi_y, mg_y)
    tau_p = compensate(feedforward[1], phi_p, mg_p)
    if p.torque_output:
        out = ControlOutput((tau_y, tau_p), (tau_y, tau_p), (phi_y, phi_p), (rate_y, rate_p), (False, False))
        return ControllerState(ey, ep, s.speed_target, (tau_y, tau_p), s.rotor_speed), out
    tail, main = p.rotors
    cos_p = max(math.cos(m.pitch), 0.2)  # the tail lever vanishes near ±90°, never reached on the rig
    lever_t, lever_m = tail.arm_m * cos_p, main.arm_m
    w_t, clamp_t = speed_target(tail, tau_y, lever_t)
    w_m, clamp_m = speed_target(main, tau_p, lever_m)
    prev_t, prev_m = s.speed_target
    ref_t, ref_m = s.reference_speed if s.reference_speed is not None else s.speed_target
    slow = None
    if tail.ff_step or main.ff_step:
        g_y, g_p = p.estimator
        # d̂ = φ̂ − Γ1 q − Γ2 q̇, low-passed once more for the reference target: a loop closed through the
        # estimate (the two rotors' reactions on a rig heavier or lighter than M̄) must stay on the rate-limited path
        dist = (phi_y - g_y.gamma1 * m.yaw - g_y.gamma2 * rate_y, phi_p - g_p.gamma1 * m.pitch - g_p.gamma2 * rate_p)
        slow = s.reference_disturbance if s.reference_disturbance is not None else dist
        slow = (slow[0] + g_y.dist_alpha * (dist[0] - slow[0]), slow[1] + g_p.dist_alpha * (dist[1] - slow[1]))
        if reference is not None:
            (r_y, r_p), (rd_y, rd_p) = reference
            if tail.ff_step:
                prev_t, ref_t = _reference_target(
                    tail, g_y, mg_y, feedforward[0], r_y, rd_y, slow[0], lever_t, prev_t, ref_t
                )
            if main.ff_step:
                prev_m, ref_m = _reference_target(
                    main, g_p, mg_p, feedforward[1], r_p, rd_p, slow[1], lever_m, prev_m, ref_m
                )
    w_t, u_t, sat_t = voltage(tail, prev_t, w_t, m.omega_tail, p.ts)
    w_m, u_m, sat_m = voltage(main, prev_m, w_m, m.omega_main, p.ts)
    # a rotor without a reference target this sample carries its whole target: a later one starts from it
    if reference is None or not tail.ff_step:
        ref_t = w_t
    if reference is None or not main.ff_step:
        ref_m = w_m
    u_t, slew_t = slew_voltage(tail, s.voltage[0], u_t)
    u_m, slew_m = slew_voltage(main, s.voltage[1], u_m)
    out = ControlOutput(
        (u_t, u_m),
        (tau_y, tau_p),
        (phi_y, phi_p),
        (rate_y, rate_p),
        (sat_t or clamp_t or slew_t, sat_m or clamp_m or slew_m),
    )
    return ControllerState(
        ey, ep, (w_t, w_m), (tau_y, tau_p), (m.omega_tail, m.omega_main), (u_t, u_m), (ref_t, ref_m), slow
    ), out


def _reference_target(
    g: RotorGains,
    est: EstimatorGains,
    input_gain: float,
    mu: float,
    r: float,
    r_rate: float,
    slow_disturbance: float,
    lever: float,
    target_prev: float,
    reference_prev: float,
) -> tuple[float, float]:
    """One rotor's two-degree-of-freedom step: (previous target shifted by ω_ff's move, new ω_ff), rad/s.

    ω_ff comes from the torque the loop would command on the reference, M̄ (μ − Γ1 r − Γ2 ṙ − d̂');
    shifting the previous target by its move makes :func:`voltage`'s rate limit act on w − ω_ff alone.
    """
    tau_ff = input_gain * (mu - est.gamma1 * r - est.gamma2 * r_rate - slow_disturbance)
    new = reference_speed(g, tau_ff, lever, reference_prev)
    return target_prev + new - reference_prev, new
