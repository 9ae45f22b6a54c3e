"""Iterative learning control between trials: P-type (eq. 30) and norm-optimal ILC.

Pure: :func:`design_ilc` precomputes the learning matrices once; :func:`ilc_update`
takes the learning state and one trial's error and returns the next state. The
learning acts on the outer-loop grid (period ``ilc.period_s``, paper 0.1 s);
μ is held over each outer sample.

Beyond the paper (docs/design.md §2, §5): the error is shifted by the relative
degree, a zero-phase Q-filter smooths each update, samples where an actuator
saturated are not updated (no windup), μ is bounded, and an update from a trial
whose error exceeds the best trial's by more than ``reject_margin`` is rejected,
falling back to the best feedforward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trms_rt.config import IlcConfig
from trms_rt.control.design import (
    LinearModel,
    lifted_matrix,
    markov_parameters,
    norm_optimal_gain,
    p_type_phi,
    q_filter_matrix,
)
from trms_rt.errors import DesignError


@dataclass(frozen=True)
class IlcDesign:
    """Precomputed learning law on the lifted designed model (one (n, n) matrix per axis)."""

    law: str
    n: int
    shift: int
    learning_matrices: tuple[np.ndarray, np.ndarray]  # Δμ_a = L_a e_a
    error_weights: tuple[np.ndarray, np.ndarray]  # diagonal of Q per axis, (n,)
    q_filters: tuple[np.ndarray, np.ndarray]  # (n, n) per axis
    lifted: tuple[np.ndarray, np.ndarray]  # G_a
    feedforward_limit: tuple[float, float]
    saturation_aware: bool
    reject_margin: float


@dataclass(frozen=True)
class IlcState:
    """What learning carries from trial to trial."""

    feedforward: np.ndarray  # (n, 2) μ_k, rad/s²
    best_feedforward: np.ndarray  # (n, 2)
    best_error_rms_rad: float = float("inf")
    trials_learned: int = 0
    step_scale: float = 1.0  # halved after each rejected update
    history: tuple[str, ...] = field(default_factory=tuple)  # the last HISTORY_LENGTH outcomes, newest last


HISTORY_LENGTH = 100  # update outcomes kept in IlcState.history


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one update: whether trial k's data was learned from, and why not."""

    accepted: bool
    reason: str
    error_rms_rad: float


def design_ilc(
    cfg: IlcConfig, model: LinearModel, n: int, breaks: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())
) -> IlcDesign:
    """Precompute the lifted matrices and learning gains for ``n`` outer samples per trial.

    ``breaks`` are outer samples [yaw, pitch] (:func:`trms_rt.runtime.trials.q_filter_breaks`); with
    ``ilc.q_filter_steps`` "split" the Q-filter does not smooth across them.
    """
    h = markov_parameters(model, n, cfg.shift)
    lifted = (lifted_matrix(h[:, 0]), lifted_matrix(h[:, 1]))
    t_err = (np.arange(n) + cfg.shift) * model.period_s  # time of the error sample paired with μ(i)
    weights = (_error_weight(cfg, 0, t_err), _error_weight(cfg, 1, t_err))
    if cfg.law == "p_type":
        mats = (cfg.learning_gain[0] * np.diag(weights[0]), cfg.learning_gain[1] * np.diag(weights[1]))
    else:
        mats = (
            norm_optimal_gain(lifted[0], cfg.error_weight * weights[0], cfg.change_weight[0]),
            norm_optimal_gain(lifted[1], cfg.error_weight * weights[1], cfg.change_weight[1]),
        )
    for axis, m in enumerate(mats):
        if not np.all(np.isfinite(m)):  # 1e308 passed a bare "> 0": the update would be NaN at the first trial
            what = "ilc.learning_gain" if cfg.law == "p_type" else "ilc.error_weight / ilc.change_weight"
            raise DesignError(
                f"{what} give a learning matrix that is not finite on the {('yaw', 'pitch')[axis]} axis; "
                "choose values within a few decades of the shipped ones"
            )
    breaks = breaks if cfg.q_filter_steps == "split" else ((), ())
    q = (
        q_filter_matrix(n, cfg.q_filter_s[0] / model.period_s, breaks[0]),
        q_filter_matrix(n, cfg.q_filter_s[1] / model.period_s, breaks[1]),
    )
    return IlcDesign(
        cfg.law, n, cfg.shift, mats, weights, q, lifted, cfg.feedforward_limit, cfg.saturation_aware, cfg.reject_margin
    )


def _error_weight(cfg: IlcConfig, axis: int, t_err_s: np.ndarray) -> np.ndarray:
    """Diagonal of Q for one axis, (n,): 0 before ``ilc.learn_after_s``, 1 after (time-varying Q)."""
    return np.where(t_err_s >= cfg.learn_after_s[axis], 1.0, 0.0)


def learning_map(d: IlcDesign, axis: int) -> np.ndarray:
    """Trial-to-trial map of μ on the designed model: μ_{k+1} = Q (I − L G) μ_k + const; (n, n)."""
    n = d.n
    return np.asarray(d.q_filters[axis] @ (np.eye(n) - d.learning_matrices[axis] @ d.lifted[axis]), dtype=float)


