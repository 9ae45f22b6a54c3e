"""Fixed-step integration of the TRMS and its sensors; pure (state in, state out).

One call to :func:`advance` integrates one control period with a zero-order
hold on the actuator command, in ``substeps`` semi-implicit Euler steps
(>= 1 kHz). Written with plain floats: it runs 30 000 times per 30 s trial and
numpy's per-call overhead on 2-vectors would dominate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

from trms_rt.config import PlantConfig
from trms_rt.control.model import TrmsParameters
from trms_rt.signals import Measurement


class PlantState(NamedTuple):
    """Continuous state of the rig; angles rad, rates rad/s, rotor speeds rad/s, time s."""

    yaw: float
    pitch: float
    yaw_rate: float
    pitch_rate: float
    omega_tail: float
    omega_main: float
    omega_dot_tail: float
    omega_dot_main: float
    t: float
    volts_tail: float = 0.0  # the motor voltages behind structure.motor_lag_s, V (the command without it)
    volts_main: float = 0.0


def rest_state(yaw_rad: float, pitch_rad: float) -> PlantState:
    """The rig at rest at the given pose, rotors stopped."""
    return PlantState(yaw_rad, pitch_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _inertial(p: TrmsParameters) -> tuple[float, ...]:
    """The beam's inertia terms and both rotors' k_c, k_v, drag and inertia, in :func:`advance`'s order."""
    J1, J2, J3, h = p.J1, p.J2, p.J3, p.h
    sc = p.inertia_scale
    tr, mr = p.tail, p.main
    return (
        J1,
        J2,
        h,
        sc,
        p.m_T1 * p.l_T1,
        p.m_T2 * p.l_T2,
        h * h * (p.m_T1 + p.m_T2) + J3,
        sc * (J1 + J2),
        p.g,
        J2 - J1,
        tr.torque_constant * tr.input_gain / tr.resistance_ohm,
        tr.torque_constant * tr.back_emf / tr.resistance_ohm + tr.viscous,
        tr.drag,
        tr.inertia_kgm2,
        mr.torque_constant * mr.input_gain / mr.resistance_ohm,
        mr.torque_constant * mr.back_emf / mr.resistance_ohm + mr.viscous,
        mr.drag,
        mr.inertia_kgm2,
    )


def _coupling(p: TrmsParameters) -> tuple[Any, ...]:
    """Gyroscopic and Coriolis choices, arms, reaction and thrust coefficients, in :func:`advance`'s order."""
    tr, mr = p.tail, p.main
    return (
        p.gyroscopic == "yaw_rate",
        p.gyroscopic == "paper_literal",
        p.coriolis == "christoffel",
        p.l_t,
        p.l_m,
        p.k_m,
        p.k_t,
        p.k_g,
        tr.thrust_pos,
        tr.thrust_neg,
        mr.thrust_pos,
        mr.thrust_neg,
    )


