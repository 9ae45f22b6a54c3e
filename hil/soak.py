"""Long HIL soak: real-time trials against the emulated node with random faults at a low rate.

Outside CI (it runs for ``--minutes``). The hub, the emulator (real time, faults with a
per-cycle probability) and the controller are separate processes on the loopback bus. The
controller is ``trms-rt run``; a fault ends its run (disarmed until re-armed), and the soak
re-arms by starting the next run, as an operator would. At the end it compares what the
emulator injected with what the controller classified and how each run ended.

    python -m hil.soak -c config/trms.yaml --minutes 30 --out soak/
"""

from __future__ import annotations

import argparse
import collections
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from hil.hub import LOOPBACK, free_port
from hil.processes import _env, event_queue, start_emulator, start_hub, stop, wait_event
from trms_rt.recorder import read_log

# kind, frame, probability per cycle: about one fault every 10-20 s in each class at 100 Hz
DEFAULT_FAULTS = [("drop", "angles", 0.001), ("corrupt_crc", "rotor", 0.001), ("duplicate", "angles", 0.001),
                  ("stale_counter", "angles", 0.0005), ("reorder", "angles", 0.0005), ("nan_value", "angles", 0.0001),
                  ("drop", "measurements", 0.0002)]

# what the controller counts for each injected kind (bus_stats keys, summed over frames)
DETECTED_AS = {"drop": ("lost_frames",), "corrupt_crc": ("wrong_crc",), "duplicate": ("repeated",),
               "stale_counter": ("repeated",), "reorder": ("stale",), "nan_value": ("out_of_range",)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("soak"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    data = yaml.safe_load(Path(args.config).read_text())
    data["bus"]["dbc_file"] = str((Path(args.config).parent / data["bus"]["dbc_file"]).resolve())
    data["emulator"]["faults"] = [{"kind": k, "frame": f, "probability": p} for k, f, p in DEFAULT_FAULTS]
    data["loop"]["pause_s"] = 1.0
    cfg_path = args.out / "soak.yaml"
    cfg_path.write_text(yaml.safe_dump(data))
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    hub = start_hub(port)
    emu = start_emulator(cfg_path, channel, mode="realtime")
    events = event_queue(emu)
    wait_event(events, "boot")
    end = time.monotonic() + args.minutes * 60
    runs, endings, counts = 0, collections.Counter(), collections.Counter()
    trials = 0
    try:
        while time.monotonic() < end:
            runs += 1
            log = args.out / f"run{runs:03d}.mcap"
            ctrl = subprocess.Popen([sys.executable, "-m", "trms_rt", "run", "-c", str(cfg_path), "--channel", channel,
                                     "--trials", "10000", "--json", "--no-progress", "--log", str(log)],
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=_env())
            try:
                ctrl.wait(max(1.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                ctrl.send_signal(signal.SIGINT)
                ctrl.wait(30)
            rows = [json.loads(x) for x in ctrl.stdout.read().splitlines() if x.startswith("{")]
            trials += len(rows)
            for r in rows:
                if r["aborted"]:
                    endings[r["aborted"].split(" at t=")[0] + ": " + r["aborted"].split(": ", 1)[-1][:60]] += 1
            rec = read_log(log)
            stats = [e for e in rec.messages.get("/trms/event", []) if e["event"] == "bus_stats"]
            if stats:  # cumulative over the run: the last one has it all
                counts.update(stats[-1]["detail"]["counts"])
            print(f"run {runs}: {len(rows)} trial(s), last: {rows[-1]['aborted'] if rows else 'none'}", flush=True)
    finally:
        stop(emu)
        stop(hub)
    stopped = next((e for e in iter(lambda: events.get(timeout=5), None) if e["event"] == "stopped"), None)
    injected = stopped["faults_injected"] if stopped else {}
    print(f"\nsoak: {args.minutes:g} min, {runs} run(s), {trials} trial(s)")
    print("injected by the emulator (per frame):", json.dumps(injected))
    for kind, keys in DETECTED_AS.items():
        got = sum(v for k, v in counts.items() if not k.startswith("cycle:") and k.split(":")[-1] in keys)
        print(f"  {kind:14s} injected {injected.get(kind, 0):5d}   controller counted {keys}: {got}")
    print("cycles without a fresh measurement:", {k: v for k, v in counts.items() if k.startswith("cycle:")})
    print("run endings:", dict(endings))


if __name__ == "__main__":
    main()
