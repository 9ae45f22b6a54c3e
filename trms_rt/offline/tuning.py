"""Robust tuning: candidate settings scored over a set of plants × noise seeds (``trms-rt tune``).

One *evaluation* runs ``trials`` offline trials of one candidate on one plant with one seed and
scores trials ``score_from``.. by how far each reference step is from its target ratio to the
minimum-time bound; the candidate's score is the mean over the plants × seeds. Evaluations are
plain functions of plain data (:class:`Evaluation` → :class:`Outcome`), so they run in a local
process pool or on a Dask cluster alike. The optimiser is Optuna (TPE, seeded); every finished
candidate is appended to a CSV file, which ``--resume`` reads back into the study.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import heapq
import logging
import math
import statistics
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from trms_rt.errors import ConfigError
from trms_rt.offline.variants import PLANTS

if TYPE_CHECKING:
    from trms_rt.config import Config

# the searched settings: dotted key (``[i]`` an element of a pair) → (low, high, log scale)
SPACE: dict[str, tuple[float, float, bool]] = {
    "control.estimator.rate_filter_hz[0]": (2.0, 10.0, True),
    "control.estimator.rate_filter_hz[1]": (2.0, 10.0, True),
    "control.estimator.disturbance_filter_hz[0]": (0.1, 2.0, True),
    "control.estimator.disturbance_filter_hz[1]": (0.1, 2.0, True),
    "control.actuator.speed_gain_V_s_per_rad[0]": (0.01, 0.08, True),
    "control.actuator.speed_gain_V_s_per_rad[1]": (0.01, 0.08, True),
    "ilc.change_weight[0]": (1e-5, 1e-2, True),
    "ilc.change_weight[1]": (1e-5, 1e-2, True),
    "ilc.q_filter_s[0]": (0.2, 2.0, True),
    "ilc.q_filter_s[1]": (0.05, 0.5, True),
    # yaw: its inner-loop poles, the tail's rate limits, its learning reference and masked start
    "control.gamma1[0]": (0.3, 5.0, True),
    "control.gamma2[0]": (0.5, 6.0, True),
    "control.actuator.speed_rate_limit_rad_s2[0]": (150.0, 1500.0, True),
    "control.actuator.speed_rise_rate_limit_rad_s2[0]": (150.0, 1500.0, True),
    "reference.transition_s[0]": (2.4, 4.8, False),
    "ilc.learn_after_s[0]": (0.0, 3.3, False),
}

TARGETS = {"pitch": (1.25, 1.05), "yaw": (1.5, 1.5)}  # ratio goal at t = 0 and at later steps
ABORT_PENALTY = 10.0
REJECT_PENALTY = 0.5  # per rejected update beyond the first


@dataclass(frozen=True)
class Evaluation:
    """One run of one candidate: the config as a plain dict, its overlays, the seed, the trial count."""

    candidate: int
    base: dict[str, Any]  # the config file's contents (plain YAML data)
    params: dict[str, float]  # SPACE key → value
    corner: str
    seed: int
    trials: int
    score_from: int  # 1-based first trial that is scored


@dataclass(frozen=True)
class Outcome:
    """What one evaluation measured."""

    candidate: int
    corner: str
    seed: int
    score: float
    aborted: int
    rejected: int
    median_ratios: dict[str, float]  # step label → median ratio over the scored trials
    wall_s: float
    share_within: dict[str, float] = field(default_factory=dict)  # step label → share of scored trials ≤ WITHIN
    overshoot_pct: dict[str, float] = field(default_factory=dict)  # step label → largest overshoot, scored trials
    learning_fall: float = float("nan")  # yaw learning RMS of trial 1 over that of the last trial


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, nested dicts key by key (neither is changed)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out.get(k, {}), v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def apply_params(data: dict[str, Any], params: dict[str, float]) -> dict[str, Any]:
    """``data`` with each ``SPACE`` key set (``[i]`` sets one element of a pair)."""
    out = copy.deepcopy(data)
    for key, value in params.items():
        path, _, index = key.partition("[")
        *parents, leaf = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        if index:
            pair = list(node.get(leaf, [0.0, 0.0]))
            pair[int(index.rstrip("]"))] = float(value)
            node[leaf] = pair
        else:
            node[leaf] = float(value)
    return out


def scored_ratios(results: list[dict[str, Any]], score_from: int) -> dict[str, list[float | None]]:
    """Step label (``pitch@0``) → settling ratio of each scored trial (None: never settled).

    The scored trials are ``score_from`` on, or the last one when the run ended before.
    """
    scored = [r for r in results if r["trial"] >= score_from] or results[-1:]
    ratios: dict[str, list[float | None]] = {}
    for r in scored:
        for s in r["steps"]:
            ratios.setdefault(f"{s['axis']}@{s['t_s']:g}", []).append(s["ratio"])
    return ratios


def score_results(results: list[dict[str, Any]], score_from: int) -> tuple[float, int, int, dict[str, float]]:
    """(score, aborts, rejections, median ratios) of one run's ``TrialResult.as_dict()`` list; lower is better."""
    aborted = sum(1 for r in results if r.get("aborted"))
    rejected = sum(1 for r in results if r.get("update") == "rejected")
    medians = {
        k: statistics.median(10.0 if x is None else x for x in v) for k, v in scored_ratios(results, score_from).items()
    }
    excess = [
        max(0.0, m / TARGETS[k.split("@")[0]][0 if k.endswith("@0") else 1] - 1.0)
        for k, m in medians.items()
        if k.split("@")[0] in TARGETS
    ]
    score = (
        (sum(excess) / len(excess) if excess else 0.0) + ABORT_PENALTY * aborted + REJECT_PENALTY * max(0, rejected - 1)
    )
    return score, aborted, rejected, medians


