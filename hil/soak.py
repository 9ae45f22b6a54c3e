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
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from hil.harness import drain, event_queue, wait_event
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop
from trms_rt.logs.logread import read_log

# kind, frame, probability per cycle: about one fault every 10-20 s in each class at 100 Hz
DEFAULT_FAULTS = [
    ("drop", "angles", 0.001),
    ("corrupt_crc", "rotor", 0.001),
    ("duplicate", "angles", 0.001),
    ("stale_counter", "angles", 0.0005),
    ("reorder", "angles", 0.0005),
    ("nan_value", "angles", 0.0001),
    ("drop", "measurements", 0.0002),
]

# injected kinds that end a run by design (a fault), and how close in time a fault must be to be theirs
ENDS_A_RUN = ("nan_value", "drop")
MATCH_WINDOW_S = 0.2

# what the controller counts (bus_stats keys, summed over frames) for the injected kinds that cause it:
# a dropped, corrupted, reordered or stuck-counter frame each leaves a gap in the alive counter
# (lost_frames; none when it was the last frame before a run ended)
DETECTED_AS = [
    (("drop", "corrupt_crc", "reorder", "stale_counter"), ("lost_frames",)),
    (("corrupt_crc",), ("wrong_crc",)),
    (("duplicate", "stale_counter"), ("repeated",)),
    (("reorder",), ("wrong_sequence",)),  # it arrives after the next frame, with an older counter
    (("nan_value",), ("out_of_range",)),
]


def set_priority(proc: subprocess.Popen, priority: int) -> str:
    """SCHED_FIFO ``priority`` for a harness process (hub, emulator); what happened, for the report."""
    if priority <= 0:
        return "normal scheduling"
    try:
        os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (PermissionError, OSError) as exc:
        return f"normal scheduling (SCHED_FIFO refused: {exc})"


def explain_ending(last_cycle: dict | None, injected: list[dict]) -> tuple[str, str]:
    """(cause, detail): which injected fault ended a run and how far from it in time, or why none did."""
    if last_cycle is None:
        return "no cycle logged", ""
    t = last_cycle["timestamp"]["sec"] + last_cycle["timestamp"]["nsec"] * 1e-9
    near = [f for f in injected if abs(f["wall"] - t) <= MATCH_WINDOW_S and f["kind"] in ENDS_A_RUN]
    if near:
        f = min(near, key=lambda f: abs(f["wall"] - t))
        return f"injected {f['kind']}:{f['frame']}", f" {1e3 * (t - f['wall']):+.0f} ms"
    return "not injected", ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("soak"))
    ap.add_argument(
        "--harness-priority",
        type=int,
        default=70,
        help="SCHED_FIFO priority of the hub and emulator processes (0 = normal): they stand for "
        "the wire and the node's firmware, so their scheduling stalls are not the controller's "
        "(the controller's loop runs at loop.sched_priority, 80)",
    )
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
    sched = set_priority(hub, args.harness_priority), set_priority(emu, args.harness_priority)
    events = event_queue(emu)
    wait_event(events, "boot")
    t_start = time.monotonic()
    end = t_start + args.minutes * 60
    runs, endings, counts = 0, collections.Counter(), collections.Counter()
    trials, injected, stopped = 0, [], None
    try:
        while time.monotonic() < end:
            runs += 1
            log = args.out / f"run{runs:03d}.mcap"
            ctrl = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "trms_rt",
                    "run",
                    "-c",
                    str(cfg_path),
                    "--channel",
                    channel,
                    "--trials",
                    "10000",
                    "--json",
                    "--no-progress",
                    "--log",
                    str(log),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
                env=child_env(),
            )
            try:
                ctrl.wait(max(1.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                ctrl.send_signal(signal.SIGINT)
                ctrl.wait(30)
            rows = [json.loads(x) for x in ctrl.stdout.read().splitlines() if x.startswith("{")]
            trials += len(rows)
            injected += [e for e in drain(events) if e["event"] == "fault_injected"]
            rec = read_log(log)
            stats = [e for e in rec.messages.get("/trms/event", []) if e["event"] == "bus_stats"]
            if stats:  # cumulative over the run: the last one has it all
                counts.update(stats[-1]["detail"]["counts"])
            cycles = rec.messages.get("/trms/cycle", [])
            last = rows[-1]["aborted"] if rows else None
            line = f"run {runs} at {(time.monotonic() - t_start) / 60:5.1f} min: {len(rows)} trial(s), last: {last or 'none'}"
            if last and last.startswith("fault"):
                cause, detail = explain_ending(cycles[-1] if cycles else None, injected)
                tail = [c["flags"]["frame_status"] for c in cycles[-4:]]
                t_in = cycles[-1]["t_s"] if cycles else float("nan")
                endings[("fault: " + last.split(": ", 1)[-1][:50], cause)] += 1
                line += f"\n    cause: {cause}{detail}; {t_in:.2f} s into the trial; last 4 cycles: {tail}"
            elif last:
                endings[(last.split(" at t=")[0] + ": " + last.split(": ", 1)[-1][:50], "")] += 1
            print(line, flush=True)
    finally:
        stop(emu)
        stop(hub)
        for e in drain(events):
            if e["event"] == "fault_injected":
                injected.append(e)
            elif e["event"] == "stopped":
                stopped = e
    per_kind = stopped["faults_injected"] if stopped else collections.Counter(f["kind"] for f in injected)
    print(f"\nsoak: {args.minutes:g} min, {runs} run(s), {trials} trial(s); hub {sched[0]}, emulator {sched[1]}")
    print("injected by the emulator (per frame):", json.dumps(per_kind))
    for kinds, keys in DETECTED_AS:
        n = sum(per_kind.get(k, 0) for k in kinds)
        got = sum(v for k, v in counts.items() if not k.startswith("cycle:") and k.split(":")[-1] in keys)
        print(
            f"  {' + '.join(kinds):46s} injected {n:5d}   counted as {'/'.join(keys):13s} {got:5d}"
            f"   difference {got - n:+d}"
        )
    print("cycles without a fresh measurement:", {k: v for k, v in counts.items() if k.startswith("cycle:")})
    print("run endings (reason, cause):")
    for (why, cause), n in endings.most_common():
        print(f"  {n:4d}  {why}  [{cause}]" if cause else f"  {n:4d}  {why}")


if __name__ == "__main__":
    main()
