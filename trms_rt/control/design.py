"""The designed linear model (eq. 15-16, 29) and the ILC convergence conditions (eq. 33-35).

Pure numpy/scipy. Γ1, Γ2 are diagonal, so the designed model is two
decoupled SISO double-integrator loops; lifted matrices are built per axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from trms_rt.errors import DesignError


@dataclass(frozen=True)
class LinearModel:
    """ż = A z + B μ, y = C z (eq. 15-16) and its discretisation at ``period_s`` (eq. 29)."""

    A: np.ndarray  # (4, 4)
    B: np.ndarray  # (4, 2)
    C: np.ndarray  # (2, 4)
    A_hat: np.ndarray  # (4, 4) e^{A T}
    B_hat: np.ndarray  # (4, 2) ∫_0^T e^{A s} B ds
    period_s: float


def linear_model(gamma1: tuple[float, float], gamma2: tuple[float, float], period_s: float) -> LinearModel:
    """Build A, B, C of eq. 16 and Â, B̂ of eq. 29 (zero-order hold over ``period_s``).

    Raises
    ------
    DesignError
        If A is not Hurwitz.
    """
    I2, Z2 = np.eye(2), np.zeros((2, 2))
    A = np.block([[Z2, I2], [-np.diag(gamma1), -np.diag(gamma2)]])
    B = np.vstack([Z2, I2])
    C = np.hstack([I2, Z2])
    eig = np.linalg.eigvals(A)
    if np.max(eig.real) >= 0.0:
        raise DesignError(f"control.gamma1/gamma2: A has eigenvalues {eig}, not Hurwitz; choose positive Γ1 and Γ2")
    aug = np.zeros((6, 6))
    aug[:4, :4], aug[:4, 4:] = A, B
    e = expm(aug * period_s)
    return LinearModel(A, B, C, e[:4, :4], e[:4, 4:], period_s)


def markov_parameters(m: LinearModel, n: int, shift: int = 1) -> np.ndarray:
    """h_j = C Â^{j+shift-1} B̂ for j = 0..n-1, per axis; shape (n, 2).

    With ``shift = 1`` the output sample i+1 is paired with the input sample i,
    which is the pairing of eq. 33-35 (diagonal I − C B̂ K).
    """
    h = np.zeros((n, 2))
    x = np.linalg.matrix_power(m.A_hat, shift - 1) @ m.B_hat
    for j in range(n):
        h[j] = np.diag(m.C @ x)
        x = m.A_hat @ x
    return h


def lifted_matrix(h_axis: np.ndarray) -> np.ndarray:
    """Lower-triangular Toeplitz lifted system matrix G (n, n) from one axis' Markov parameters."""
    n = len(h_axis)
    idx = np.arange(n)
    diff = idx[:, None] - idx[None, :]
    return np.where(diff >= 0, h_axis[np.clip(diff, 0, n - 1)], 0.0)


def free_response(m: LinearModel, z0: np.ndarray, n: int, shift: int = 1) -> np.ndarray:
    """Output of the designed model from state ``z0`` with μ = 0 at samples shift..n+shift-1; (n, 2)."""
    y = np.zeros((n, 2))
    z = np.linalg.matrix_power(m.A_hat, shift) @ z0
    for j in range(n):
        y[j] = m.C @ z
        z = m.A_hat @ z
    return y


def q_filter_matrix(n: int, sigma_samples: float, breaks: Sequence[int] = ()) -> np.ndarray:
    """Zero-phase Gaussian Q-filter as a symmetric (n, n) matrix with ‖Q‖₂ ≤ 1 (identity if σ = 0).

    Symmetric normalisation D^{-1/2} K D^{-1/2} keeps it zero-phase at the edges. With ``breaks``
    (sample indices) it is block-diagonal: each stretch between two breaks is filtered on its own,
    so nothing after a break is smoothed into the samples before it (nor the other way).
    """
    if sigma_samples < 1e-3:  # narrower than a thousandth of a sample: the identity (and no overflow)
        return np.eye(n)
    edges = [0, *sorted({int(b) for b in breaks if 0 < b < n}), n]
    q = np.zeros((n, n))
    for first, end in zip(edges, edges[1:]):
        idx = np.arange(end - first)
        k = np.exp(-0.5 * ((idx[:, None] - idx[None, :]) / sigma_samples) ** 2)
        d = 1.0 / np.sqrt(k.sum(axis=1))
        q[first:end, first:end] = k * d[:, None] * d[None, :]
    return q


def p_type_phi(G: np.ndarray, gain: float) -> np.ndarray:
    """Φ = I − G K of eq. 35 for one axis (P-type, eq. 30)."""
    phi: np.ndarray = np.eye(len(G)) - gain * G
    return phi


def norm_optimal_gain(G: np.ndarray, error_weight: float | np.ndarray, change_weight: float) -> np.ndarray:
    """L = (Gᵀ Q G + S)⁻¹ Gᵀ Q of norm-optimal ILC (Amann, Owens, Rogers 1996), shape (n, n).

    ``error_weight`` is Q's diagonal: a scalar, or one weight per error sample (n,).
    """
    n = len(G)
    q = np.broadcast_to(np.asarray(error_weight, dtype=float), (n,))
    gtq = G.T * q[None, :]
    return np.linalg.solve(gtq @ G + change_weight * np.eye(n), gtq)


def spectral_radius(M: np.ndarray) -> float:
    """max |eig(M)|."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def two_norm(M: np.ndarray) -> float:
    """Largest singular value of M."""
    return float(np.linalg.norm(M, 2))


def lower_triangular_radius(M: np.ndarray) -> float:
    """Spectral radius of a lower-triangular matrix (its largest |diagonal| entry)."""
    return float(np.max(np.abs(np.diag(M))))