def advance(
    p: TrmsParameters,
    s: PlantState,
    command_prev: tuple[float, float],
    command: tuple[float, float],
    dt_s: float,
    substeps: int,
    delay_substeps: int,
    ideal_torque: bool = False,
) -> PlantState:
    """Integrate one control period.

    Parameters
    ----------
    p : TrmsParameters
    s : PlantState
        State at the start of the period.
    command_prev, command : (float, float)
        [tail, main] motor voltages, V (or [yaw, pitch] torques, N·m, when
        ``ideal_torque``); ``command_prev`` still acts for the first
        ``delay_substeps`` substeps (transport delay).
    dt_s : float
        Substep, s.
    substeps : int
        Substeps per control period.

    Returns
    -------
    PlantState
        State at the end of the period.
    """
    if p.structured:  # a rig with structure the model lacks: its own loop, so that this one stays as fast
        return _advance_structured(p, s, command_prev, command, dt_s, substeps, delay_substeps, ideal_torque)
    cos, sin = math.cos, math.sin
    yaw, pitch, wy, wp, wt, wm, _, _, t, _, _ = s
    # locals: attribute lookups inside the loop cost as much as the arithmetic
    (J1, J2, h, sc, a1, a2, hh, m22, g, j21, t_kc, t_kv, t_b, t_J, m_kc, m_kv, m_b, m_J) = _inertial(p)
    (gyro_rate, gyro_paper, christoffel, l_t, l_m, k_m, k_t, k_g, t_kp, t_kn, m_kp, m_kn) = _coupling(p)
    fyv, fyc, fpv, fpc = p.fric_yaw_visc, p.fric_yaw_coul, p.fric_pitch_visc, p.fric_pitch_coul
    ck, c0 = p.cable_k, p.cable_offset
    wdt = wdm = 0.0
    for k in range(substeps):
        u0, u1 = command_prev if k < delay_substeps else command
        c, sn = cos(pitch), sin(pitch)
        if ideal_torque:
            tau_h, tau_v = u0, u1
            fv = 0.0
        else:
            awt = wt if wt >= 0.0 else -wt
            awm = wm if wm >= 0.0 else -wm
            wdt = (t_kc * u0 - t_kv * wt - t_b * awt * wt) / t_J
            wdm = (m_kc * u1 - m_kv * wm - m_b * awm * wm) / m_J
            wt += wdt * dt_s
            wm += wdm * dt_s
            fh = (t_kp if wt >= 0.0 else t_kn) * (wt if wt >= 0.0 else -wt) * wt
            fv = (m_kp if wm >= 0.0 else m_kn) * (wm if wm >= 0.0 else -wm) * wm
            tau_h = l_t * fh * c + k_m * wdm * c
            tau_v = l_m * fv + k_t * wdt
        if gyro_rate:
            tau_v += k_g * fv * wy * c
        elif gyro_paper:
            tau_v += k_g * fv * wdt * c
        # friction eq. 41 and cable eq. 42
        if wy > 0.0:
            tau_h -= fyv * wy + fyc
        elif wy < 0.0:
            tau_h -= fyv * wy - fyc
        if wp > 0.0:
            tau_v -= fpv * wp + fpc
        elif wp < 0.0:
            tau_v -= fpv * wp - fpc
        tau_h -= ck * (yaw + c0)
        # M q̈ = τ − C q̇ − G  (eq. 3-6)
        m11 = sc * (J1 * c * c + J2 * sn * sn + hh)
        m12 = sc * h * (a1 * sn - a2 * c)
        sc_cs = j21 * sn * c
        if christoffel:
            cq1 = sc * (2.0 * sc_cs * wp * wy + h * (a1 * c + a2 * sn) * wp * wp)
        else:
            cq1 = sc * (2.0 * sc_cs * wp * wy + h * a1 * c * wp)
        cq2 = -sc * sc_cs * wy * wy
        r1 = tau_h - cq1
        r2 = tau_v - cq2 - g * (a1 * c + a2 * sn)
        det = m11 * m22 - m12 * m12
        acc_y = (m22 * r1 - m12 * r2) / det
        acc_p = (m11 * r2 - m12 * r1) / det
        wy += acc_y * dt_s
        wp += acc_p * dt_s
        yaw += wy * dt_s
        pitch += wp * dt_s
    return PlantState(yaw, pitch, wy, wp, wt, wm, wdt, wdm, t + substeps * dt_s)


