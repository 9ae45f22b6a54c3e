"""HIL over the loopback bus: lockstep speed, and one real-time trial at 100 Hz.

Starts the hub and the emulator as separate processes (trms_rt/emulator/launcher.py). Prints the
lockstep real-time ratio, and for the real-time trial the SYNC→measurement round trip
(p50/p99/max), cycles without fresh data, and every E2E status that was not OK.

    python bench/bench_hil.py [--trials 10] [--skip-realtime]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.backends.emulated import can_node_backend
from trms_rt.config import load_config
from trms_rt.emulator.launcher import hil_session
from trms_rt.runtime.trials import TrialRun, iterate_trials


def run(cfg, path, trials, events=None):
    with hil_session(cfg, path, events_path=events) as live:
        backend = can_node_backend(live)
        try:
            t = time.perf_counter()
            results = list(iterate_trials(live, trials, TrialRun(backend=backend)))
            wall = time.perf_counter() - t
        finally:
            backend.close()
    return results, wall, backend


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--skip-realtime", action="store_true")
    args = ap.parse_args()
    base = load_config(args.config)
    lock = dataclasses.replace(base, emulator=dataclasses.replace(base.emulator, mode="lockstep"))
    results, wall, be = run(lock, args.config, args.trials)
    rt = np.asarray(be.round_trip_s) * 1e3
    print(
        f"lockstep: {args.trials} trials x {base.trial.duration_s:g} s in {wall:.1f} s = "
        f"{args.trials * base.trial.duration_s / wall:.1f}x real time; round trip p50 {np.percentile(rt, 50):.3f} "
        f"p99 {np.percentile(rt, 99):.3f} ms; problems { {k: v for k, v in be.stats.items() if not k.endswith((':ok', ':initial'))} or 'none' }"
    )
    if args.skip_realtime:
        return
    real = dataclasses.replace(base, emulator=dataclasses.replace(base.emulator, mode="realtime"))
    events = Path(tempfile.mkdtemp()) / "emulator-events.jsonl"
    results, wall, be = run(real, args.config, 1, events)
    node = [json.loads(line) for line in events.read_text().splitlines()]
    timeouts = [e for e in node if e["event"] == "outputs_zeroed" and e.get("why") == "timeout"]
    rt = np.asarray(be.round_trip_s) * 1e3
    n = round(base.trial.duration_s / base.control.sample_time_s) + 1
    lost = {k: v for k, v in be.stats.items() if not k.endswith((":ok", ":initial"))}
    print(
        f"real time: 1 trial of {base.trial.duration_s:g} s at {1 / base.control.sample_time_s:g} Hz took {wall:.2f} s; "
        f"fresh samples {len(rt)}/{n}; SYNC→measurement round trip p50 {np.percentile(rt, 50):.3f} "
        f"p99 {np.percentile(rt, 99):.3f} max {rt.max():.3f} ms; lost/invalid frames: {lost or 'none'}"
    )
    gaps = ", ".join(f"{e['since_last_command_ms']:.0f}" for e in timeouts)
    print(
        f"node: outputs zeroed by command timeout {len(timeouts)} time(s)"
        + (f" (after {gaps} ms without command)" if timeouts else "")
    )
    r = results[0]
    print(
        f"real-time trial RMS yaw {r.rms_rad[0]:.4f} pitch {r.rms_rad[1]:.4f} rad (lockstep trial 1 for comparison above)"
    )


if __name__ == "__main__":
    main()
