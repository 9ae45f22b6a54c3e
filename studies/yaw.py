"""Yaw at its bound: the figures of the yaw issue over noise seeds, for one or more configs.

For each config, ``--seeds`` noise seeds × ``--trials`` trials (learning in between), and over
trials 6–10 of every seed:

* each step's settling time as a ratio to its minimum-time bound: share within 1.5× with
  overshoot ≤ 2 %, median, p90, worst overshoot;
* the start excursion, max |yaw − raw reference| over the first 5 s, in trial 1 and trial 5
  (median, p90, max, share ≤ 0.05 rad);
* the yaw learning RMS (against the learning reference) trial 1 → trial N, its fall ratio and
  the largest trial-to-trial rise;
* aborts, rejected updates, the wall time of one trial and of one ILC update.

With ``settle_plan.after_trial`` > 0 the seeds run one after another (the planner has its own
worker processes) and a trial's wall time includes the plan after it. ``--json`` keeps every
run's rows too. ``--runs FILE`` appends each run to FILE (JSON lines) as it ends, and a rerun with
the same FILE takes the runs already there instead of running them again: a long bench that is
stopped keeps what it measured.

    python studies/yaw.py [-c config/trms.yaml ...] [--seeds 32] [--trials 10] [--workers 2]
                              [--json OUT.json] [--runs RUNS.jsonl]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np
from _tree import ROOT

from trms_rt.config import load_config
from trms_rt.planning.planner import planner_for
from trms_rt.runtime.trials import iterate_trials

START_WINDOW_S = 5.0


def one_seed(job: tuple[str, int, int]) -> dict:
    path, seed, trials = job
    cfg = load_config(path)
    excursion: list[float] = []

    def on_record(k: int, rec) -> None:
        first = rec.t_s[: len(rec.angles_rad)] < START_WINDOW_S
        err = np.abs(rec.angles_rad[first, 0] - rec.reference_rad[first, 0])
        excursion.append(float(err.max()) if err.size else float("nan"))

    rows = []
    with planner_for(cfg) as planner:
        for r in iterate_trials(cfg, trials, seed=seed, on_record=on_record, planner=planner):
            rows.append(r.as_dict())
    for d, e in zip(rows, excursion):
        d["start_excursion_rad"] = e
    return {"seed": seed, "rows": rows}


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q, method="nearest")) if len(x) else float("nan")  # inf-safe


def summarise(path: str, runs: list[dict], trials: int) -> dict:
    per_step: dict[str, list[tuple[float, float]]] = {}
    rises, falls, exc1, exc5 = [], [], [], []
    aborts = rejected = 0
    wall = []
    for run in runs:
        rows = run["rows"]
        ly = [r["learning_rms_rad"]["yaw"] for r in rows]
        falls.append(ly[0] / ly[-1] if ly[-1] > 0 else float("inf"))
        rises.append(max((b / a - 1) for a, b in zip(ly, ly[1:])))
        exc1.append(rows[0]["start_excursion_rad"])
        exc5.append(rows[min(4, len(rows) - 1)]["start_excursion_rad"])
        aborts += sum(1 for r in rows if r["aborted"])
        rejected = max(rejected, sum(1 for r in rows if r["update"] != "accepted"))
        wall += [r["wall_s"] for r in rows]
        for r in rows[5:]:
            for st in r["steps"]:
                ratio = st["ratio"] if st["ratio"] is not None else np.inf
                per_step.setdefault(f"{st['axis']}@{st['t_s']:g}", []).append((ratio, st["overshoot_pct"]))
    steps = {}
    for name, v in per_step.items():
        ratio, over = (np.array(x) for x in zip(*v))
        steps[name] = {
            "within_1p5_pct": 100 * float(np.mean((ratio <= 1.5) & (over <= 2))),
            "settled_pct": 100 * float(np.mean(np.isfinite(ratio))),
            "median": float(np.median(ratio)),
            "p90": pct(ratio, 90),
            "max": float(ratio.max()),
            "max_overshoot_pct": float(over.max()),
            "n": len(ratio),
        }
    e1, e5 = np.array(exc1), np.array(exc5)
    return {
        "config": path,
        "seeds": len(runs),
        "steps": steps,
        "start_excursion_trial1_rad": {"median": float(np.median(e1)), "max": float(e1.max())},
        "start_excursion_trial5_rad": {
            "median": float(np.median(e5)),
            "p90": pct(e5, 90),
            "max": float(e5.max()),
            "within_0p05_pct": 100 * float(np.mean(e5 <= 0.05)),
        },
        "yaw_learning_fall": {"median": float(np.median(falls)), "min": float(np.min(falls))},
        "yaw_learning_worst_rise_pct": 100 * float(np.max(rises)),
        "runs_with_rise_over_5pct": int(sum(r > 0.05 for r in rises)),
        "rows": {run["seed"]: run["rows"] for run in runs},
        "aborts": aborts,
        "max_rejected_per_run": rejected,
        "trial_wall_s_median": float(np.median(wall)),
    }


def show(s: dict) -> None:
    print(f"\n== {s['config']}: {s['seeds']} seeds, trials 6-10")
    print(f"{'step':>9} {'<=1.5x&<=2%':>11} {'settled':>7} {'median':>7} {'p90':>7} {'max':>7} {'max over':>8}")
    for name, v in s["steps"].items():
        print(
            f"{name:>9} {v['within_1p5_pct']:10.0f}% {v['settled_pct']:6.0f}% {v['median']:6.2f}x {v['p90']:6.2f}x "
            f"{v['max']:6.2f}x {v['max_overshoot_pct']:7.1f}%"
        )
    e1, e5 = s["start_excursion_trial1_rad"], s["start_excursion_trial5_rad"]
    print(
        f"start excursion |yaw - ref| first {START_WINDOW_S:g} s: trial 1 median {e1['median']:.3f} rad; trial 5 "
        f"median {e5['median']:.3f}, p90 {e5['p90']:.3f}, max {e5['max']:.3f} rad, <= 0.05 in {e5['within_0p05_pct']:.0f}%"
    )
    f = s["yaw_learning_fall"]
    print(
        f"yaw learning RMS trial 1 / trial N: median {f['median']:.2f}x, min {f['min']:.2f}x; "
        f"worst trial-to-trial rise {s['yaw_learning_worst_rise_pct']:+.1f}%, "
        f"over +5 % in {s['runs_with_rise_over_5pct']} of {s['seeds']} runs"
    )
    print(
        f"aborts {s['aborts']}, most rejected updates in one run {s['max_rejected_per_run']}, "
        f"trial wall time median {s['trial_wall_s_median']:.2f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", nargs="+", default=[str(ROOT / "config" / "trms.yaml")])
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the summaries here")
    ap.add_argument("--runs", type=Path, help="JSON lines: each run appended as it ends, and reused by a rerun")
    args = ap.parse_args()
    done = _read_runs(args.runs) if args.runs else {}
    out = []
    for path in args.config:
        t0 = time.perf_counter()
        runs = [done[(path, seed, args.trials)] for seed in range(args.seeds) if (path, seed, args.trials) in done]
        jobs = [(path, seed, args.trials) for seed in range(args.seeds) if (path, seed, args.trials) not in done]
        if runs:
            print(f"  {len(runs)} run(s) of {path} taken from {args.runs}", file=sys.stderr)
        if load_config(path).settle_plan.after_trial > 0:  # the planner has its own worker processes
            for job in jobs:
                runs.append(_kept(one_seed(job), job, args.runs))
                print(f"  seed {job[1]} done, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        else:
            with multiprocessing.Pool(args.workers) as pool:
                runs += [_kept(run, job, args.runs) for job, run in zip(jobs, pool.map(one_seed, jobs))]
        runs.sort(key=lambda run: run["seed"])
        s = summarise(path, runs, args.trials)
        s["wall_s"] = time.perf_counter() - t0
        show(s)
        out.append(s)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


def _read_runs(path: Path) -> dict[tuple[str, int, int], dict]:
    if not path.exists():
        return {}
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise SystemExit(
            f"--runs {path}: cannot be read ({exc.strerror}); give a file this bench may append to"
        ) from None
    runs = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            run = json.loads(line)
            runs[(run["config"], run["seed"], run["trials"])] = run
        except (ValueError, KeyError, TypeError) as exc:
            raise SystemExit(
                f"--runs {path}:{number}: not a run this bench wrote ({type(exc).__name__}: {exc}); "
                "remove that line, or give another file"
            ) from None
    return runs


def _kept(run: dict, job: tuple[str, int, int], path: Path | None) -> dict:
    """``run`` with its job, appended to ``path`` (one line, flushed) when given."""
    run = {"config": job[0], "trials": job[2], **run}
    if path is not None:
        with path.open("a") as f:
            f.write(json.dumps(run) + "\n")
    return run


if __name__ == "__main__":
    main()
