"""One evaluator: a config over plants × noise seeds, on a local process pool or a Dask cluster.

``trms-rt evaluate`` and ``trms-rt tune`` both submit :class:`~trms_rt.offline.tuning.Evaluation`
tasks to an :class:`~trms_rt.offline.tuning.EvaluationPool`; this module runs a set of them to the
end and folds the outcomes into one row per plant (pure: outcomes in, rows out).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from trms_rt.offline.tuning import WITHIN, Evaluation, EvaluationPool, Outcome

STEPS = ("pitch@0", "pitch@15", "yaw@15")  # the columns of the table; every step is in the JSON


@dataclass(frozen=True)
class PlantRow:
    """What a config does on one plant, over its seeds (scored trials only)."""

    plant: str
    seeds: int
    median_ratio: dict[str, float]  # step → median over the seeds of each run's median ratio to the bound
    share_within: dict[str, float]  # step → share of scored trials within WITHIN × the bound
    worst_overshoot_pct: dict[str, float]
    aborted: int  # trials aborted, all seeds
    most_rejected: int  # the most rejected updates in one run
    learning_fall: float  # the smallest yaw learning fall of the runs (first / last trial)
    invalid: int = 0  # runs whose merged config the schema refused
    wall_s: float = 0.0
    seed_rows: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "plant": self.plant,
            "seeds": self.seeds,
            "median_ratio": self.median_ratio,
            "share_within": self.share_within,
            "within": WITHIN,
            "worst_overshoot_pct": self.worst_overshoot_pct,
            "aborted": self.aborted,
            "most_rejected": self.most_rejected,
            "learning_fall": self.learning_fall,
            "invalid": self.invalid,
            "wall_s": round(self.wall_s, 2),
        }


def run_all(
    tasks: Sequence[Evaluation], pool: EvaluationPool, progress: Callable[[int, int], None] | None = None
) -> list[Outcome]:
    """Every task's outcome, in the order of ``tasks``; ``progress(done, total)`` after each."""
    futures = [pool.submit(t) for t in tasks]
    done = 0
    while done < len(futures):
        pending = [f for f in futures if not f.done()]
        if pending:
            pool.wait_first(pending)
        now = sum(f.done() for f in futures)
        if now != done and progress is not None:
            progress(now, len(futures))
        done = now
    return [f.result() for f in futures]


def rows_by_plant(outcomes: Sequence[Outcome], plants: Sequence[str]) -> list[PlantRow]:
    """One :class:`PlantRow` per plant, in the order of ``plants`` (pure)."""
    return [_row(name, [o for o in outcomes if o.corner == name]) for name in plants]


def _row(name: str, runs: list[Outcome]) -> PlantRow:
    ran = [o for o in runs if math.isfinite(o.score)]
    steps = sorted({k for o in ran for k in o.median_ratios})
    median = {k: statistics.median(o.median_ratios[k] for o in ran if k in o.median_ratios) for k in steps}
    share = {k: statistics.fmean(o.share_within.get(k, 0.0) for o in ran if k in o.median_ratios) for k in steps}
    overshoot = {k: max(o.overshoot_pct.get(k, 0.0) for o in ran) for k in steps}
    falls = [o.learning_fall for o in ran if not math.isnan(o.learning_fall)]
    return PlantRow(
        name,
        len(runs),
        median,
        share,
        overshoot,
        sum(o.aborted for o in ran),
        max((o.rejected for o in ran), default=0),
        min(falls, default=float("nan")),
        len(runs) - len(ran),
        sum(o.wall_s for o in runs),
        [{"seed": o.seed, "median_ratio": o.median_ratios, "aborted": o.aborted, "rejected": o.rejected} for o in ran],
    )


def table(rows: Sequence[PlantRow], trials: int, score_from: int) -> str:
    """The rows as a text table: each step's median ratio and share within WITHIN, then the run's health."""
    head = (
        f"{'plant':<32}" + "".join(f"{s:>17}" for s in STEPS) + f"{'overshoot':>10}{'aborts':>7}{'rej':>5}{'fall':>7}"
    )
    lines = [
        f"trials {score_from}-{trials} of each run; a step: median ratio to its bound / share of trials within {WITHIN:g}x",
        head,
    ]
    for r in rows:
        cells = "".join(
            f"{(f'{r.median_ratio[s]:.2f}x / {100 * r.share_within[s]:3.0f} %' if s in r.median_ratio else '-'):>17}"
            for s in STEPS
        )
        worst = max(r.worst_overshoot_pct.values(), default=0.0)
        flag = f"  ({r.invalid} run(s) refused by the schema)" if r.invalid else ""
        lines.append(
            f"{r.plant:<32}{cells}{worst:>9.1f}%{r.aborted:>7}{r.most_rejected:>5}{r.learning_fall:>7.2f}{flag}"
        )
    return "\n".join(lines) + "\n"
