"""Fixed-step plant integration and sensing."""

import math

import pytest

from trms_rt.config import PlantConfig
from trms_rt.control.model import (
    derive_parameters,
    gravity_torque,
    rest_pitch_rad,
    steady_voltage_V,
    thrust_inverse_rad_s,
)
from trms_rt.sim.plant import advance, measure, rest_state


def _run(params, s, cmd, seconds, rate=1000, ideal=False):
    sub = round(rate * 0.01)
    for _ in range(round(seconds / 0.01)):
        s = advance(params, s, cmd, cmd, 1.0 / rate, sub, 0, ideal)
    return s


def test_unpowered_rig_swings_about_rest_pitch(params):
    # ζ ≈ 0.009 with eq. 41's viscous friction: the beam still swings after a minute, about rest
    s = _run(params, rest_state(0.0, 0.3), (0.0, 0.0), 30.0)
    swing = []
    for _ in range(400):
        s = advance(params, s, (0.0, 0.0), (0.0, 0.0), 1e-3, 10, 0)
        swing.append(s.pitch)
    assert (max(swing) + min(swing)) / 2 == pytest.approx(rest_pitch_rad(params), abs=0.01)
    assert max(swing) - min(swing) < 0.9  # decaying from the 0.92 rad initial swing


def test_hover_voltage_holds_pitch(params):
    pitch = 0.2
    w = thrust_inverse_rad_s(gravity_torque(params, pitch) / params.l_m, params.main.thrust_pos, params.main.thrust_neg)
    u = steady_voltage_V(params.main, w)
    s = rest_state(0.0, pitch)._replace(omega_main=w)
    s = _run(params, s, (0.0, u), 2.0)
    assert s.pitch == pytest.approx(pitch, abs=1e-3)


def test_main_rotor_reaction_turns_yaw(params):
    s = _run(params, rest_state(0.0, 0.0), (0.0, 2.5), 0.5)
    assert s.omega_main > 50 and s.yaw_rate > 0.05  # k_m ω̇_v cos φ_v, docs/design.md §6


def test_integration_converges_with_rate(params):
    a = _run(params, rest_state(0.3, -0.2), (0.5, 1.2), 3.0, rate=1000)
    b = _run(params, rest_state(0.3, -0.2), (0.5, 1.2), 3.0, rate=10000)
    assert abs(b.pitch) < 1.5  # stayed in the rig's range
    assert a.pitch == pytest.approx(b.pitch, abs=5e-3)
    assert a.yaw == pytest.approx(b.yaw, abs=5e-3)


def test_inertia_scale_slows_the_fall():
    p1 = derive_parameters(PlantConfig())
    p2 = derive_parameters(PlantConfig(inertia_scale=1.3))
    a = _run(p1, rest_state(0.0, 0.3), (0.0, 0.0), 0.3)
    b = _run(p2, rest_state(0.0, 0.3), (0.0, 0.0), 0.3)
    assert 0.3 - b.pitch == pytest.approx((0.3 - a.pitch) / 1.3, rel=0.05)


def test_encoder_quantisation():
    res = 2 * math.pi / 4096
    m = measure(rest_state(0.1234567, -0.3), res, (0.0, 0.0, 0.5, -0.5))
    assert m.yaw / res == pytest.approx(round(m.yaw / res))
    assert abs(m.yaw - 0.1234567) <= res / 2
    assert m.omega_tail == 0.5 and m.omega_main == -0.5


# --------------------------------------------------------------------------- structural model error


def _rig(**structure):
    import dataclasses

    from trms_rt.config import StructureConfig

    cfg = PlantConfig(structure=dataclasses.replace(StructureConfig(), **structure))
    return derive_parameters(cfg)


def _integrate(p, command, periods, s=None, force_structured=False):
    import dataclasses

    from trms_rt.sim.plant import _advance_structured

    step = _advance_structured if force_structured else advance
    s = s or rest_state(0.0, -0.5)
    if force_structured:
        p = dataclasses.replace(p, structured=True)
    for _ in range(periods):
        s = step(p, s, command, command, 0.001, 10, 0)
    return s


def test_the_structured_loop_with_nothing_on_is_the_nominal_loop():
    """Two loops integrate the rig (the nominal one stays as fast as it was): they must agree."""
    p = derive_parameters(PlantConfig())
    a = _integrate(p, (1.5, 3.0), 300)
    b = _integrate(p, (1.5, 3.0), 300, force_structured=True)
    assert all(abs(x - y) <= 1e-9 * max(1.0, abs(x)) for x, y in zip(a[:9], b[:9])), (a, b)


