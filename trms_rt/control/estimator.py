"""Model-free disturbance estimate (eq. 24) and compensator (eq. 14); pure, per axis.

Two modes:

* ``paper_literal``: eq. 24 exactly, rates and accelerations by first
  differences, applied torque taken as μ_i − φ̂_{i−1}:
  φ̂_i = q̈_i + Γ1 q_i + Γ2 q̇_i − (μ_i − φ̂_{i−1}).
* ``filtered`` (default, docs/design.md §3, §7): a 2nd-order state-variable
  filter H(s) = ω_f² / (s² + √2 ω_f s + ω_f²) gives q̇ and q̈ from quantised
  angles; the applied torque (from measured rotor speed) passes through the
  same H so that the estimate d̂ = H(q̈ − τ') is aligned in time; d̂ is then
  low-passed once more. φ̂ = Γ1 q + Γ2 q̇ + d̂, which is eq. 24 with filters.

The compensator with nominal input gain M̄ (docs/design.md §1) is
τ = M̄ (μ − φ̂); M̄ = I reproduces eq. 14.
"""

from __future__ import annotations

import math
from typing import NamedTuple

SQRT2 = math.sqrt(2.0)


class AxisEstimatorState(NamedTuple):
    """Filter memory of one axis."""

    angle_f: float  # filtered angle, rad
    rate_f: float  # filtered rate, rad/s
    torque_f: float  # H-filtered normalised applied torque, rad/s²
    torque_fd: float  # its derivative
    disturbance: float  # d̂ after the extra low-pass, rad/s²
    prev_angle: float  # paper mode: q_{i-1}
    prev_rate: float  # paper mode: q̇_{i-1}
    prev_phi: float  # φ̂_{i-1}
    started: bool


class EstimatorGains(NamedTuple):
    """Per-axis constants of the estimator."""

    gamma1: float
    gamma2: float
    omega_f: float  # rad/s
    dist_alpha: float  # 1st-order low-pass coefficient in (0, 1]; 1 = off
    ts: float
    literal: bool


def estimator_gains(
    gamma1: float, gamma2: float, rate_filter_hz: float, disturbance_filter_hz: float, ts_s: float, literal: bool
) -> EstimatorGains:
    """Discrete constants of one axis' estimator."""
    alpha = 1.0 if disturbance_filter_hz <= 0 else 1.0 - math.exp(-2 * math.pi * disturbance_filter_hz * ts_s)
    return EstimatorGains(gamma1, gamma2, 2 * math.pi * rate_filter_hz, alpha, ts_s, literal)


def initial_axis_state(angle_rad: float, torque: float = 0.0) -> AxisEstimatorState:
    """Estimator memory at rest at ``angle_rad``."""
    return AxisEstimatorState(angle_rad, 0.0, torque, 0.0, 0.0, angle_rad, 0.0, 0.0, False)


def estimate_axis(
    g: EstimatorGains, s: AxisEstimatorState, angle_rad: float, applied_torque: float, feedforward: float
) -> tuple[AxisEstimatorState, float, float]:
    """One 100 Hz update of the total-disturbance estimate φ̂ for one axis.

    Parameters
    ----------
    angle_rad : float
        Measured angle q_i, rad.
    applied_torque : float
        Normalised torque M̄⁻¹ τ that acted during the last period, rad/s²
        (unused in paper mode, where it is μ_i − φ̂_{i−1}).
    feedforward : float
        μ_i, rad/s².

    Returns
    -------
    (state, phi_hat, rate)
        New memory, φ̂_i in rad/s², and the rate estimate q̇_i in rad/s.
    """
    ts = g.ts
    if g.literal:
        rate = (angle_rad - s.prev_angle) / ts if s.started else 0.0
        acc = (rate - s.prev_rate) / ts if s.started else 0.0
        phi = acc + g.gamma1 * angle_rad + g.gamma2 * rate - (feedforward - s.prev_phi)  # eq. 24
        return (s._replace(prev_angle=angle_rad, prev_rate=rate, prev_phi=phi, started=True), phi, rate)
    w = g.omega_f
    acc = w * w * (angle_rad - s.angle_f) - SQRT2 * w * s.rate_f
    tacc = w * w * (applied_torque - s.torque_f) - SQRT2 * w * s.torque_fd
    d_raw = acc - s.torque_f  # H(q̈ − τ'), both through the same filter
    dist = s.disturbance + g.dist_alpha * (d_raw - s.disturbance) if s.started else d_raw
    phi = g.gamma1 * angle_rad + g.gamma2 * s.rate_f + dist
    rate_f = s.rate_f + acc * ts
    torque_fd = s.torque_fd + tacc * ts
    new = AxisEstimatorState(
        s.angle_f + rate_f * ts, rate_f, s.torque_f + torque_fd * ts, torque_fd, dist, angle_rad, s.rate_f, phi, True
    )
    return new, phi, s.rate_f


def compensate(feedforward: float, phi_hat: float, input_gain: float) -> float:
    """τ = M̄ (μ − φ̂), eq. 14 with nominal input gain; N·m."""
    return input_gain * (feedforward - phi_hat)
