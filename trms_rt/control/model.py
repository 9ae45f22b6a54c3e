"""TRMS Euler-Lagrange model (paper eq. 1-11, 41-43) and rotor maps; pure functions.

Axis order everywhere: index 0 = yaw φ_h (tail rotor ω_h), index 1 = pitch φ_v
(main rotor ω_v).

Model choices (docs/design.md §8):

* gyroscopic torque ``yaw_rate`` (default): ``k_g F_v(ω_v) φ̇_h cos φ_v`` (Feedback
  manual form); ``paper_literal``: ``k_g F_v(ω_v) ω̇_h cos φ_v`` as printed;
* Coriolis ``christoffel`` (default): C derived from M, which agrees with eq. 5
  except entry (1,2), which then reads ``h (m_T1 l_T1 cos φ_v + m_T2 l_T2 sin φ_v) φ̇_v``;
  ``paper_literal`` uses eq. 5 as printed (no rate in (1,2));
* τ_d of eq. 11 restates terms already in eq. 7-8 and in M; the plant uses
  eq. 3-10 once, with τ_d = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trms_rt.config import PlantConfig, RotorConfig


@dataclass(frozen=True)
class RotorParameters:
    """One DC motor + propeller, with the thrust law of eq. 9-10."""

    resistance_ohm: float
    torque_constant: float
    back_emf: float
    input_gain: float
    inertia_kgm2: float
    viscous: float
    drag: float
    thrust_pos: float
    thrust_neg: float


@dataclass(frozen=True)
class StructureParameters:
    """The simulated rig's structural terms (:class:`~trms_rt.config.StructureConfig`); all off by default."""

    motor_lag_s: tuple[float, float] = (0.0, 0.0)  # [tail, main]
    thrust_exponent: tuple[float, float] = (2.0, 2.0)
    thrust_match_speed_rad_s: tuple[float, float] = (150.0, 250.0)
    main_reaction_drag: float = 0.0  # N·m·s²/rad²
    stribeck_ratio: tuple[float, float] = (1.0, 1.0)  # [yaw, pitch]
    stribeck_speed_rad_s: tuple[float, float] = (0.05, 0.05)
    pitch_offset_rad: float = 0.0

    @property
    def nominal(self) -> bool:
        """True when the rig has no structure beyond the model's."""
        return self == StructureParameters()


@dataclass(frozen=True)
class TrmsParameters:
    """Numbers the dynamics need, derived once from :class:`PlantConfig` (eq. 1, 43)."""

    J1: float
    J2: float
    J3: float
    m_T1: float
    m_T2: float
    l_T1: float
    l_T2: float
    h: float
    g: float
    l_t: float
    l_m: float
    k_g: float
    k_m: float
    k_t: float
    fric_yaw_visc: float
    fric_yaw_coul: float
    fric_pitch_visc: float
    fric_pitch_coul: float
    cable_k: float
    cable_offset: float
    tail: RotorParameters
    main: RotorParameters
    inertia_scale: float
    gyroscopic: str
    coriolis: str
    structure: StructureParameters = StructureParameters()
    structured: bool = False  # structure beyond the model's (not structure.nominal), decided once


def _rotor(
    r: RotorConfig, thrust_scale: float, inertia_scale: float = 1.0, reverse_scale: float = 1.0
) -> RotorParameters:
    return RotorParameters(
        r.resistance_ohm,
        r.torque_constant_Nm_per_A,
        r.back_emf_V_s_per_rad,
        r.input_gain,
        r.inertia_kgm2 * inertia_scale,
        r.viscous_Nm_s_per_rad,
        r.drag_Nm_s2_per_rad2,
        r.thrust_pos_N_s2_per_rad2 * thrust_scale,
        r.thrust_neg_N_s2_per_rad2 * thrust_scale * reverse_scale,
    )


def derive_parameters(c: PlantConfig) -> TrmsParameters:
    """Compute J1, J2, J3 (eq. 1) and m_T1, m_T2, l_T1, l_T2 (eq. 43) from the appendix table."""
    J1 = (
        (c.m_t_kg / 3 + c.m_tr_kg + c.m_ts_kg) * c.l_t_m**2
        + (c.m_m_kg / 3 + c.m_mr_kg + c.m_ms_kg) * c.l_m_m**2
        + c.m_ms_kg / 2 * c.r_ms_m**2
        + c.m_ts_kg * c.r_ts_m**2
    )
    J2 = c.m_b_kg / 3 * c.l_b_m**2 + c.m_cb_kg * c.l_cb_m**2
    J3 = c.m_h_kg / 3 * c.h_m**2
    m_T1 = c.m_t_kg + c.m_tr_kg + c.m_ts_kg + c.m_m_kg + c.m_mr_kg + c.m_ms_kg
    m_T2 = c.m_b_kg + c.m_cb_kg
    l_T1 = (
        (0.5 * c.m_m_kg + c.m_mr_kg + c.m_ms_kg) * c.l_m_m - (0.5 * c.m_t_kg + c.m_tr_kg + c.m_ts_kg) * c.l_t_m
    ) / m_T1
    l_T2 = (0.5 * c.m_b_kg * c.l_b_m + c.m_cb_kg * c.l_cb_m) / m_T2
    f = c.friction_scale
    st = c.structure
    structure = StructureParameters(
        st.motor_lag_s,
        st.thrust_exponent,
        st.thrust_match_speed_rad_s,
        st.main_reaction_drag_Nm_s2,
        st.stribeck_ratio,
        st.stribeck_speed_rad_s,
        st.pitch_offset_rad,
    )
    return TrmsParameters(
        J1=J1,
        J2=J2,
        J3=J3,
        m_T1=m_T1,
        m_T2=m_T2,
        l_T1=l_T1,
        l_T2=l_T2,
        h=c.h_m,
        g=c.g_m_s2,
        l_t=c.l_t_m,
        l_m=c.l_m_m,
        k_g=c.k_g,
        k_m=c.k_m,
        k_t=c.k_t,
        fric_yaw_visc=c.friction_yaw_viscous_Nm_s * f,
        fric_yaw_coul=c.friction_yaw_coulomb_Nm * f,
        fric_pitch_visc=c.friction_pitch_viscous_Nm_s * f,
        fric_pitch_coul=c.friction_pitch_coulomb_Nm * f,
        cable_k=c.cable_stiffness_Nm_per_rad,
        cable_offset=c.cable_offset_rad,
        tail=_rotor(c.tail_rotor, c.thrust_scale, c.rotor_inertia_scale, c.reverse_thrust_scale),
        main=_rotor(c.main_rotor, c.thrust_scale, c.rotor_inertia_scale, c.reverse_thrust_scale),
        inertia_scale=c.inertia_scale,
        gyroscopic=c.gyroscopic,
        coriolis=c.coriolis,
        structure=structure,
        structured=not structure.nominal,
    )


