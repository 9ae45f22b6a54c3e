"""Settle planning's math: where the plan may change the yaw μ, what it minimises, and one damped step.

Pure: state in, state out. The learning law tracks the learning reference; the minimum-time bound
of a yaw step is about *settling*, and a μ that settles the step sooner is not the one that tracks
the S-curve best (docs/design.md §6). Around each yaw step of ``trial.step_bounds`` the plan
changes the yaw μ in pieces of ``settle_plan.piece_s`` over [step − before_s, step + after_s) and
minimises the weighted residual of :func:`settle_residual`. Its Jacobian comes from the rig model
(:mod:`trms_rt.planning.planner`), its residual from the measured trial plus the model's error there
(modifier adaptation: r(x) ≈ r_model(x) + r_measured(x₀) − r_model(x₀)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trms_rt.config import Config
from trms_rt.control.metrics import trial_steps

YAW = 0


@dataclass(frozen=True)
class SettleWindow:
    """The planned pieces around one yaw step, in outer samples."""

    step_s: float
    first_outer: int  # index of the first planned outer sample
    pieces: int  # planned values
    per_piece: int  # outer samples each value is held
    end_s: float  # residuals are taken up to here (the window's end + settle_plan.horizon_s)
    next_step_s: float  # the hold residual stops at the next yaw step
    previous_step_s: float | None = None  # the judged yaw step before (the window then starts at its step)


@dataclass(frozen=True)
class SettleLayout:
    """Every window of a trial; the plan's parameters are their pieces in order."""

    windows: tuple[SettleWindow, ...]

    @property
    def n_params(self) -> int:
        return sum(w.pieces for w in self.windows)


