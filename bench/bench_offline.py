"""Offline speed: one 30 s trial (plant at 1 kHz + controller at 100 Hz) and one ILC update.

Prints distributions (the machine is shared: no thresholds here), and the real-time ratio.
Goal from the issue: trial <= 0.3 s (>= 100x real time), ILC update <= 20 ms.

    python bench/bench_offline.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import time

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.backends.sim import SimBackend
from trms_rt.config import load_config
from trms_rt.control.ilc import ilc_update, initial_state
from trms_rt.runtime.trials import initial_feedforward, learning_error, make_scenario, outer_saturation, run_trial


def pct(x: list[float]) -> str:
    a = np.asarray(x) * 1e3
    return f"p50 {np.percentile(a, 50):7.2f}  p90 {np.percentile(a, 90):7.2f}  max {a.max():7.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    sc = make_scenario(cfg)
    setup = time.perf_counter() - t0
    pose = cfg.trial.initial_angles_rad
    ff = initial_feedforward(sc, pose)
    backend = SimBackend(cfg)
    trial, update = [], []
    state = initial_state(ff)
    for _ in range(args.repeat):
        t = time.perf_counter()
        backend.begin_trial(pose, 0)
        rec = run_trial(sc, backend, pose, state.feedforward)
        trial.append(time.perf_counter() - t)
        err, sat = learning_error(sc, rec), outer_saturation(sc, rec.saturated)
        t = time.perf_counter()
        state, _ = ilc_update(sc.ilc, state, err, sat, True)
        update.append(time.perf_counter() - t)
    dur = cfg.trial.duration_s
    print(
        f"config {cfg.source}: {dur:g} s trial, plant {cfg.plant.integration_rate_hz:g} Hz, "
        f"controller {1 / cfg.control.sample_time_s:g} Hz, ILC {sc.n_outer} samples/axis ({cfg.ilc.law})"
    )
    print(f"scenario setup (lifted matrices, gains): {setup * 1e3:.1f} ms, once")
    print(
        f"trial      {pct(trial)}   -> {dur / np.median(trial):.0f}x real time (median), "
        f"{dur / np.max(trial):.0f}x (worst)   goal: <= 300 ms"
    )
    print(f"ILC update {pct(update)}   goal: <= 20 ms")


if __name__ == "__main__":
    main()
