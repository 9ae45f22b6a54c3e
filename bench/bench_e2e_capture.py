"""Every protected frame on a live bus, checked by the standard implementation (autosar-e2e, P01).

Starts the loopback hub, the emulated node (real time) and `trms-rt run`, with both heartbeats
at 100 Hz so that every protected kind reaches the count in one run, and listens to the bus as
a third party: each CMD, MEAS_ANGLES, MEAS_ROTOR, HB_CONTROLLER and HB_IONODE frame is checked
with `e2e.p01.e2e_p01_check` (CRC over the DBC's data ID, mode BOTH, and the counter's range)
and its alive counter against the previous frame of its kind. Prints per kind: frames,
library-accepted, counter steps that were not +1 (mod 15).

    python bench/bench_e2e_capture.py [--trials 4]   (about 35 s per trial)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path

import can
import yaml
from _tree import ROOT
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check

from hil.harness import event_queue, wait_event
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop
from trms_rt.protocol.codec import Protocol


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=4)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_e2e"))
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    data = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    data["bus"].update(
        channel=channel, interface="remote", dbc_file=str(ROOT / "config" / "trms.dbc"), heartbeat_period_s=0.01
    )
    data["emulator"]["heartbeat_period_s"] = 0.01
    cfg = tmp / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    proto = Protocol.load(ROOT / "config" / "trms.dbc")
    protected = {f.frame_id: f for f in proto.frames.values() if f.data_id is not None}
    frames, accepted, jumps = Counter(), Counter(), Counter()
    last: dict[str, int] = {}
    hub = start_hub(port)
    emu = start_emulator(cfg, channel, "realtime")
    done = threading.Event()

    def listen() -> None:
        bus = can.Bus(interface="remote", channel=channel, ignore_config=True)
        try:
            while not done.is_set():
                msg = bus.recv(0.1)
                if msg is None or msg.arbitration_id not in protected:
                    continue
                f = protected[msg.arbitration_id]
                frames[f.name] += 1
                accepted[f.name] += e2e_p01_check(bytearray(msg.data), f.data_id, data_id_mode=E2E_P01_DATAID_BOTH)
                c = msg.data[1] & 0x0F
                if f.name in last and c != (last[f.name] + 1) % 15:
                    jumps[f.name] += 1
                last[f.name] = c
        finally:
            bus.shutdown()

    t = threading.Thread(target=listen)
    try:
        wait_event(event_queue(emu), "boot")
        t.start()
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "trms_rt",
                "run",
                "-c",
                str(cfg),
                "--trials",
                str(args.trials),
                "--no-progress",
                "--json",
            ],
            capture_output=True,
            text=True,
            env=child_env(),
        )
        print(f"trms-rt run exit {r.returncode}; {r.stderr.strip().splitlines()[-1] if r.stderr else ''}")
    finally:
        done.set()
        t.join(5)
        stop(emu)
        stop(hub)
    print(f"{'frame':14s} {'frames':>8s} {'P01 ok':>8s} {'agree %':>8s} {'counter jumps':>14s}")
    for name in sorted(frames):
        print(
            f"{name:14s} {frames[name]:8d} {accepted[name]:8d} {100 * accepted[name] / frames[name]:8.3f} "
            f"{jumps[name]:14d}"
        )


if __name__ == "__main__":
    main()