WITHIN = 1.5  # the robustness figure: a step within 1.5× its bound


def share_within(results: list[dict[str, Any]], score_from: int, limit: float = WITHIN) -> dict[str, float]:
    """Step label → share of the scored trials whose settling ratio is at most ``limit`` (unsettled: not)."""
    return {
        k: sum(x is not None and x <= limit for x in v) / len(v) for k, v in scored_ratios(results, score_from).items()
    }


class _ErrorsOnly(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR


@contextlib.contextmanager
def _below_error() -> Iterator[None]:
    """Only errors from trms-rt's handlers while an evaluation runs, then as before.

    Thousands of offline trials per study: a per-run warning (homing unsettled) would bury the
    study's progress, and what matters to the search is in the score. A filter on the handlers,
    added and removed here, leaves every module's logger as it configured it.
    """
    handlers = logging.getLogger("trms_rt").handlers + logging.getLogger().handlers
    if logging.lastResort is not None:  # a worker process without handlers prints through this one
        handlers.append(logging.lastResort)
    quiet = _ErrorsOnly()
    for h in handlers:
        h.addFilter(quiet)
    try:
        yield
    finally:
        for h in handlers:
            h.removeFilter(quiet)


def evaluate(task: Evaluation) -> Outcome:
    """Run one evaluation offline (in whatever process or Dask worker calls it)."""
    import time

    from trms_rt.config import validate
    from trms_rt.planning.planner import planner_for
    from trms_rt.runtime.trials import TrialRun, iterate_trials

    data = merge(apply_params(task.base, task.params), PLANTS[task.corner])
    data = merge(data, {"plant": {"seed": task.seed}})
    cfg, errors = validate(data)
    if errors:
        return Outcome(task.candidate, task.corner, task.seed, math.inf, 0, 0, {"invalid": 1.0}, 0.0)
    t0 = time.perf_counter()
    with _below_error(), planner_for(cfg, model=_nominal(task) if cfg.settle_plan.after_trial else None) as planner:
        results = [r.as_dict() for r in iterate_trials(cfg, task.trials, TrialRun(planner=planner))]
    score, aborted, rejected, medians = score_results(results, task.score_from)
    wall_s = time.perf_counter() - t0
    shares = share_within(results, task.score_from)
    return Outcome(
        task.candidate,
        task.corner,
        task.seed,
        score,
        aborted,
        rejected,
        medians,
        wall_s,
        shares,
        worst_overshoot(results, task.score_from),
        learning_fall(results),
    )


def worst_overshoot(results: list[dict[str, Any]], score_from: int) -> dict[str, float]:
    """Step label → the largest overshoot (%) over the scored trials."""
    scored = [r for r in results if r["trial"] >= score_from] or results[-1:]
    out: dict[str, float] = {}
    for r in scored:
        for s in r["steps"]:
            key = f"{s['axis']}@{s['t_s']:g}"
            out[key] = max(out.get(key, 0.0), float(s.get("overshoot_pct") or 0.0))
    return out


def learning_fall(results: list[dict[str, Any]], axis: str = "yaw") -> float:
    """The learning error's fall over the run: RMS of the first trial over that of the last (nan: one trial)."""
    if len(results) < 2:
        return float("nan")
    first, last = results[0]["learning_rms_rad"][axis], results[-1]["learning_rms_rad"][axis]
    return float(first / last) if last > 0 else float("inf")


def _nominal(task: Evaluation) -> Config:
    """The evaluation's config without its corner: what ``settle_plan:`` plans on (the rig is the corner)."""
    from trms_rt.config import validate

    nominal, _ = validate(merge(apply_params(task.base, task.params), {"plant": {"seed": task.seed}}))
    return nominal


def candidate_score(outcomes: list[Outcome]) -> float:
    """A candidate's score: the mean over its plants × seeds."""
    return sum(o.score for o in outcomes) / len(outcomes)


MAX_RESULTS_BYTES = 64 << 20
REFUSED_SCORE = 1e9  # what Optuna is told for a candidate that did not run (its row says inf)
CSV_FIELDS = ["candidate", "score", *SPACE, "aborted", "rejected", "wall_s", "worst_corner"]


def write_row(path: Path, candidate: int, params: dict[str, float], outcomes: list[Outcome]) -> None:
    """Append one finished candidate to the results CSV (header first in a new file)."""
    new = not path.exists() or path.stat().st_size == 0
    worst = max(outcomes, key=lambda o: o.score)
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS)
        if new:
            w.writeheader()
        w.writerow(
            {
                "candidate": candidate,
                "score": f"{candidate_score(outcomes):.6g}",
                **{k: f"{params[k]:.6g}" for k in SPACE},
                "aborted": sum(o.aborted for o in outcomes),
                "rejected": sum(o.rejected for o in outcomes),
                "wall_s": f"{sum(o.wall_s for o in outcomes):.3f}",
                "worst_corner": worst.corner,
            }
        )
        fh.flush()


