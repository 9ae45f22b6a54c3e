"""Disturbance estimate (eq. 24) and compensator (eq. 14)."""

import numpy as np
import pytest

from trms_rt.control.estimator import compensate, estimate_axis, estimator_gains, initial_axis_state

G1, G2, TS = 4.0, 4.0, 0.01


def _eq15_plant_run(literal: bool, disturbance: float, steps: int = 1500, mu: float = 1.0):
    """A plant that already is eq. 15 (q̈ = −Γ1 q − Γ2 q̇ + τ' + φ), discretised so that the
    differences of eq. 20-21 are exact: q̇_i = (q_i − q_{i−1})/Ts, q̈_i = (q̇_i − q̇_{i−1})/Ts."""
    g = estimator_gains(G1, G2, 6.0, 0.0, TS, literal)
    s = initial_axis_state(0.0)
    q = qd = 0.0
    tau = 0.0
    phis, qs = [], []
    for _ in range(steps):
        # implicit step: q̈ = −Γ1 (q + Ts q̇ + Ts² q̈) − Γ2 (q̇ + Ts q̈) + τ + φ
        qdd = (-G1 * (q + TS * qd) - G2 * qd + tau + disturbance) / (1 + G2 * TS + G1 * TS * TS)
        qd += TS * qdd
        q += TS * qd
        s, phi, _ = estimate_axis(g, s, q, tau, mu)
        tau = compensate(mu, phi, 1.0)
        phis.append(phi)
        qs.append(q)
    return np.array(phis), np.array(qs)


def test_literal_estimator_is_exact_on_eq15_plant():
    phis, qs = _eq15_plant_run(literal=True, disturbance=0.0)
    assert np.allclose(phis[2:], 0.0, atol=1e-12)  # nothing to compensate
    assert qs[-1] == pytest.approx(1.0 / G1, rel=1e-6)  # and the loop is the designed model


def test_literal_estimator_recovers_a_constant_disturbance():
    phis, qs = _eq15_plant_run(literal=True, disturbance=-0.7)
    assert np.allclose(phis[3:], -0.7, atol=1e-9)
    assert qs[-1] == pytest.approx(1.0 / G1, rel=1e-6)  # disturbance fully rejected


def test_filtered_estimator_converges_to_the_disturbance():
    phis, qs = _eq15_plant_run(literal=False, disturbance=-0.7, steps=3000)
    assert phis[-1] == pytest.approx(-0.7, abs=0.02)
    assert qs[-1] == pytest.approx(1.0 / G1, abs=2e-3)


def test_compensator_is_eq14_with_input_gain():
    assert compensate(2.0, 0.5, 1.0) == 1.5  # M̄ = I: τ = μ − φ̂
    assert compensate(2.0, 0.5, 0.06) == pytest.approx(0.09)
