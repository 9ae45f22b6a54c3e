"""Codec cost per control cycle: encode + CRC + decode of every frame of one cycle.

One cycle = SYNC + CMD (controller) and MEAS_ANGLES + MEAS_ROTOR (node), both directions.
Heartbeats (10 Hz) are amortised over 10 cycles.

    python bench/bench_codec.py [--cycles 5000]
"""

from __future__ import annotations

import argparse
import time

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.protocol.codec import Protocol


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dbc", default="config/trms.dbc")
    ap.add_argument("--cycles", type=int, default=5000)
    args = ap.parse_args()
    p = Protocol.load(args.dbc, 4096)
    ids = {n: f.frame_id for n, f in p.frames.items()}
    res = 2 * np.pi / 4096
    times = []
    for k in range(args.cycles):
        t = time.perf_counter()
        d = p.decode(ids["SYNC"], p.encode("SYNC", {"Cycle": k & 0xFFFF}))
        a = p.encode("MEAS_ANGLES", {"NodeState": 2, "Yaw": 100 * res, "Pitch": -200 * res}, k)
        r = p.encode("MEAS_ROTOR", {"Flags": 0, "Cycle": k & 0xFFFF, "OmegaTail": 12.3, "OmegaMain": 200.0}, k)
        p.decode(ids["MEAS_ANGLES"], a)
        p.decode(ids["MEAS_ROTOR"], r)
        c = p.encode("CMD", {"Arm": 1, "Cycle": k & 0xFFFF, "VoltageTail": 0.5, "VoltageMain": 1.9}, k)
        p.decode(ids["CMD"], c)
        if k % 10 == 0:
            p.decode(ids["HB_IONODE"], p.encode("HB_IONODE", {"State": 5, "BootCount": 0}, k))
            p.decode(ids["HB_CONTROLLER"], p.encode("HB_CONTROLLER", {"State": 5}, k))
        times.append(time.perf_counter() - t)
        assert d is not None
    us = np.asarray(times) * 1e6
    print(
        f"codec per 100 Hz cycle (4 frames + heartbeats/10, encode+CRC+decode, both sides): "
        f"p50 {np.percentile(us, 50):.1f} µs  p99 {np.percentile(us, 99):.1f} µs  max {us.max():.1f} µs  "
        f"= {np.percentile(us, 50) / 1e4 * 100:.2f} % of a 10 ms cycle"
    )


if __name__ == "__main__":
    main()
