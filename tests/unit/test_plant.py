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
