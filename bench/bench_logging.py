"""Logging overhead: enqueue cost on the control path, sustained writer throughput, file size per hour.

1. enqueue: ``Recorder.cycle`` timed per call while the writer thread runs, paced at
   1 kHz (the loop's fastest rate) and in a tight burst; p50/p99/max in µs.
2. sustained: a producer enqueues as fast as the queue takes records (never dropping);
   records/s from the first enqueue until the file is finished.
3. size: a real 10-trial `simulate --log` run; MB per hour at 100 Hz.

    python bench/bench_logging.py [--records 200000] [--trials 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.config import load_config
from trms_rt.logs.recorder import CYCLE_FIELDS, Recorder
from trms_rt.runtime.trials import TrialRun, iterate_trials


def sample_values(i: int) -> tuple:
    rng = np.random.default_rng(i)
    v = [float(x) for x in rng.normal(size=len(CYCLE_FIELDS))]
    v[0], v[1], v[2], v[3], v[4] = 1, i, i * 0.01, time.perf_counter_ns(), 15_000
    v[-6:] = [False, True, True, "OK", False, ""]
    return tuple(v)


def enqueue_times(path: Path, n: int, period_s: float) -> np.ndarray:
    values = sample_values(0)
    times = np.empty(n)
    with Recorder(path, queue_size=65536) as rec:
        next_t = time.perf_counter()
        for i in range(n):
            if period_s:
                next_t += period_s
                while time.perf_counter() < next_t:
                    pass
            t = time.perf_counter_ns()
            rec.cycle(i * 10_000_000, values)
            times[i] = time.perf_counter_ns() - t
        dropped = rec.dropped
    if dropped:
        print(f"  (dropped {dropped} records)")
    return times / 1000.0


def sustained(path: Path, n: int) -> tuple[float, int]:
    values = sample_values(1)
    rec = Recorder(path, queue_size=8192).start()
    t0 = time.perf_counter()
    for i in range(n):
        while len(rec.q) > 8000:
            time.sleep(0.0005)
        rec.cycle(i * 10_000_000, values)
    stats = rec.close()
    return n / (time.perf_counter() - t0), stats["dropped"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--records", type=int, default=200_000, help="records for the throughput test")
    ap.add_argument("--trials", type=int, default=10, help="simulated trials for the file-size figure")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for label, period in (("paced 1 kHz", 0.001), ("tight burst", 0.0)):
            us = enqueue_times(tmp / f"enq{period}.mcap", 20_000, period)
            print(
                f"enqueue {label:12s}: p50 {np.percentile(us, 50):.2f} µs  p99 {np.percentile(us, 99):.2f} µs  "
                f"p99.9 {np.percentile(us, 99.9):.2f} µs  max {us.max():.1f} µs  (goal p99 ≤ 10 µs)"
            )
        rate, dropped = sustained(tmp / "rate.mcap", args.records)
        print(
            f"sustained writer: {rate:,.0f} records/s over {args.records} records, {dropped} dropped "
            f"(goal ≥ 20,000/s; 100 Hz needs 100/s)"
        )
        cfg = load_config(args.config)
        path = tmp / "run.mcap"
        with Recorder(path, wait_when_full=True) as rec:
            for _ in iterate_trials(cfg, args.trials, TrialRun(recorder=rec)):
                pass
        assert rec.dropped == 0 and rec.written == args.trials * (cfg.trial.duration_s / cfg.control.sample_time_s + 2)
        hours = args.trials * cfg.trial.duration_s / 3600
        mb = path.stat().st_size / 1e6
        print(
            f"file size: {mb:.2f} MB for {args.trials} × {cfg.trial.duration_s:g} s at "
            f"{1 / cfg.control.sample_time_s:g} Hz = {mb / hours:.1f} MB per hour "
            f"({path.stat().st_size / (args.trials * cfg.trial.duration_s / cfg.control.sample_time_s):.0f} B/cycle)"
        )


if __name__ == "__main__":
    main()
