"""Codec cost per control cycle: the compiled codec against cantools, interleaved in one run.

One cycle = SYNC + CMD (controller) and MEAS_ANGLES + MEAS_ROTOR (node), encoded with
counter and CRC and decoded with the CRC and range checks, both directions; the heartbeats
(10 Hz) are amortised over 10 cycles. Each cycle runs both paths, in alternating order, and
records wall-clock and thread CPU time (CLOCK_THREAD_CPUTIME_ID) of each: the CPU time is what
the code costs, the difference to wall time is time the thread did not run (host steal).
Before the figures the bench checks that both paths give the same bytes and values, and it
prints its command, so the figure is of a codec that works.

    python bench/bench_codec.py [--cycles 20000] [--dbc config/trms.dbc]

Goal (issue 38): the compiled path ≥ 3× faster per cycle than cantools, E2E included.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.protocol.codec import Protocol


def cycle_frames(k: int) -> list[tuple[str, dict, int]]:
    """The frames of cycle ``k`` as (name, values, counter): built before the clock starts."""
    res = 2 * np.pi / 4096
    c16 = k & 0xFFFF
    frames = [
        ("SYNC", {"Cycle": c16}, 0),
        ("CMD", {"Arm": 1, "Cycle": c16, "VoltageTail": 0.5, "VoltageMain": 1.9}, k),
        ("MEAS_ANGLES", {"NodeState": 2, "Yaw": 100 * res, "Pitch": -200 * res}, k),
        ("MEAS_ROTOR", {"Flags": 0, "Cycle": c16, "OmegaTail": 12.3, "OmegaMain": 200.0}, k),
    ]
    if k % 10 == 0:
        frames += [("HB_IONODE", {"State": 5, "BootCount": 0}, k), ("HB_CONTROLLER", {"State": 5}, k)]
    return frames


def one_cycle(
    encode: Callable[[str, dict, int], bytes],
    decode: Callable[[int, bytes], object],
    ids: dict,
    frames: list[tuple[str, dict, int]],
) -> None:
    """Encode and decode ``frames`` through ``encode``/``decode``."""
    for name, values, counter in frames:
        decode(ids[name], encode(name, values, counter))


def check_agree(p: Protocol, ids: dict) -> None:
    """Exit with an error when the two paths do not give the same frames (nothing to time then)."""
    frames: list[tuple[str, bytes, bytes]] = []

    def both(name: str, values: dict, counter: int) -> bytes:
        a, b = p.encode(name, values, counter), p.reference_encode(name, values, counter)
        frames.append((name, a, b))
        return a

    for k in range(30):
        one_cycle(both, lambda i, d: None, ids, cycle_frames(k))
    for name, a, b in frames:
        if a != b or p.decode(ids[name], a) != p.reference_decode(ids[name], b):
            sys.exit(f"bench_codec: {name} differs between the compiled codec and cantools: {a.hex()} / {b.hex()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dbc", default="config/trms.dbc")
    ap.add_argument("--cycles", type=int, default=20000)
    args = ap.parse_args()
    print("command:", " ".join(["python", *sys.argv]))
    p = Protocol.load(args.dbc, 4096)
    ids = {n: f.frame_id for n, f in p.frames.items()}
    check_agree(p, ids)
    paths = {"cantools": (p.reference_encode, p.reference_decode), "compiled": (p.encode, p.decode)}
    wall: dict[str, list[int]] = {n: [] for n in paths}
    cpu: dict[str, list[int]] = {n: [] for n in paths}
    order = list(paths)
    for k in range(args.cycles):
        frames = cycle_frames(k)
        for name in order if k % 2 else order[::-1]:
            enc, dec = paths[name]
            w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            one_cycle(enc, dec, ids, frames)
            cpu[name].append(time.thread_time_ns() - c0)
            wall[name].append(time.perf_counter_ns() - w0)
    print(f"codec per 100 Hz cycle, {args.cycles} cycles each, interleaved (4 frames + heartbeats/10, both sides):")
    for name in paths:
        w, c = np.asarray(wall[name]) / 1e3, np.asarray(cpu[name]) / 1e3
        print(
            f"  {name:9s} wall p50 {np.percentile(w, 50):6.1f} µs  p99 {np.percentile(w, 99):6.1f} µs   "
            f"CPU mean {c.mean():6.1f} µs  ({c.mean() / 1e4 * 100:.2f} % of a 10 ms cycle)"
        )
    ratio_wall = np.percentile(wall["cantools"], 50) / np.percentile(wall["compiled"], 50)
    ratio_cpu = np.mean(cpu["cantools"]) / np.mean(cpu["compiled"])
    print(f"  compiled is {ratio_wall:.2f}× faster (wall p50), {ratio_cpu:.2f}× (CPU mean); goal ≥ 3×")


if __name__ == "__main__":
    main()
