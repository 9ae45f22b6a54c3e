"""Designed model (eq. 15-16, 29) and the convergence conditions (eq. 33-35, Theorem 2)."""

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from trms_rt.control.design import (
    free_response,
    lifted_matrix,
    linear_model,
    lower_triangular_radius,
    markov_parameters,
    norm_optimal_gain,
    p_type_phi,
    q_filter_matrix,
    spectral_radius,
    two_norm,
)
from trms_rt.errors import DesignError


def test_discretisation_matches_integral():
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    assert np.allclose(m.A_hat, expm(m.A * 0.1))
    integral, _ = quad_vec(lambda s: expm(m.A * s) @ m.B, 0.0, 0.1)
    assert np.allclose(m.B_hat, integral, atol=1e-12)


def test_not_hurwitz_is_rejected():
    with pytest.raises(DesignError, match="not Hurwitz"):
        linear_model((-1.0, 4.0), (3.0, 4.0), 0.1)


def test_lifted_matrix_reproduces_simulation():
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    n = 40
    h = markov_parameters(m, n)
    rng = np.random.default_rng(0)
    mu = rng.standard_normal((n, 2))
    z0 = np.array([0.3, -0.2, 0.1, 0.0])
    z, y = z0.copy(), []
    for i in range(n):
        z = m.A_hat @ z + m.B_hat @ mu[i]
        y.append(m.C @ z)  # output i+1 pairs with input i (shift 1)
    y = np.array(y)
    free = free_response(m, z0, n)
    for a in range(2):
        assert np.allclose(free[:, a] + lifted_matrix(h[:, a]) @ mu[:, a], y[:, a])


@pytest.mark.parametrize("gain", [-50.0, 0.0, 1.0, 100.0, 400.0, 440.0, 500.0, 2000.0])
def test_theorem2_schur_iff_scalar_condition(gain):
    """ρ(Φ) < 1 ⇔ |1 − C B̂ K| < 1 for P-type (Φ of eq. 35 is block lower-triangular)."""
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    h = markov_parameters(m, 60)
    for a in range(2):
        phi = p_type_phi(lifted_matrix(h[:, a]), gain)
        cb = (m.C @ m.B_hat)[a, a]
        scalar = abs(1.0 - cb * gain)
        assert lower_triangular_radius(phi) == pytest.approx(scalar)
        assert spectral_radius(phi) == pytest.approx(scalar, rel=1e-6)
        assert (spectral_radius(phi) < 1.0) == (scalar < 1.0)


def test_p_type_schur_but_not_monotonic():
    """docs/design.md §2: a Schur Φ can still have ‖Φ‖₂ > 1 (transient growth)."""
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    phi = p_type_phi(lifted_matrix(markov_parameters(m, 300)[:, 0]), 100.0)
    assert spectral_radius(phi) < 1.0 < two_norm(phi)


def test_norm_optimal_error_map_is_contraction():
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    G = lifted_matrix(markov_parameters(m, 200)[:, 1])
    L = norm_optimal_gain(G, 1.0, 1e-4)
    assert two_norm(np.eye(200) - G @ L) < 1.0


def test_norm_optimal_zero_weight_samples_are_not_learned():
    m = linear_model((2.0, 4.0), (3.0, 4.0), 0.1)
    G = lifted_matrix(markov_parameters(m, 50)[:, 0])
    w = np.ones(50)
    w[:10] = 0.0
    L = norm_optimal_gain(G, w, 1e-4)
    assert np.allclose(L[:, :10], 0.0)


def test_q_filter_is_zero_phase_and_non_expansive():
    Q = q_filter_matrix(120, 3.0)
    assert np.allclose(Q, Q.T)
    assert two_norm(Q) <= 1.0 + 1e-12
    x = np.sin(np.arange(120) * 0.05)
    # a slow sine passes: Gaussian gain exp(-(0.05·3)²/2) = 0.989 at this frequency
    assert np.max(np.abs((Q @ x)[20:-20] - x[20:-20])) < 0.015
    assert np.array_equal(q_filter_matrix(10, 0.0), np.eye(10))


def test_a_split_q_filter_smooths_nothing_across_its_breaks():
    Q = q_filter_matrix(120, 3.0, breaks=(40, 80, 0, 120, 200))  # 0, n and beyond: no break
    assert np.array_equal(Q[:40, 40:], np.zeros((40, 80))) and np.array_equal(Q[40:80, 80:], np.zeros((40, 40)))
    assert np.allclose(Q, Q.T) and two_norm(Q) <= 1.0 + 1e-12
    assert np.allclose(Q[40:80, 40:80], q_filter_matrix(40, 3.0))  # each stretch is the filter of its length
    step = np.where(np.arange(120) >= 40, 1.0, 0.0)
    assert np.array_equal((Q @ step)[:40], np.zeros(40))  # the step does not leak before itself
    assert np.max(np.abs((q_filter_matrix(120, 3.0) @ step)[30:40])) > 0.1  # one filter does
    assert np.array_equal(q_filter_matrix(120, 3.0, ()), q_filter_matrix(120, 3.0))
