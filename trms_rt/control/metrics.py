"""Tracking figures of a trial: RMS/max error, settling time (2 % band) and overshoot per step; pure."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trms_rt.config import Config, StepBound
from trms_rt.control.references import JUMP_RAD_PER_SAMPLE

AXES = ("yaw", "pitch")


@dataclass(frozen=True)
class StepMetric:
    """One reference step of one axis.

    ``settling_s`` is the time from the step until the output stays inside
    ±band·|step| of the new level up to the next step (None: never settled);
    ``overshoot_pct`` is the largest excursion past the new level, in % of the step.
    """

    axis: str
    t_s: float
    from_rad: float
    to_rad: float
    settling_s: float | None
    overshoot_pct: float
    bound_s: float | None
    ratio: float | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def find_steps(
    t_s: np.ndarray, raw_rad: np.ndarray, start_rad: tuple[float, float]
) -> list[tuple[int, int, float, float]]:
    """Steps of the raw reference as (axis, index, from, to); the start pose counts as a step at t=0.

    A jump at the last sample is not a step of this trial: that sample (t = duration) is the
    first of the next period.
    """
    steps = []
    for a in range(2):
        if abs(raw_rad[0, a] - start_rad[a]) > JUMP_RAD_PER_SAMPLE:
            steps.append((a, 0, float(start_rad[a]), float(raw_rad[0, a])))
        for j in np.flatnonzero(np.abs(np.diff(raw_rad[:-1, a])) > JUMP_RAD_PER_SAMPLE) + 1:
            steps.append((a, int(j), float(raw_rad[j - 1, a]), float(raw_rad[j, a])))
    return sorted(steps, key=lambda s: (s[1], s[0]))


def step_metric(
    t_s: np.ndarray, y_rad: np.ndarray, start: int, end: int, frm: float, to: float, band: float
) -> tuple[float | None, float]:
    """Settling time (s, None if never) and overshoot (%) of ``y_rad[start:end]`` for a step frm → to."""
    size = to - frm
    seg = y_rad[start:end]
    outside = np.flatnonzero(np.abs(seg - to) > band * abs(size))
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(seg) - 1:
        settling = None
    else:
        # to the ns: a settle at 48.3 s after a step at 45 s is 3.3 s, not 3.3000000000000043
        settling = round(float(t_s[start + outside[-1] + 1] - t_s[start]), 9)
    over = float(max(0.0, np.max((seg - to) * np.sign(size))) / abs(size) * 100.0)
    return settling, over


def _step_time(t_s: np.ndarray, j: int, dt_s: float) -> float:
    """The time of a step at sample ``j``, on the control grid (the first sample at the new level), s."""
    return round(float(t_s[j]) / dt_s) * dt_s


def _at(bound: StepBound, step_t_s: float, dt_s: float) -> bool:
    """Whether ``bound`` is the bound of a step at ``step_t_s``: the one rule for matching and checking."""
    return abs(bound.t_s - step_t_s) < 0.5 * dt_s + 1e-9


def step_metrics(
    t_s: np.ndarray,
    y_rad: np.ndarray,
    raw_rad: np.ndarray,
    start_rad: tuple[float, float],
    band: float,
    bounds: tuple[StepBound, ...],
    dt_s: float,
) -> list[StepMetric]:
    """Settling and overshoot of every step, each matched to its minimum-time bound."""
    steps = find_steps(t_s, raw_rad, start_rad)
    out = []
    for k, (a, j, frm, to) in enumerate(steps):
        later = [s[1] for s in steps[k + 1 :] if s[0] == a]
        end = later[0] if later else len(t_s)
        settling, over = step_metric(t_s, y_rad[:, a], j, end, frm, to, band)
        t0 = _step_time(t_s, j, dt_s)
        bound = next((b.bound_s for b in bounds if b.axis == AXES[a] and _at(b, t0, dt_s)), None)
        ratio = round(settling / bound, 9) if (bound and settling is not None) else None  # 3.3 / 2.2 is 1.5
        out.append(StepMetric(AXES[a], t0, frm, to, settling, over, bound, ratio))
    return out


def trial_steps(
    cfg: Config, t_s: np.ndarray, y_rad: np.ndarray, raw_rad: np.ndarray, band: float | None = None
) -> list[StepMetric]:
    """:func:`step_metrics` of one trial against ``cfg.trial.step_bounds``, from its first sample.

    ``band`` is the settling band as a fraction of the step (default ``cfg.trial.settle_band``).
    """
    return step_metrics(
        t_s,
        y_rad,
        raw_rad,
        (float(y_rad[0, 0]), float(y_rad[0, 1])),
        cfg.trial.settle_band if band is None else band,
        cfg.trial.step_bounds,
        cfg.control.sample_time_s,
    )


def bound_problems(
    t_s: np.ndarray,
    raw_rad: np.ndarray,
    start_rad: tuple[float, float] | None,
    bounds: tuple[StepBound, ...],
    dt_s: float,
) -> list[str]:
    """What is wrong with ``trial.step_bounds`` for this reference: one message per bound.

    A bound listed twice, and a bound at a time where its axis has no step although the
    reference has steps on that axis (its ratio would never be computed). A bound at t = 0
    with ``start_rad`` None (the trial starts wherever the rig is) and the bounds of an axis
    without any steps (a sine) are not checked.
    """
    steps = find_steps(t_s, raw_rad, start_rad if start_rad is not None else (raw_rad[0, 0], raw_rad[0, 1]))
    times: dict[str, list[float]] = {axis: [] for axis in AXES}
    for a, j, _, _ in steps:
        times[AXES[a]].append(_step_time(t_s, j, dt_s))
    problems = []
    seen: dict[tuple[str, int], int] = {}
    for i, b in enumerate(bounds):
        key = (b.axis, round(b.t_s / dt_s))
        if key in seen:
            problems.append(
                f"trial.step_bounds[{i}]: {b.axis} at t_s {b.t_s:g} is listed twice (also [{seen[key]}]); keep one"
            )
            continue
        seen[key] = i
        at = times[b.axis]
        if not at or (start_rad is None and b.t_s < 0.5 * dt_s):
            continue
        if not any(_at(b, t, dt_s) for t in at):
            listed = ", ".join(f"{t:g}" for t in at[:10]) + (", ..." if len(at) > 10 else "")
            problems.append(
                f"trial.step_bounds[{i}]: the reference has no {b.axis} step at t_s {b.t_s:g}, so this bound is "
                f"never used; its {b.axis} steps are at t_s {listed}: move the bound to one of them or remove it"
            )
    return problems


def rms(x: np.ndarray) -> np.ndarray:
    """Root mean square along axis 0."""
    with np.errstate(over="ignore"):  # a diverged trial's errors: inf is the answer, not a warning
        return np.asarray(np.sqrt(np.mean(np.square(x), axis=0)), dtype=float)