def error_map(d: IlcDesign, axis: int) -> np.ndarray:
    """Trial-to-trial map of the error without Q-filter: e_{k+1} = (I − G L) e_k (Φ of eq. 35 for P-type)."""
    if d.law == "p_type":
        return p_type_phi(d.lifted[axis], float(d.learning_matrices[axis][0, 0]))
    return np.asarray(np.eye(d.n) - d.lifted[axis] @ d.learning_matrices[axis], dtype=float)


def initial_state(feedforward: np.ndarray) -> IlcState:
    """Learning state before the first trial."""
    ff = np.array(feedforward, dtype=float)
    return IlcState(ff, ff.copy())


def model_inverse_feedforward(
    reference_rad: np.ndarray,
    sample_time_s: float,
    per_outer: int,
    gamma1: tuple[float, float],
    gamma2: tuple[float, float],
) -> np.ndarray:
    """μ that makes the designed model (eq. 15) follow a smooth reference: μ = r̈ + Γ2 ṙ + Γ1 r.

    Parameters
    ----------
    reference_rad : (n_inner + 1, 2) array
        Learning reference at the inner rate, rad.
    per_outer : int
        Inner samples per outer sample.

    Returns
    -------
    (n_outer, 2) array
        Feedforward averaged over each outer sample, rad/s².
    """
    r = np.asarray(reference_rad, dtype=float)
    rd = np.gradient(r, sample_time_s, axis=0)
    rdd = np.gradient(rd, sample_time_s, axis=0)
    mu = rdd + rd * np.asarray(gamma2) + r * np.asarray(gamma1)
    n_outer = (len(r) - 1) // per_outer
    return np.asarray(mu[: n_outer * per_outer].reshape(n_outer, per_outer, 2).mean(axis=1), dtype=float)


def shifted_error(d: IlcDesign, error_outer_rad: np.ndarray) -> np.ndarray:
    """Pair μ(i) with e(i + shift): error at outer times 0..n → (n, 2), zero past the trial end."""
    e = np.zeros((d.n, 2))
    tail = error_outer_rad[d.shift : d.shift + d.n]
    e[: len(tail)] = tail
    return e


def ilc_update(
    d: IlcDesign, state: IlcState, error_outer_rad: np.ndarray, saturated: np.ndarray, usable: bool, why_not: str = ""
) -> tuple[IlcState, UpdateResult]:
    """Apply one learning update after a trial.

    Parameters
    ----------
    error_outer_rad : (n + 1, 2) array
        Learning error r − y at the outer times 0, T_o, ..., n T_o, rad.
    saturated : (n, 2) bool array
        True where the axis' actuator saturated during outer sample i.
    usable : bool
        False for a trial with a fault, an abort or overruns: it is not learned from.

    Returns
    -------
    (IlcState, UpdateResult)
    """
    err = shifted_error(d, error_outer_rad)
    w = np.column_stack(d.error_weights)
    rms = float(np.sqrt(np.sum(w * err**2) / max(np.sum(w), 1.0))) if np.all(np.isfinite(err)) else float("inf")
    if not usable or not np.isfinite(rms):
        reason = why_not or "non-finite error"
        return _fallback(state, reason), UpdateResult(False, reason, rms)
    if rms > state.best_error_rms_rad * (1.0 + d.reject_margin):
        reason = f"error {rms:.4g} rad > best {state.best_error_rms_rad:.4g} rad × (1 + {d.reject_margin:g})"
        return _fallback(state, reason), UpdateResult(False, reason, rms)
    best_ff, best_rms = state.best_feedforward, state.best_error_rms_rad
    if rms < best_rms:
        best_ff, best_rms = state.feedforward, rms
    nxt = np.empty_like(state.feedforward)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is judged below, not warned about
        for a in range(2):
            delta = state.step_scale * (d.learning_matrices[a] @ err[:, a])
            if d.saturation_aware:
                delta = np.where(saturated[:, a], 0.0, delta)
            mu = d.q_filters[a] @ (state.feedforward[:, a] + delta)
            nxt[:, a] = np.clip(mu, -d.feedforward_limit[a], d.feedforward_limit[a])
    if not np.all(np.isfinite(nxt)):  # never sent: the next trial would fault on a non-finite command
        reason = (
            "the update is not finite: the learning settings (ilc.learning_gain, ilc.error_weight, "
            "ilc.change_weight) overflow on this error; the best feedforward is kept"
        )
        return _fallback(state, reason), UpdateResult(False, reason, rms)
    new = IlcState(
        nxt, best_ff, best_rms, state.trials_learned + 1, state.step_scale, _remember(state.history, "accepted")
    )
    return new, UpdateResult(True, "", rms)


def _fallback(state: IlcState, reason: str) -> IlcState:
    return IlcState(
        state.best_feedforward.copy(),
        state.best_feedforward,
        state.best_error_rms_rad,
        state.trials_learned,
        state.step_scale * 0.5,
        _remember(state.history, "rejected: " + reason),
    )


def _remember(history: tuple[str, ...], outcome: str) -> tuple[str, ...]:
    """``history`` with ``outcome`` appended, bounded: a service learns for weeks."""
    return (history + (outcome,))[-HISTORY_LENGTH:]
