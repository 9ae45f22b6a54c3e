"""`trms-rt tune` speed-up with local workers: the same study with 1 and with 2 worker processes.

Each candidate runs plants × seeds evaluations (here 4 plants × 1 seed × 3 trials of the shipped
30 s scenario); the pool runs them in parallel. Prints the wall time of each and the ratio.

    python bench/bench_tune.py [--budget 4] [--trials 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=int, default=4)
    ap.add_argument("--trials", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_tune"))
    walls = {}
    for workers in (1, 2):
        t0 = time.perf_counter()
        subprocess.run(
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
                "1",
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
        )
        walls[workers] = time.perf_counter() - t0
        print(f"{workers} worker(s): {walls[workers]:.1f} s for {args.budget} candidates", flush=True)
    print(f"speed-up with 2 workers: {walls[1] / walls[2]:.2f}x")


if __name__ == "__main__":
    main()