def read_rows(path: Path) -> list[tuple[dict[str, float], float]]:
    """(params, score) of every candidate in a results CSV written by :func:`write_row`.

    Raises
    ------
    ValueError
        The file is not such a CSV (the message says which row and column).
    """
    return list(_iter_rows(path))


RESUME_ROWS = 2000  # candidates a resumed study is told of (the best ones): Optuna holds each in memory


def best_rows(path: Path, keep: int = RESUME_ROWS) -> tuple[list[tuple[dict[str, float], float]], int]:
    """The ``keep`` best-scored rows of a results CSV (in file order) and how many rows it has.

    Streams the file: memory is bounded by ``keep``, not by the rows (100 000 rows told to Optuna
    took 1.8 GB).
    """
    heap: list[tuple[float, int, dict[str, float]]] = []  # (-score, -row): the worst kept on top
    total = 0
    for params, score in _iter_rows(path):
        item = (-score, -total, params)
        if len(heap) < keep:
            heapq.heappush(heap, item)
        elif item > heap[0]:
            heapq.heapreplace(heap, item)
        total += 1
    kept = sorted(heap, key=lambda it: -it[1])
    return [(params, -neg) for neg, _, params in kept], total


def _iter_rows(path: Path) -> Iterator[tuple[dict[str, float], float]]:
    if path.stat().st_size > MAX_RESULTS_BYTES:
        raise ValueError(
            f"{path}: {path.stat().st_size} bytes; results of `trms-rt tune` are a few kB per "
            "100 candidates: not such a file"
        )
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or list(reader.fieldnames) != CSV_FIELDS:
            raise ValueError(
                f"{path}: its columns are not those of `trms-rt tune` results ({', '.join(CSV_FIELDS[:3])}, ...)"
            )
        for n, row in enumerate(reader, start=2):
            try:
                params = {k: float(row[k]) for k in SPACE}
                score = float(row["score"])
            except (TypeError, ValueError):
                raise ValueError(f"{path}: row {n} has a value that is not a number") from None
            if not score >= 0.0:  # an excess ≥ 0, inf for a candidate the schema refused; never NaN
                raise ValueError(f"{path}: row {n} has score {score!r}; a candidate's score is a number >= 0 (or inf)")
            if not all(SPACE[k][0] <= v <= SPACE[k][1] for k, v in params.items()):
                raise ValueError(f"{path}: row {n} has a setting outside the search space")
            yield params, score


class EvaluationPool(Protocol):
    """Where evaluations run: a local process pool or a Dask cluster (``trms-rt tune``)."""

    def submit(self, task: Evaluation) -> Any:
        """Start one evaluation; returns a future with ``done()`` and ``result() -> Outcome``."""
        ...

    def wait_first(self, futures: list[Any]) -> None:
        """Block until at least one of ``futures`` is done."""
        ...