def test_a_motor_lag_slows_the_rotors_response_to_a_step():
    nominal, lagged = _integrate(_rig(), (2.0, 4.0), 5), _integrate(_rig(motor_lag_s=(0.05, 0.05)), (2.0, 4.0), 5)
    assert 0 < lagged.omega_main < 0.8 * nominal.omega_main and 0 < lagged.omega_tail < 0.8 * nominal.omega_tail
    assert lagged.volts_main == pytest.approx(4.0 * (1 - (1 - 0.001 / 0.05) ** 50), rel=1e-6)  # 50 substeps


def test_another_thrust_curve_meets_the_model_at_its_match_speed_and_not_elsewhere():
    from trms_rt.sim.plant import _shaped, _structure_terms

    p = _rig(thrust_exponent=(1.7, 1.7), thrust_match_speed_rad_s=(150.0, 250.0))
    _, _, shape_t, shape_m = _structure_terms(p, 0.001)
    at = 250.0
    assert _shaped(at, at, 1.7, shape_m, 0.0) == pytest.approx(p.main.thrust_pos * at * at, rel=1e-12)
    low = 100.0
    assert _shaped(low, low, 1.7, shape_m, 0.0) > p.main.thrust_pos * low * low  # flatter: more thrust below
    assert _shaped(-low, low, 1.7, shape_t, 0.0) < 0  # reverse thrust keeps its sign


def test_the_main_rotors_drag_turns_the_beam_in_yaw_at_a_steady_speed():
    """At a steady main-rotor speed the model's reaction (k_m ω̇) is zero; a drag reaction is not."""
    w = 200.0
    at = rest_state(0.0, 0.0)._replace(omega_main=w)
    nominal_p, drag_p = _rig(), _rig(main_reaction_drag_Nm_s2=2e-7)
    u = (0.0, steady_voltage_V(nominal_p.main, w))
    nominal, drag = _integrate(nominal_p, u, 10, s=at), _integrate(drag_p, u, 10, s=at)
    assert abs(drag.yaw_rate - nominal.yaw_rate) > 20 * abs(nominal.yaw_rate) + 1e-3


def test_stribeck_friction_holds_the_beam_against_a_torque_that_moves_it_without():
    import dataclasses

    p = dataclasses.replace(derive_parameters(PlantConfig(actuator="ideal_torque")), cable_k=0.0, k_g=0.0)
    torque = (1.5 * p.fric_yaw_coul, 0.0)
    free = _integrate(p, torque, 200, s=rest_state(0.0, -0.5)._replace(yaw_rate=1e-6))
    sticky_p = dataclasses.replace(p, structure=_rig(stribeck_ratio=(3.0, 1.0)).structure, structured=True)
    sticky = _integrate(sticky_p, torque, 200, s=rest_state(0.0, -0.5)._replace(yaw_rate=1e-6))
    assert free.yaw > 10 * abs(sticky.yaw)


def test_a_turned_centre_of_mass_moves_the_rest_pitch():
    """At the model's rest pitch the turned beam is pulled down by the offset; 0.1 rad lower it is at rest."""
    nominal_p, turned_p = _rig(), _rig(pitch_offset_rad=0.1)
    rest = rest_pitch_rad(nominal_p)
    assert abs(_integrate(nominal_p, (0.0, 0.0), 1, s=rest_state(0.0, rest)).pitch_rate) < 1e-4
    pulled = _integrate(turned_p, (0.0, 0.0), 1, s=rest_state(0.0, rest)).pitch_rate
    at_new_rest = _integrate(turned_p, (0.0, 0.0), 1, s=rest_state(0.0, rest - 0.1)).pitch_rate
    assert pulled < -1e-3 and abs(at_new_rest) < 1e-4


def test_the_controller_never_sees_the_rigs_structure():
    import dataclasses

    from trms_rt.config import Config, StructureConfig
    from trms_rt.control.controller import controller_params

    rig = dataclasses.replace(PlantConfig(), structure=StructureConfig(motor_lag_s=(0.05, 0.05)))
    assert controller_params(Config()) == controller_params(dataclasses.replace(Config(), plant=rig))
