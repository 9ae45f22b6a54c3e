"""Robustness: plant inertia ±30 % and thrust ±20 % against the controller's nominal model.

Runs N trials (default 50) at each corner and reports divergence (aborts), the first/last/worst
RMS, and rejected updates.

    python bench/bench_robustness.py [--trials 50]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.config import load_config
from trms_rt.runtime.trials import iterate_trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--trials", type=int, default=50)
    args = ap.parse_args()
    base = load_config(args.config)
    print(
        f"{'inertia':>7} {'thrust':>6} {'aborted':>7} {'rejected':>8} {'RMS y first/last/max':>24} "
        f"{'RMS p first/last/max':>24}"
    )
    for inertia, thrust in itertools.product((0.7, 1.0, 1.3), (0.8, 1.0, 1.2)):
        cfg = dataclasses.replace(
            base, plant=dataclasses.replace(base.plant, inertia_scale=inertia, thrust_scale=thrust)
        )
        rs = list(iterate_trials(cfg, args.trials))
        y = np.array([r.rms_rad[0] for r in rs])
        p = np.array([r.rms_rad[1] for r in rs])
        ab = sum(r.aborted is not None for r in rs)
        rej = sum(not r.update.accepted for r in rs)
        print(
            f"{inertia:7.1f} {thrust:6.1f} {ab:7d} {rej:8d} {y[0]:8.4f}/{y[-1]:.4f}/{y.max():.4f} "
            f"{p[0]:8.4f}/{p[-1]:.4f}/{p.max():.4f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
