"""The trms-rt loop against the OS's own timer latency (cyclictest), back to back, same machine.

For each rate: cyclictest (Debian rt-tests) at the same interval and priority, and the
trms-rt loop — a real trial (controller + in-process plant + MCAP logging) paced by the
FixedRateLoop on the wall clock — take turns in ``--block`` second blocks until each has run
``--duration``, so both sample the same noise of a shared machine. Printed per rate: wake latency
p50/p99/max of both and the p99 ratio (goal ≤ 1.5×), compute p99 (measurement complete →
command sent; goal ≤ 100 µs) on the wall clock and as the control thread's CPU time, overruns,
and how many of the late wakes (≥ 1 ms) and overruns fell on a host stall that the C stall
witness (``bench/_witness.py``: its own process, SCHED_FIFO 95, one thread per CPU) saw within a
cycle of them. The bench stops with an error when a block's log failed (it would not be a logging run).

    python bench/bench_loop.py --duration 600 --rates 100      # the ≥ 10 min run at 100 Hz
    python bench/bench_loop.py --duration 60 --rates 1000
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import math
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np
from _witness import Witness

from trms_rt.config import load_config
from trms_rt.logs.recorder import Recorder
from trms_rt.runtime.loop import FixedRateLoop, OverrunPolicy, WallClock
from trms_rt.runtime.rtsetup import prepare_realtime
from trms_rt.runtime.trials import TrialRun, iterate_trials


def cyclictest(rate_hz: float, duration_s: float, priority: int) -> dict:
    exe = shutil.which("cyclictest")
    if exe is None:
        raise SystemExit("cyclictest not found: apt-get install rt-tests")
    interval_us = round(1e6 / rate_hz)
    cmd = [exe, "-m", "-q", "-t", "1", "-i", str(interval_us), "-D", f"{int(duration_s)}s", "-h", "20000"]
    cmd += ["-p", str(priority)] if priority else []
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    hist = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", out, flags=re.M)]
    lat = np.array([a for a, _ in hist], dtype=float)
    cnt = np.array([b for _, b in hist], dtype=float)
    cum = np.cumsum(cnt) / cnt.sum()
    overflows = re.search(r"# Histogram Overflows: (\d+)", out)
    mx = re.search(r"# Max Latencies: (\d+)", out)
    return {
        "p50": float(lat[np.searchsorted(cum, 0.5)]),
        "p99": float(lat[np.searchsorted(cum, 0.99)]),
        "max": float(mx.group(1)) if mx else float(lat[cnt > 0].max()),
        "n": int(cnt.sum()),
        "overflows": int(overflows.group(1)) if overflows else 0,
        "hist": (lat, cnt),
    }


def merge_histograms(runs: list[dict]) -> dict:
    """Percentiles of several cyclictest runs together."""
    lat = runs[0]["hist"][0]
    cnt = sum(r["hist"][1] for r in runs)
    cum = np.cumsum(cnt) / cnt.sum()
    return {
        "p50": float(lat[np.searchsorted(cum, 0.5)]),
        "p99": float(lat[np.searchsorted(cum, 0.99)]),
        "max": max(r["max"] for r in runs),
        "n": int(cnt.sum()),
        "overflows": sum(r["overflows"] for r in runs),
    }


_BLOCKS = itertools.count(1)  # numbers each block's log


def trms_loop(
    config: str,
    rate_hz: float,
    duration_s: float,
    log_dir: Path | None,
    switch_interval_s: float | None = None,
    spin_us: float | None = None,
) -> dict:
    cfg = load_config(config)
    loop_cfg = dataclasses.replace(cfg.loop, pause_s=1.0, overrun_limit=10**5)
    if spin_us is not None:
        loop_cfg = dataclasses.replace(loop_cfg, spin_us=spin_us)
    if switch_interval_s:
        loop_cfg = dataclasses.replace(loop_cfg, gil_switch_interval_s=switch_interval_s)
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, sample_time_s=1.0 / rate_hz), loop=loop_cfg)
    # one trial per block (the square wave's 30 s period repeats in a longer one)
    cfg = dataclasses.replace(cfg, trial=dataclasses.replace(cfg.trial, duration_s=duration_s, step_bounds=()))
    n_cycles = math.ceil(duration_s * rate_hz * 1.2)
    loop = FixedRateLoop(
        cfg.control.sample_time_s, WallClock(cfg.loop.spin_us), OverrunPolicy(10**5, 1.0, 0.0), stats_window=n_cycles
    )
    trials = 1
    # each cycle's wake (monotonic ns), to put a late cycle beside the witness's stalls; the loop
    # re-phases after an overrun, so start + k · period would not say when cycle k woke
    wakes: list[int] = []
    plain_wait = loop.wait

    def wait_noting_wake():
        tick = plain_wait()
        wakes.append(tick.wake_ns)
        return tick

    loop.wait = wait_noting_wake  # type: ignore[method-assign]
    # a fresh log per block: the log is created exclusively, and a reused name left blocks 2.. without
    # logging ("File exists; policy continue"), lighter than the run they claim to measure
    log_path = log_dir / f"loop{rate_hz:g}-{next(_BLOCKS)}.mcap" if log_dir else None
    rec = Recorder(log_path) if log_path else contextlib.nullcontext()
    with rec:  # the writer thread exists before the RT setup
        rec = rec if log_dir else None
        rt = prepare_realtime(cfg.loop)
        for line in rt.lines():
            print(f"  real-time setup: {line}")
        t0 = time.monotonic()
        results = list(iterate_trials(cfg, trials, TrialRun(recorder=rec, loop=loop)))
        wall = time.monotonic() - t0
        rt.release()
    if rec is not None and rec.error:  # what this block measures is not a logging loop: stop, do not report it
        raise SystemExit(f"bench_loop: logging to {log_path} failed ({rec.error}); the block is not a logging run")
    st = loop.stats()
    k = loop.cycles
    return {
        "wake_raw": loop.wake_latency_us._buf[:k].copy(),
        "compute_raw": loop.compute_us._buf[:k].copy(),
        "compute_cpu_raw": loop.compute_cpu_us._buf[: min(k, loop.compute_cpu_us._n)].copy(),
        "wake_s": np.asarray(wakes[:k], dtype=np.int64) / 1e9,  # monotonic
        "period_s": 1.0 / rate_hz,
        "overrun_cycles": np.flatnonzero(loop.cycle_us._buf[:k] > 1e6 / rate_hz),
        "cycle_raw": loop.cycle_us._buf[:k].copy(),
        "overruns": st["overruns"],
        "cycles": st["cycles"],
        "wall_s": wall,
        "trials": len(results),
        "dropped": rec.dropped if rec else 0,
        "aborted": sum(r.aborted is not None for r in results),
    }


def on_stalls(runs: list[dict], stalls: list[tuple[float, float]]) -> tuple[int, int, int]:
    """(wakes ≥ 1 ms late, of them within a cycle of a witnessed stall, overruns within one)."""
    spans = np.array(stalls) if stalls else np.zeros((0, 2))  # (start, end) monotonic s: Witness.stalls_s

    def near(t: np.ndarray, period_s: float) -> int:
        if not len(spans) or not len(t):
            return 0
        hit = (spans[None, :, 0] <= t[:, None] + period_s) & (spans[None, :, 1] >= t[:, None] - period_s)
        return int(np.count_nonzero(hit.any(axis=1)))

    late = late_on = over_on = 0
    for r in runs:
        idx = np.flatnonzero(r["wake_raw"] >= 1000.0)
        late += len(idx)
        late_on += near(r["wake_s"][idx], r["period_s"])
        over_on += near(r["wake_s"][r["overrun_cycles"]], r["period_s"])
    return late, late_on, over_on


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--duration", type=float, default=600.0, help="s per measurement (each of cyclictest and trms-rt)")
    ap.add_argument(
        "--block",
        type=float,
        default=60.0,
        help="s per alternating block: cyclictest and trms-rt take turns, so both see the same "
        "noise of a shared machine (default 60)",
    )
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0], help="Hz")
    ap.add_argument("--no-log", action="store_true", help="without the MCAP writer thread (to see its cost)")
    ap.add_argument("--switch-interval", type=float, help="override loop.gil_switch_interval_s")
    ap.add_argument(
        "--spin",
        type=float,
        nargs="+",
        default=[None],
        help="loop.spin_us values to measure (default: the config's); 0 = sleep only",
    )
    ap.add_argument("--skip-cyclictest", action="store_true")
    args = ap.parse_args()
    prio = load_config(args.config).loop.sched_priority
    # beside every block: a bad cycle on a witnessed stall is the host's
    witness = Witness(len(args.rates) * 2 * (args.duration + 5) * max(1, len(args.spin)) + 60)
    witness.start()
    blocks = max(1, math.ceil(args.duration / args.block))
    block_s = args.duration / blocks
    kept: dict[tuple[float, str], list[dict]] = {}
    with tempfile.TemporaryDirectory() as d:
        for rate in args.rates:
            print(
                f"== {rate:g} Hz: {blocks} alternating blocks of {block_s:g} s each for cyclictest and trms-rt ==",
                flush=True,
            )
            cts: list[dict] = []
            loops: dict = {spin: [] for spin in args.spin}
            for _ in range(blocks):
                if not args.skip_cyclictest:
                    cts.append(cyclictest(rate, block_s, prio))
                for spin in args.spin:
                    loops[spin].append(
                        trms_loop(
                            args.config, rate, block_s, None if args.no_log else Path(d), args.switch_interval, spin
                        )
                    )
            ct = merge_histograms(cts) if cts else {"p50": 0, "p99": 0, "max": 0, "n": 0, "overflows": 0}
            print(
                f"cyclictest : wake p50 {ct['p50']:.0f} µs  p99 {ct['p99']:.0f} µs  max {ct['max']:.0f} µs  "
                f"({ct['n']} samples, {ct['overflows']} over 20 ms)"
            )
            for spin, runs in loops.items():
                w = np.concatenate([r["wake_raw"] for r in runs])
                c = np.concatenate([r["compute_raw"] for r in runs])
                cpu = np.concatenate([r["compute_cpu_raw"] for r in runs])
                cyc = np.concatenate([r["cycle_raw"] for r in runs])
                over = sum(r["overruns"] for r in runs)
                n = len(w)
                label = "trms-rt" if spin is None else f"spin {spin:g}"
                p = lambda x, q: float(np.percentile(x, q))
                print(
                    f"{label:11s}: wake p50 {p(w, 50):.0f} µs  p99 {p(w, 99):.0f} µs  max {w.max():.0f} µs  "
                    f"({n} cycles, {sum(r['trials'] for r in runs)} trials)"
                )
                print(
                    f"             compute p50 {p(c, 50):.0f} µs  p99 {p(c, 99):.0f} µs  max {c.max():.0f} µs "
                    f"(goal p99 ≤ 100 µs); cycle incl. plant p99 {p(cyc, 99):.0f} µs"
                )
                print(
                    f"             compute CPU time p50 {p(cpu, 50):.0f} µs  p99 {p(cpu, 99):.0f} µs  max {cpu.max():.0f} µs "
                    "(thread CPU: what the host's steal does not change)"
                )
                print(
                    f"             overruns {over} of {n}; log drops {sum(r['dropped'] for r in runs)}; "
                    f"aborted trials {sum(r['aborted'] for r in runs)}"
                )
                kept[(rate, label)] = runs
                print(
                    f"             ratio p99 wake latency / cyclictest = {p(w, 99) / max(ct['p99'], 1.0):.2f}x "
                    f"(goal ≤ 1.5x)",
                    flush=True,
                )
    witness.stop()
    print(witness.summary())
    stalls = witness.stalls_s()
    for (rate, label), runs in kept.items():
        late, late_on, over_on = on_stalls(runs, stalls)
        over = sum(r["overruns"] for r in runs)
        print(
            f"{rate:g} Hz {label}: wakes ≥ 1 ms late {late}, {late_on} of them within a cycle of a witnessed stall; "
            f"overruns {over}, {over_on} on one"
        )


if __name__ == "__main__":
    main()
