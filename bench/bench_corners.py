"""The shipped config over the plant corners × seeds: the robustness figure of the tuning issue.

For each corner of `trms_rt.offline.tuning.CORNERS` and each of --seeds noise seeds, --trials offline
trials; over trials 6–10 it reports the share of pitch@0 and later pitch steps within 1.5× their
bound, the median yaw ratio, aborts and rejected updates (a thin caller of `tuning.evaluate`).

    python bench/bench_corners.py [--seeds 4] [--trials 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import yaml
from _tree import ROOT

from trms_rt.offline.tuning import CORNERS, Evaluation, Outcome, current_params, evaluate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", type=Path, default=ROOT / "config" / "trms.yaml")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument(
        "--first-seed", type=int, default=1, help="first noise seed (tune uses plant.seed on: check on others)"
    )
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    base = yaml.safe_load(args.config.read_text())
    base.setdefault("bus", {})["dbc_file"] = str(
        (args.config.parent / base["bus"].get("dbc_file", "trms.dbc")).resolve()
    )
    params = current_params(base)
    tasks = [
        Evaluation(0, base, params, c, args.first_seed + s, args.trials, 6) for c in CORNERS for s in range(args.seeds)
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        outcomes = list(pool.map(evaluate, tasks))

    def pct(rows: list[Outcome], label: str) -> str:
        return f"{100 * statistics.mean(o.share_within.get(label, 0.0) for o in rows):.0f}%"

    print(
        f"{'corner':14s} {'p@0 ≤1.5x':>9s} {'p@15 ≤1.5x':>10s} {'yaw@15 median':>13s} {'aborted':>7s} {'rejected/run':>12s}"
    )
    for corner in CORNERS:
        rows = [o for o in outcomes if o.corner == corner]
        y15 = [o.median_ratios.get("yaw@15", 99) for o in rows]
        print(
            f"{corner:14s} {pct(rows, 'pitch@0'):>9s} {pct(rows, 'pitch@15'):>10s} "
            f"{statistics.median(y15):13.2f} {sum(o.aborted for o in rows):7d} {max(o.rejected for o in rows):12d}"
        )
    print("(pitch: share of trials 6–10 within 1.5x of the bound; yaw: median over runs of each run's trials 6–10)")
    upto_one_cycle = [o for o in outcomes if o.corner != "delay +20 ms"]
    pooled = [o.median_ratios.get("yaw@15", 99) for o in upto_one_cycle]
    print(
        f"corners with at most one cycle of delay, seeds {args.first_seed}..{args.first_seed + args.seeds - 1}: "
        f"yaw@15 median {statistics.median(pooled):.2f}, pitch@0 within 1.5x in {pct(upto_one_cycle, 'pitch@0')} "
        f"and pitch@15 in {pct(upto_one_cycle, 'pitch@15')} of trials, aborts {sum(o.aborted for o in upto_one_cycle)}, "
        f"most rejected updates in a run {max(o.rejected for o in upto_one_cycle)}"
    )


if __name__ == "__main__":
    main()
