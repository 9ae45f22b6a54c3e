"""The paper's scenario on the realistic plant: P-type (paper) against the best law, per trial.

Reports per-trial RMS, the trial-to-trial change of the best law's error, and each step's
settling time as a ratio to its minimum-time bound (DESIGN.md §2) with overshoot.

    python bench/bench_scenario.py [--trials 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import json

from trms_rt.config import load_config
from trms_rt.trials import iterate_trials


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--best", default="config/trms.yaml")
    ap.add_argument("--paper", default="config/paper_p_type.yaml")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--json")
    args = ap.parse_args()
    out = {"paper_p_type": run(args.paper, args.trials, args.seed), "best": run(args.best, args.trials, args.seed)}
    show(f"paper P-type (eq. 30), {args.paper}", out["paper_p_type"])
    show(f"best law, {args.best}", out["best"])
    best = out["best"]
    worst_rise = max((b["rms_rad"]["yaw"] + b["rms_rad"]["pitch"]) / (a["rms_rad"]["yaw"] + a["rms_rad"]["pitch"]) - 1
                     for a, b in zip(best, best[1:]))
    print(f"\nbest law: largest trial-to-trial rise of RMS (yaw + pitch): {100 * worst_rise:+.1f}% (goal <= +5%)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
