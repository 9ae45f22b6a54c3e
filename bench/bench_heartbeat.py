"""HB_CONTROLLER's schedule as the bus sees it: every gap over a HIL run, captured by python-can's logger.

Starts the hub and the emulated node (``trms_rt.emulator.launcher.hil_session``), then
``python -m can.logger`` on the same bus, then the trials (with the config's settle planner, if
any: the planning between trials is where the heartbeat used to stop). The logger's file is read
back with ``can.LogReader`` and the intervals between HB_CONTROLLER frames (0x701) are printed:
mean, p99, max and the count over 1.5 periods (what a node supervising the controller would
call a fault). The C stall witness (``bench/_witness.py``, its own process) says how many host
stalls happened meanwhile, so a long gap can be told apart from one the host made.

    python bench/bench_heartbeat.py -c config/trms.yaml -c config/trms_two_dof.yaml --trials 10
    python bench/bench_heartbeat.py --mode realtime --trials 2

Goal (issue 36): max gap ≤ 150 ms in lockstep and in real time.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _tree  # noqa: F401  (this checkout's trms_rt first)
import can
import numpy as np
from _witness import Witness

from trms_rt.backends.emulated import can_node_backend
from trms_rt.cli.common import loop_for, realtime_setup
from trms_rt.config import load_config
from trms_rt.emulator.launcher import hil_session
from trms_rt.planning.planner import planner_for
from trms_rt.runtime.trials import TrialRun, iterate_trials


def heartbeat_gaps_s(log_path: Path, frame_id: int) -> np.ndarray:
    """Intervals between the frames ``frame_id`` of a python-can log file, s."""
    stamps = [m.timestamp for m in can.LogReader(str(log_path)) if m.arbitration_id == frame_id]
    return np.diff(np.asarray(stamps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", action="append", help="config, again for an overlay (default trms.yaml)")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    args = ap.parse_args()
    paths = args.config or ["config/trms.yaml"]
    print("command:", " ".join(["python", *sys.argv]))
    base = load_config(paths)
    cfg = dataclasses.replace(base, emulator=dataclasses.replace(base.emulator, mode=args.mode))
    out = Path(tempfile.mkdtemp(prefix="trms-hb-")) / "bus.log"
    witness = Witness(3600).start()
    with hil_session(cfg, paths) as live:
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "remote", "-c", live.bus.channel, "-f", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(1.5)  # the logger is connected before the first frame of the run
        if logger.poll() is not None:
            sys.exit(f"bench_heartbeat: python -m can.logger exited: {logger.stderr.read() if logger.stderr else ''}")
        backend = can_node_backend(live)
        hb_id = backend.ids["HB_CONTROLLER"]
        t0 = time.perf_counter()
        try:
            with realtime_setup(live, backend.realtime), planner_for(live) as planner:
                results = list(
                    iterate_trials(
                        live, args.trials, TrialRun(backend=backend, planner=planner, loop=loop_for(live, backend))
                    )
                )
        finally:
            backend.close()
            wall = time.perf_counter() - t0
            time.sleep(0.3)
            logger.send_signal(signal.SIGINT)
            logger.wait(timeout=10)
    witness.stop()
    gaps = heartbeat_gaps_s(out, hb_id)
    if len(gaps) < 10:
        sys.exit(f"bench_heartbeat: only {len(gaps) + 1} HB_CONTROLLER frames in {out}: the capture did not run")
    period = base.bus.heartbeat_period_s or 0.1
    ms = gaps * 1e3
    print(
        f"{args.mode}: {len(results)} trials in {wall:.1f} s; {len(gaps) + 1} HB_CONTROLLER frames captured "
        f"by python -m can.logger ({out})"
    )
    print(
        f"  interval mean {ms.mean():.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms; "
        f"over 1.5 periods ({1.5 * period * 1e3:.0f} ms): {int(np.sum(gaps > 1.5 * period))}; goal max ≤ 150 ms"
    )
    print(f"  {witness.summary()}")


if __name__ == "__main__":
    main()