def inertia_matrix(p: TrmsParameters, pitch_rad: float) -> np.ndarray:
    """Generalised inertia M(φ, θ) of eq. 4, shape (2, 2), kg·m² (times ``inertia_scale``)."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    m11 = p.J1 * c * c + p.J2 * s * s + p.h**2 * (p.m_T1 + p.m_T2) + p.J3
    m12 = p.h * (p.m_T1 * p.l_T1 * s - p.m_T2 * p.l_T2 * c)
    inertia: np.ndarray = p.inertia_scale * np.array([[m11, m12], [m12, p.J1 + p.J2]])
    return inertia


def gravity_torque(p: TrmsParameters, pitch_rad: float) -> float:
    """Pitch entry of G(φ), eq. 6, N·m."""
    return p.g * (p.m_T1 * p.l_T1 * math.cos(pitch_rad) + p.m_T2 * p.l_T2 * math.sin(pitch_rad))


def rest_pitch_rad(p: TrmsParameters) -> float:
    """Pitch angle where gravity alone balances (zero thrust), rad: G_2(φ_v) = 0."""
    return math.atan2(-p.m_T1 * p.l_T1, p.m_T2 * p.l_T2)


def thrust_N(omega_rad_s: float, k_pos: float, k_neg: float) -> float:
    """Propeller thrust F(ω) of eq. 9-10, N."""
    return (k_pos if omega_rad_s >= 0.0 else k_neg) * abs(omega_rad_s) * omega_rad_s


def thrust_inverse_rad_s(force_N: float, k_pos: float, k_neg: float) -> float:
    """Rotor speed giving thrust ``force_N`` (inverse of eq. 9-10), rad/s."""
    if force_N >= 0.0:
        return math.sqrt(force_N / k_pos)
    return -math.sqrt(-force_N / k_neg)


def propeller_torques_Nm(
    p: TrmsParameters, omega_tail: float, omega_main: float, pitch_rad: float
) -> tuple[float, float]:
    """Torques of the two propellers on (yaw, pitch): τ_proph = l_t F_h cos φ_v, τ_propv = l_m F_v."""
    return (
        p.l_t * thrust_N(omega_tail, p.tail.thrust_pos, p.tail.thrust_neg) * math.cos(pitch_rad),
        p.l_m * thrust_N(omega_main, p.main.thrust_pos, p.main.thrust_neg),
    )


def rotor_acceleration(r: RotorParameters, voltage_V: float, omega_rad_s: float) -> float:
    """ω̇ of a rotor for input voltage ``voltage_V`` at speed ``omega_rad_s``, rad/s²."""
    current = (r.input_gain * voltage_V - r.back_emf * omega_rad_s) / r.resistance_ohm
    return (
        r.torque_constant * current - r.viscous * omega_rad_s - r.drag * abs(omega_rad_s) * omega_rad_s
    ) / r.inertia_kgm2


def steady_voltage_V(r: RotorParameters, omega_rad_s: float) -> float:
    """Input voltage that holds the rotor at ``omega_rad_s`` in steady state, V."""
    load = r.viscous * omega_rad_s + r.drag * abs(omega_rad_s) * omega_rad_s
    return (load * r.resistance_ohm / r.torque_constant + r.back_emf * omega_rad_s) / r.input_gain


def steady_speed_rad_s(r: RotorParameters, voltage_V: float) -> float:
    """Steady rotor speed for a constant ``voltage_V`` (inverse of :func:`steady_voltage_V`), rad/s."""
    sign = 1.0 if voltage_V >= 0 else -1.0
    a = r.drag
    b = r.viscous + r.torque_constant * r.back_emf / r.resistance_ohm
    c = r.torque_constant * r.input_gain * abs(voltage_V) / r.resistance_ohm
    return sign * (-b + math.sqrt(b * b + 4 * a * c)) / (2 * a) if a > 0 else sign * c / b
