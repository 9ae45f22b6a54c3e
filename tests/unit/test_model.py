"""Plant model numbers from the appendix (eq. 1, 43) and the rotor maps."""

import math

import numpy as np
import pytest

from trms_rt.control.model import (
    gravity_torque,
    inertia_matrix,
    rest_pitch_rad,
    steady_speed_rad_s,
    steady_voltage_V,
    thrust_inverse_rad_s,
    thrust_N,
)


def test_J1_J2_from_the_appendix_table(params):
    # eq. 1 by hand: (m_t/3 + m_tr + m_ts) l_t² + (m_m/3 + m_mr + m_ms) l_m² + m_ms/2 r_ms² + m_ts r_ts²
    J1 = (
        (0.015 / 3 + 0.221 + 0.119) * 0.282**2
        + (0.014 / 3 + 0.236 + 0.219) * 0.246**2
        + 0.219 / 2 * 0.155**2
        + 0.119 * 0.1**2
    )
    J2 = 0.022 / 3 * 0.29**2 + 0.068 * 0.276**2
    assert pytest.approx(J1, rel=1e-12) == params.J1
    assert pytest.approx(J2, rel=1e-12) == params.J2
    assert pytest.approx(0.0591, abs=1e-4) == params.J1
    assert pytest.approx(0.00580, abs=1e-5) == params.J2


def test_inertia_matches_design_brief(params):
    M = inertia_matrix(params, 0.0)
    assert M[0, 0] == pytest.approx(0.062, abs=5e-4)
    assert M[1, 1] == pytest.approx(0.065, abs=5e-4)
    for pitch in np.linspace(-1.2, 1.2, 7):
        assert np.all(np.linalg.eigvalsh(inertia_matrix(params, pitch)) > 0)  # positive definite


def test_rest_pitch_with_zero_thrust(params):
    rest = rest_pitch_rad(params)
    assert rest == pytest.approx(-0.62, abs=0.005)
    assert gravity_torque(params, rest) == pytest.approx(0.0, abs=1e-12)
    # restoring: a little above rest gravity pulls down, a little below it pushes up
    assert gravity_torque(params, rest + 0.05) > 0 > gravity_torque(params, rest - 0.05)


@pytest.mark.parametrize("omega", [-400.0, -37.5, 0.0, 12.0, 250.0])
def test_thrust_inverse_round_trip(params, omega):
    r = params.tail
    f = thrust_N(omega, r.thrust_pos, r.thrust_neg)
    assert thrust_inverse_rad_s(f, r.thrust_pos, r.thrust_neg) == pytest.approx(omega, abs=1e-9)


def test_tail_thrust_asymmetry(params):
    r = params.tail
    w = steady_speed_rad_s(r, 2.5)
    forward = params.l_t * thrust_N(w, r.thrust_pos, r.thrust_neg)
    reverse = params.l_t * thrust_N(-w, r.thrust_pos, r.thrust_neg)
    assert forward == pytest.approx(0.095, abs=0.002)
    assert reverse == pytest.approx(-0.011, abs=0.001)  # docs/design.md §6: 8x weaker in reverse


@pytest.mark.parametrize("volts", [-2.5, -0.3, 0.0, 1.0, 2.5])
def test_steady_voltage_and_speed_are_inverse(params, volts):
    for r in (params.main, params.tail):
        assert steady_voltage_V(r, steady_speed_rad_s(r, volts)) == pytest.approx(volts, abs=1e-9)


def test_hover_speeds_are_reachable(params):
    w_max = steady_speed_rad_s(params.main, 2.5)
    for pitch in (-0.5, -0.4, 0.4):
        hover = math.sqrt(gravity_torque(params, pitch) / (params.l_m * params.main.thrust_pos))
        assert 0 < hover < w_max
