"""The paper's scenario on the realistic plant: P-type (paper) against the best law, per trial.

Reports per-trial RMS, the trial-to-trial change of the best law's error, and each step's
settling time as a ratio to its minimum-time bound (docs/design.md, minimum-time bounds) with overshoot.

    python studies/scenario.py [--trials 10] [--json out.json] [--seeds 32]

``--seeds N`` also runs the best law with N noise seeds and gives the distribution over the
last 5 trials of each: the single default-seed run above is one draw of a sensitive process.
"""

from __future__ import annotations

import argparse
import json

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.config import load_config
from trms_rt.runtime.trials import iterate_trials


def run(path: str, trials: int, seed: int | None) -> list[dict]:
    cfg = load_config(path)
    return [r.as_dict() for r in iterate_trials(cfg, trials, seed=seed)]


def step_text(s: dict) -> str:
    settle = "never" if s["settling_s"] is None else f"{s['settling_s']:.2f}"
    ratio = "-" if s["ratio"] is None else f"{s['ratio']:.2f}x"
    return f"{s['axis'][0]}@{s['t_s']:g}: {settle} ({ratio}, {s['overshoot_pct']:.1f}%)"


def show(name: str, rows: list[dict]) -> None:
    print(f"\n== {name}")
    print(f"{'trial':>5} {'RMS yaw':>8} {'RMS pitch':>9} {'Δ%':>6}   steps: settling s (ratio to bound, overshoot)")
    prev = None
    for r in rows:
        tot = r["rms_rad"]["yaw"] + r["rms_rad"]["pitch"]
        change = "" if prev is None else f"{100 * (tot - prev) / prev:+6.1f}"
        prev = tot
        steps = "  ".join(step_text(s) for s in r["steps"])
        flag = "" if r["update"] == "accepted" else f"  [{r['update']}: {r['update_reason'] or r['aborted']}]"
        print(f"{r['trial']:5d} {r['rms_rad']['yaw']:8.4f} {r['rms_rad']['pitch']:9.4f} {change:>6}   {steps}{flag}")


def seed_distribution(path: str, trials: int, seeds: int) -> None:
    """Per step over seeds 0..N-1 and the last 5 trials: how often it settles, ratio percentiles."""
    per_step: dict[str, list[tuple[float, float, float]]] = {}
    worst_rise = 0.0
    for seed in range(seeds):
        rows = run(path, trials, seed)
        for a, b in zip(rows, rows[1:]):
            worst_rise = max(worst_rise, *(b["rms_rad"][ax] / a["rms_rad"][ax] - 1 for ax in ("yaw", "pitch")))
        for r in rows[-5:]:
            for st in r["steps"]:
                settle = st["settling_s"] if st["settling_s"] is not None else np.inf
                per_step.setdefault(f"{st['axis']}@{st['t_s']:g}", []).append(
                    (settle, st["ratio"] if st["ratio"] is not None else np.inf, st["overshoot_pct"])
                )
    print(f"\n== best law over {seeds} seeds, trials {trials - 4}-{trials} ({5 * seeds} per step)")
    print(f"{'step':>9} {'<10 s & <=2 %':>13} {'<=1.5x & <=2 %':>14} {'median':>7} {'p90':>7} {'max overshoot':>13}")
    for name, v in per_step.items():
        settle, ratio, over = (np.array(x) for x in zip(*v))
        ok10 = np.mean((settle < 10) & (over <= 2))
        ok15 = np.mean((ratio <= 1.5) & (over <= 2))
        print(
            f"{name:>9} {100 * ok10:12.0f}% {100 * ok15:13.0f}% {np.median(ratio):6.2f}x {np.percentile(ratio, 90):6.2f}x "
            f"{over.max():12.1f}%"
        )
    print(f"largest trial-to-trial rise of one axis' RMS over all seeds: {100 * worst_rise:+.1f}% (goal <= +5%)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--best", default="config/trms.yaml")
    ap.add_argument("--paper", default="config/paper_p_type.yaml")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--json")
    ap.add_argument("--seeds", type=int, default=0, help="also the best law's distribution over this many seeds")
    args = ap.parse_args()
    out = {"paper_p_type": run(args.paper, args.trials, args.seed), "best": run(args.best, args.trials, args.seed)}
    show(f"paper P-type (eq. 30), {args.paper}", out["paper_p_type"])
    show(f"best law, {args.best}", out["best"])
    best = out["best"]
    worst_rise = max(
        (b["rms_rad"]["yaw"] + b["rms_rad"]["pitch"]) / (a["rms_rad"]["yaw"] + a["rms_rad"]["pitch"]) - 1
        for a, b in zip(best, best[1:])
    )
    print(f"\nbest law: largest trial-to-trial rise of RMS (yaw + pitch): {100 * worst_rise:+.1f}% (goal <= +5%)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    if args.seeds:
        seed_distribution(args.best, args.trials, args.seeds)


if __name__ == "__main__":
    main()
