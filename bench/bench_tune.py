"""`trms-rt tune` speed-up with local workers: the same study with 1 and with 2 worker processes.

Each candidate runs plants × seeds evaluations (here 4 plants × --seeds seeds × --trials trials of
the shipped 30 s scenario); with N workers the study keeps N candidates in flight and asks the next
as soon as one is done. Prints, for 1 and 2 workers, the study's own wall time (what
`tune` reports: asking, evaluating, telling) and the whole command's (with the start-up of Python,
Optuna and the pool), and the ratios.

    python bench/bench_tune.py [--budget 8] [--trials 5] [--seeds 2]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _tree import ROOT


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=8)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_tune"))
    walls: dict[int, float] = {}
    study: dict[int, float] = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "trms_rt",
                "tune",
                "-c",
                str(ROOT / "config" / "trms.yaml"),
                "--budget",
                str(args.budget),
                "--trials",
                str(args.trials),
                "--score-from",
                "2",
                "--seeds",
                str(args.seeds),
                "--plants",
                "nominal,inertia x1.3,thrust x0.8,delay +10 ms",
                "--workers",
                str(workers),
                "--results",
                str(tmp / f"r{workers}.csv"),
                "-o",
                str(tmp / f"t{workers}.yaml"),
            ],
            check=True,
            capture_output=True,
            text=True,
        )
        walls[workers] = time.perf_counter() - t0
        study[workers] = float(re.search(r"evaluated in ([0-9.]+) s", proc.stdout).group(1))
        print(
            f"{workers} worker(s): study {study[workers]:.1f} s, command {walls[workers]:.1f} s "
            f"for {args.budget} candidates",
            flush=True,
        )
    print(f"speed-up with 2 workers: study {study[1] / study[2]:.2f}x, command {walls[1] / walls[2]:.2f}x")


if __name__ == "__main__":
    main()