def settle_layout(cfg: Config) -> SettleLayout:
    """Windows around the yaw steps of ``cfg.trial.step_bounds`` after t = 0, clipped to the trial."""
    sp, period = cfg.settle_plan, cfg.ilc.period_s
    n_outer = round(cfg.trial.duration_s / period)
    per = max(1, round(sp.piece_s / period))
    judged = sorted({b.t_s for b in cfg.trial.step_bounds if b.axis == "yaw"})
    steps = [t for t in judged if t > 0]
    windows = []
    prev_end = 0
    for i, step in enumerate(steps):
        k = judged.index(step)
        previous = judged[k - 1] if k > 0 else None
        # after a judged step yaw must hold that one's band until this step: nothing may move it early
        lead_s = sp.before_s if previous is None else 0.0
        first = max(prev_end, round((step - lead_s) / period))
        last = min(n_outer, round((step + sp.after_s) / period))
        if i + 1 < len(steps):
            last = min(last, round(steps[i + 1] / period))
        pieces = max(0, (last - first) // per)
        if pieces == 0:
            continue
        prev_end = first + pieces * per
        nxt = steps[i + 1] if i + 1 < len(steps) else cfg.trial.duration_s
        end = min(cfg.trial.duration_s, prev_end * period + sp.horizon_s, nxt)
        windows.append(SettleWindow(step, first, pieces, per, end, nxt, previous))
    return SettleLayout(tuple(windows))


def with_change(feedforward: np.ndarray, layout: SettleLayout, change: np.ndarray) -> np.ndarray:
    """The feedforward (n_outer, 2) rad/s² with the planned yaw change (n_params,) added in its windows."""
    out = np.array(feedforward, dtype=float, copy=True)
    k = 0
    for w in layout.windows:
        out[w.first_outer : w.first_outer + w.pieces * w.per_piece, YAW] += np.repeat(
            change[k : k + w.pieces], w.per_piece
        )
        k += w.pieces
    return out


def piece_cycles(layout: SettleLayout, per_outer: int) -> list[int]:
    """Per parameter, the inner cycle where its piece starts (no cycle before it depends on it)."""
    return [(w.first_outer + k * w.per_piece) * per_outer for w in layout.windows for k in range(w.pieces)]


def residual_end_cycle(layout: SettleLayout, sample_time_s: float) -> int:
    """The last inner sample any window's residual reads (none after it depends on the plan)."""
    return max((math.ceil(w.end_s / sample_time_s - 1e-9) for w in layout.windows), default=0)


def owned_by_plan(learned: np.ndarray, used: np.ndarray, layout: SettleLayout) -> np.ndarray:
    """``learned`` (n_outer, 2) with the yaw μ in the windows put back to ``used``'s: the plan owns it.

    The learning law would pull it back towards tracking the learning reference, and filter the
    plan's 0.2–0.6 s features away; the plan starts from what the trial ran instead.
    """
    out = np.array(learned, dtype=float, copy=True)
    for w in layout.windows:
        sl = slice(w.first_outer, w.first_outer + w.pieces * w.per_piece)
        out[sl, YAW] = used[sl, YAW]
    return out


def settle_residual(
    cfg: Config,
    layout: SettleLayout,
    t_s: np.ndarray,
    angles_rad: np.ndarray,
    learning_reference_rad: np.ndarray,
    reference_rad: np.ndarray,
    change: np.ndarray,
) -> np.ndarray:
    """The weighted residual the plan minimises, one vector per trial.

    Parameters
    ----------
    t_s : (m,) array
        Sample times of the trial, s.
    angles_rad, learning_reference_rad, reference_rad : (m, 2) arrays
        Measured angles (may be shorter: a trial that ended early), the learning reference and the
        raw reference, rad.
    change : (n_params,) array
        The planned change of μ, rad/s².

    Returns
    -------
    (k,) array
        Yaw against the learning reference before ``settle_s`` after each step, yaw against the
        step's final value from there to the next step or the window's end, pitch against its
        learning reference over the windows, with ``overshoot_weight`` > 0 how far yaw passed the
        final value (in the step's direction) from the step on, and the change, each times its weight.
    """
    sp = cfg.settle_plan
    t = np.asarray(t_s, dtype=float)
    n = len(t)
    yaw, pitch = on_grid(angles_rad, n).T  # a trial that ended early: its missing samples count as NaN
    learning_reference_rad = on_grid(learning_reference_rad, n)  # its record's references end there too
    reference_rad = on_grid(reference_rad, n)
    parts = []
    for w in layout.windows:
        start_s = w.first_outer * cfg.ilc.period_s
        inside = (t >= start_s) & (t < w.end_s)
        hold = inside & (t >= w.step_s + sp.settle_s) & (t < w.next_step_s)
        move = inside & ~hold
        after = min(n - 1, int(np.searchsorted(t, w.step_s, side="right")))
        final = reference_rad[after, 0]
        parts += [
            sp.move_weight * (yaw[move] - learning_reference_rad[move, 0]),
            sp.hold_weight * (yaw[hold] - final),
            sp.pitch_weight * (pitch[inside] - learning_reference_rad[inside, 1]),
        ]
        if sp.overshoot_weight > 0:
            # a one-sided hinge: yaw that passed its final value comes back slowly (the weak tail), so
            # the plan is asked to arrive from the start side
            before = reference_rad[max(0, int(np.searchsorted(t, w.step_s, side="left")) - 1), 0]
            past = inside & (t >= w.step_s) & (t < w.next_step_s)
            parts.append(sp.overshoot_weight * np.maximum(0.0, np.sign(final - before) * (yaw[past] - final)))
    parts.append(sp.change_weight * np.asarray(change, dtype=float))
    out = np.concatenate(parts)
    return np.where(np.isfinite(out), out, 1e3)  # an aborted trial's NaNs: a large residual, not a NaN step


def on_grid(samples: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) copy of ``samples``, NaN past its end."""
    out = np.full((n, 2), np.nan)
    m = min(n, len(samples))
    out[:m] = np.asarray(samples, dtype=float)[:m]
    return out


UNSETTLED_RATIO = 10.0  # a step that never settles counts as this ratio (as the tuning's score)


def settling_score(
    cfg: Config,
    layout: SettleLayout,
    t_s: np.ndarray,
    angles_rad: np.ndarray,
    reference_rad: np.ndarray,
    band: float | None = None,
) -> float:
    """Sum over the windows of the worst settling ratio (yaw or pitch) of their steps: the plan's verdict.

    The residual's squares can fall while the 2 % band is missed for longer (measured at inertia
    ×0.7), so whether a planned trial is kept is judged on the ratios themselves. ``band`` is the
    settling band as a fraction of the step (default ``trial.settle_band``).
    """
    n = min(len(t_s), len(angles_rad))
    if n < 2 or not np.all(np.isfinite(angles_rad[:n])):
        return UNSETTLED_RATIO * max(1, len(layout.windows))
    steps = trial_steps(cfg, t_s[:n], angles_rad[:n], reference_rad[:n], band)
    score = 0.0
    for w in layout.windows:
        ratios = [
            UNSETTLED_RATIO if m.ratio is None else m.ratio for m in steps if abs(m.t_s - w.step_s) < 1e-6 and m.bound_s
        ]
        score += max(ratios, default=UNSETTLED_RATIO)
    return score


def damped_step(jacobian: np.ndarray, residual: np.ndarray, damping: float) -> np.ndarray:
    """Levenberg–Marquardt step −(JᵀJ + λI)⁻¹ Jᵀ r for a (k, p) Jacobian and a (k,) residual."""
    p = jacobian.shape[1]
    return -np.linalg.solve(jacobian.T @ jacobian + damping * np.eye(p), jacobian.T @ residual)


@dataclass(frozen=True)
class PlanOutcome:
    """What one settle plan did: the feedforward for the next trial and how it got there."""

    feedforward: np.ndarray  # (n_outer, 2) rad/s² for the next trial: planned; as it ran in the windows
    # when no step helped; the learned one when the plan failed or was cancelled
    reason: str  # why not planned, or what the plan started from ("" when planned from this trial)
    seconds: float
    simulations: int = 0
    cost_before: float = float("nan")  # ½‖r‖² predicted for the learned μ
    cost_after: float = float("nan")  # ½‖r‖² predicted for the planned μ
    change: np.ndarray | None = None  # (n_params,) rad/s²: the planned change; None = not planned
    measured_cost: float = float("nan")  # ½‖r‖² of the trial just measured (no change term)
    measured_score: float = float("nan")  # its settling_score
    reverted: bool = False  # that trial settled worse than the one kept: planned from the kept windows
    steps: int = 0  # Levenberg–Marquardt steps taken (at most settle_plan.iterations)
    predicted_trial_cost: float = float("nan")  # ½‖r‖² predicted for the next trial, no change term
    # (what its measured_cost will be if the model holds)
    prediction_held: bool | None = None  # the trial just measured against the last plan's prediction
    # (None: nothing to check); with settle_plan.trust_margin a plan takes more than one step only
    # when it held

    @property
    def planned(self) -> bool:
        """True when a step was taken (the feedforward differs from the learned one in the windows)."""
        return self.change is not None

    def as_dict(self) -> dict:
        """The log's ``settle_plan`` event fields."""
        return {
            "planned": self.planned,
            "reason": self.reason,
            "simulations": self.simulations,
            "seconds": round(self.seconds, 3),
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
            "measured_cost": self.measured_cost,
            "measured_score": self.measured_score,
            "reverted": self.reverted,
            "steps": self.steps,
            "predicted_trial_cost": self.predicted_trial_cost,
            "prediction_held": self.prediction_held,
        }