def _advance_structured(
    p: TrmsParameters,
    s: PlantState,
    command_prev: tuple[float, float],
    command: tuple[float, float],
    dt_s: float,
    substeps: int,
    delay_substeps: int,
    ideal_torque: bool = False,
) -> PlantState:
    """:func:`advance` with ``p.structure``'s terms (motor lag, thrust curve, reaction drag, Stribeck, offset)."""
    cos, sin = math.cos, math.sin
    yaw, pitch, wy, wp, wt, wm, _, _, t, vt, vm = s
    # locals: attribute lookups inside the loop cost as much as the arithmetic
    (J1, J2, h, sc, a1, a2, hh, m22, g, j21, t_kc, t_kv, t_b, t_J, m_kc, m_kv, m_b, m_J) = _inertial(p)
    (gyro_rate, gyro_paper, christoffel, l_t, l_m, k_m, k_t, k_g, t_kp, t_kn, m_kp, m_kn) = _coupling(p)
    fyv, fyc, fpv, fpc = p.fric_yaw_visc, p.fric_yaw_coul, p.fric_pitch_visc, p.fric_pitch_coul
    ck, c0 = p.cable_k, p.cable_offset
    st = p.structure
    lag_t, lag_m, shape_t, shape_m = _structure_terms(p, dt_s)
    n_t, n_m = st.thrust_exponent
    k_rd, (sr_y, sr_p), (sv_y, sv_p) = st.main_reaction_drag, st.stribeck_ratio, st.stribeck_speed_rad_s
    c_off, s_off = cos(st.pitch_offset_rad), sin(st.pitch_offset_rad)
    wdt = wdm = 0.0
    for k in range(substeps):
        u0, u1 = command_prev if k < delay_substeps else command
        c, sn = cos(pitch), sin(pitch)
        if ideal_torque:
            tau_h, tau_v = u0, u1
            fv = 0.0
        else:
            vt += (u0 - vt) * lag_t  # the motor's own lag: the voltage the windings see follows the command
            vm += (u1 - vm) * lag_m
            u0, u1 = vt, vm
            awt = wt if wt >= 0.0 else -wt
            awm = wm if wm >= 0.0 else -wm
            wdt = (t_kc * u0 - t_kv * wt - t_b * awt * wt) / t_J
            wdm = (m_kc * u1 - m_kv * wm - m_b * awm * wm) / m_J
            wt += wdt * dt_s
            wm += wdm * dt_s
            awt = wt if wt >= 0.0 else -wt
            awm = wm if wm >= 0.0 else -wm
            fh = _shaped(wt, awt, n_t, shape_t, (t_kp if wt >= 0.0 else t_kn) * awt * wt)  # another thrust curve
            fv = _shaped(wm, awm, n_m, shape_m, (m_kp if wm >= 0.0 else m_kn) * awm * wm)
            tau_h = l_t * fh * c + k_m * wdm * c + k_rd * awm * wm * c  # the main rotor's drag reacts on yaw
            tau_v = l_m * fv + k_t * wdt
        if gyro_rate:
            tau_v += k_g * fv * wy * c
        elif gyro_paper:
            tau_v += k_g * fv * wdt * c
        # friction eq. 41 (Stribeck: more at rest) and cable eq. 42
        fyc_k = fyc * (1.0 + (sr_y - 1.0) * math.exp(-((wy / sv_y) ** 2)))
        fpc_k = fpc * (1.0 + (sr_p - 1.0) * math.exp(-((wp / sv_p) ** 2)))
        if wy > 0.0:
            tau_h -= fyv * wy + fyc_k
        elif wy < 0.0:
            tau_h -= fyv * wy - fyc_k
        if wp > 0.0:
            tau_v -= fpv * wp + fpc_k
        elif wp < 0.0:
            tau_v -= fpv * wp - fpc_k
        tau_h -= ck * (yaw + c0)
        # M q̈ = τ − C q̇ − G  (eq. 3-6)
        m11 = sc * (J1 * c * c + J2 * sn * sn + hh)
        m12 = sc * h * (a1 * sn - a2 * c)
        sc_cs = j21 * sn * c
        if christoffel:
            cq1 = sc * (2.0 * sc_cs * wp * wy + h * (a1 * c + a2 * sn) * wp * wp)
        else:
            cq1 = sc * (2.0 * sc_cs * wp * wy + h * a1 * c * wp)
        cq2 = -sc * sc_cs * wy * wy
        r1 = tau_h - cq1
        # the centre of mass turned by pitch_offset_rad: cos(θ+δ), sin(θ+δ)
        r2 = tau_v - cq2 - g * (a1 * (c * c_off - sn * s_off) + a2 * (sn * c_off + c * s_off))
        det = m11 * m22 - m12 * m12
        acc_y = (m22 * r1 - m12 * r2) / det
        acc_p = (m11 * r2 - m12 * r1) / det
        wy += acc_y * dt_s
        wp += acc_p * dt_s
        yaw += wy * dt_s
        pitch += wp * dt_s
    return PlantState(yaw, pitch, wy, wp, wt, wm, wdt, wdm, t + substeps * dt_s, vt, vm)


def _shaped(w: float, aw: float, n: float, gains: tuple[float, float], nominal: float) -> float:
    """Thrust k_ref |ω|^n (signed), or ``nominal`` for the model's exponent 2."""
    if n == 2.0:
        return nominal
    return (gains[0] if w >= 0.0 else -gains[1]) * math.pow(aw, n)


def _structure_terms(p: TrmsParameters, dt_s: float) -> tuple[float, float, tuple[float, float], tuple[float, float]]:
    """Per-substep factors of the structural terms: the motors' lag step [tail, main] and the thrust-curve
    gains (forward, reverse) of each rotor, so that k ω_ref^(2−n) |ω|^n meets k ω|ω| at ω_ref."""
    st = p.structure
    lags = [min(1.0, dt_s / tau) if tau > 0 else 1.0 for tau in st.motor_lag_s]
    shapes = [
        (rotor.thrust_pos * w_ref ** (2.0 - n), rotor.thrust_neg * w_ref ** (2.0 - n))
        for rotor, n, w_ref in zip((p.tail, p.main), st.thrust_exponent, st.thrust_match_speed_rad_s)
    ]
    return lags[0], lags[1], shapes[0], shapes[1]


def measure(s: PlantState, angle_resolution_rad: float, noise: Sequence[float]) -> Measurement:
    """Encoder and tachometer readings of state ``s``.

    Parameters
    ----------
    angle_resolution_rad : float
        One encoder count, rad (0 = no quantisation).
    noise : 4 floats
        Additive noise already scaled: [yaw_rad, pitch_rad, tail_rad_s, main_rad_s].
    """
    yaw, pitch = s.yaw + noise[0], s.pitch + noise[1]
    if angle_resolution_rad > 0.0:
        yaw = round(yaw / angle_resolution_rad) * angle_resolution_rad
        pitch = round(pitch / angle_resolution_rad) * angle_resolution_rad
    return Measurement(yaw, pitch, s.omega_tail + noise[2], s.omega_main + noise[3])


def angle_resolution_rad(c: PlantConfig) -> float:
    """Encoder resolution from the config, rad per count (0 = none)."""
    n = c.sensing.encoder_counts_per_rev
    return 2.0 * math.pi / n if n > 0 else 0.0