def run_study(
    base: dict[str, Any],
    corners: list[str],
    seeds: list[int],
    trials: int,
    score_from: int,
    budget: int,
    results_csv: Path,
    pool: EvaluationPool,
    resume: bool = False,
    sampler_seed: int = 1,
    progress: Any = None,
    parallel: int = 1,
) -> tuple[dict[str, float], float, int]:
    """Optimise with Optuna, evaluations on ``pool``.

    ``parallel`` candidates are in flight at once (TPE with the constant liar, so they differ): as
    soon as one candidate's evaluations are all done it is told and a new one is asked, so the
    workers never wait for a whole batch's slowest evaluation.

    Returns the best (params, score) and how many candidates were evaluated in this call.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists: dict[str, optuna.distributions.BaseDistribution] = {
        k: optuna.distributions.FloatDistribution(lo, hi, log=log) for k, (lo, hi, log) in SPACE.items()
    }
    with warnings.catch_warnings():  # constant_liar is marked experimental; it is what parallel asks need
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(seed=sampler_seed, constant_liar=parallel > 1)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    done = 0
    if resume and results_csv.exists():
        try:
            previous, done = best_rows(results_csv)
        except ValueError as exc:
            raise ConfigError(f"--results: {exc}; --resume continues only a study `trms-rt tune` wrote") from None
        for params, score in previous:  # told as a fresh one is: a candidate that did not run is 1e9, never inf
            value = score if math.isfinite(score) else REFUSED_SCORE
            study.add_trial(optuna.trial.create_trial(params=params, distributions=dists, value=value))
    else:  # the config's own settings first: the search starts from what is shipped
        study.enqueue_trial(current_params(base))
    remaining = max(0, budget - done)
    asked = evaluated = 0
    in_flight: dict[int, tuple[Any, list[Any]]] = {}  # candidate number → (Optuna trial, its futures)
    while evaluated < remaining:
        while len(in_flight) < max(1, parallel) and asked < remaining:
            trial = study.ask(dists)
            asked += 1
            n = done + asked
            tasks = [Evaluation(n, base, trial.params, c, s, trials, score_from) for c in corners for s in seeds]
            in_flight[n] = (trial, [pool.submit(t) for t in tasks])
        # only the running ones: a wait on a list with a finished future returns at once (a busy loop)
        pool.wait_first([f for _, fs in in_flight.values() for f in fs if not f.done()])
        for n in sorted(in_flight):
            trial, futures = in_flight[n]
            if not all(f.done() for f in futures):
                continue
            del in_flight[n]
            mine = [f.result() for f in futures]
            score = candidate_score(mine)
            study.tell(trial, score if math.isfinite(score) else REFUSED_SCORE)
            write_row(results_csv, n, trial.params, mine)
            evaluated += 1
            if progress is not None:
                progress(done + evaluated, budget, score, study.best_value)
    if not study.best_value < REFUSED_SCORE:
        raise ConfigError(
            f"--results {results_csv}: no candidate of the study ran (every score is inf: refused by the config "
            "schema, or no trial finished); nothing to write: check the config with `trms-rt check-config`"
        )
    return dict(study.best_params), float(study.best_value), evaluated


def current_params(base: dict[str, Any]) -> dict[str, float]:
    """The config's values of the searched settings, clipped into the space."""
    out = {}
    for key, (lo, hi, _) in SPACE.items():
        path, _, index = key.partition("[")
        node: Any = base
        for p in path.split("."):
            node = node.get(p, {}) if isinstance(node, dict) else {}
        value = node[int(index.rstrip("]"))] if index and isinstance(node, list) else (lo * hi) ** 0.5
        out[key] = min(hi, max(lo, float(value)))
    return out


def params_overlay(params: dict[str, float], base: dict[str, Any]) -> dict[str, Any]:
    """The best settings as a config overlay (pairs written whole)."""
    full = apply_params(base, params)
    overlay: dict[str, Any] = {}
    for key in params:
        path = key.partition("[")[0].split(".")
        src: Any = full
        dst = overlay
        for p in path[:-1]:
            src = src[p]
            dst = dst.setdefault(p, {})
        dst[path[-1]] = (
            [round(float(v), 6) for v in src[path[-1]]]
            if isinstance(src[path[-1]], list)
            else round(float(src[path[-1]]), 6)
        )
    return overlay
