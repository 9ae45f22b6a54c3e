"""Real-time HIL that holds: runs without a fault, and where each stalled frame lost its time.

Each run is what ``trms-rt hil --mode realtime -n N`` does — the loopback hub and the emulated
node as processes, the controller (``trms-rt simulate --backend can --mode realtime``, the same
loop and real-time setup) as a third — with the node writing one row per SYNC (``emulate
--timing``) and the controller logging every cycle to MCAP. Runs alternate between the
emulator and hub with their real-time care (SCHED_FIFO, locked memory, GIL switch interval,
collections between trials) and without it (``emulator.sched_priority 0``), so both are
measured in the same conditions.

For every cycle, on CLOCK_MONOTONIC (shared by the processes): leg 1 = controller wakes and
sends SYNC → node receives it (controller send + hub), leg 2 = node receives → node has sent both
answers, and for cycles whose measurement was not usable, which leg was long (leg 3, node →
hub → controller, is what is left of the 8 ms budget).

    python bench/bench_rt_hil.py [--runs 4] [--trials 2] [--care both|on|off]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trms_rt.emulator.hub import LOOPBACK, free_port  # noqa: E402
from trms_rt.emulator.launcher import child_env, start_hub, stop  # noqa: E402
from trms_rt.recorder import iter_log  # noqa: E402


def one_run(tmp: Path, k: int, care: bool, trials: int, config: Path) -> dict:
    cfg = yaml.safe_load(config.read_text())
    cfg["bus"]["dbc_file"] = str((config.parent / cfg["bus"].get("dbc_file", "trms.dbc")).resolve())
    cfg["emulator"]["sched_priority"] = 70 if care else 0
    cfg_path = tmp / f"run{k}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    hub = start_hub(port, 70 if care else 0)
    timing, log = tmp / f"node{k}.npy", tmp / f"run{k}.mcap"
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trms_rt",
            "emulate",
            "-c",
            str(cfg_path),
            "--mode",
            "realtime",
            "--channel",
            channel,
            "--timing",
            str(timing),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )
    try:
        ctl = subprocess.run(
            [
                sys.executable,
                "-m",
                "trms_rt",
                "simulate",
                "-c",
                str(cfg_path),
                "--backend",
                "can",
                "--mode",
                "realtime",
                "--channel",
                channel,
                "-n",
                str(trials),
                "--json",
                "--log",
                str(log),
            ],
            capture_output=True,
            text=True,
            env=child_env(),
            timeout=60 * trials + 120,
        )
    finally:
        stop(emu)
        stop(hub)
    rows = [json.loads(x) for x in ctl.stdout.splitlines() if x.startswith("{")]
    aborted = [r["aborted"] for r in rows if r.get("aborted")]
    cycles = {}
    for rec in iter_log(log) if log.exists() else ():
        if rec.kind == "message" and rec.name == "/trms/cycle":
            m = rec.value
            cycles[(m["trial"], m["sample"])] = (m["wake_ns"], m["flags"]["frame_status"])
    node = np.load(timing) if timing.exists() else np.zeros((0, 4), np.int64)
    leg1, leg2, bad = [], [], []
    seen = set()
    for trial, cycle, rx, tx in node:
        key = (int(trial), int(cycle))
        c = cycles.get(key)
        if c is None or key in seen:  # the idle SYNCs between trials reuse small cycle numbers
            continue
        seen.add(key)
        wake, status = c
        l1, l2 = (rx - wake) / 1e6, (tx - rx) / 1e6
        leg1.append(l1)
        leg2.append(l2)
        if status != "ok":
            bad.append((int(trial), int(cycle), status, l1, l2))
    not_ok = [(key, st) for key, (_, st) in cycles.items() if st != "ok"]
    return {
        "care": care,
        "code": ctl.returncode,
        "aborted": aborted,
        "leg1": leg1,
        "leg2": leg2,
        "bad": bad,
        "not_ok": len(not_ok),
        "cycles": len(cycles),
        "stderr": ctl.stderr[-600:] if ctl.returncode else "",
    }


def pct(x) -> str:
    if not len(x):
        return "-"
    a = np.asarray(x)
    return f"p50 {np.percentile(a, 50):.2f} p99 {np.percentile(a, 99):.2f} max {a.max():.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", type=Path, default=ROOT / "config" / "trms.yaml")
    ap.add_argument("--runs", type=int, default=4, help="runs per setting")
    ap.add_argument("--trials", type=int, default=2, help="trials per run")
    ap.add_argument("--care", choices=("both", "on", "off"), default="both")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_rt_hil"))
    settings = {"both": [True, False], "on": [True], "off": [False]}[args.care]
    results = {c: [] for c in settings}
    t0 = time.monotonic()
    k = 0
    for i in range(args.runs):
        for care in settings:  # interleaved: both settings see the same machine
            r = one_run(tmp, k, care, args.trials, args.config)
            k += 1
            results[care].append(r)
            print(
                f"[{time.monotonic() - t0:6.0f} s] run {i + 1} care={'on' if care else 'off'}: exit {r['code']}, "
                f"{r['not_ok']} unusable cycles of {r['cycles']}, aborted {r['aborted'] or 'no'}",
                flush=True,
            )
            if r["stderr"]:
                print("   " + r["stderr"].replace("\n", "\n   "))
    for care, rs in results.items():
        leg1 = [x for r in rs for x in r["leg1"]]
        leg2 = [x for r in rs for x in r["leg2"]]
        bad = [b for r in rs for b in r["bad"]]
        clean = sum(r["code"] == 0 and not r["aborted"] for r in rs)
        print(
            f"\ncare {'on ' if care else 'off'}: {clean}/{len(rs)} runs of {args.trials} trial(s) without a fault; "
            f"{sum(r['not_ok'] for r in rs)} unusable cycles of {sum(r['cycles'] for r in rs)}"
        )
        print(f"  leg 1 controller wake → node has SYNC: {pct(leg1)}")
        print(f"  leg 2 node SYNC → both answers sent:   {pct(leg2)}")
        for b in bad[:12]:
            where = (
                "leg 1 (controller/hub → node)"
                if b[3] > 4
                else "leg 2 (node)"
                if b[4] > 4
                else "leg 3 (node → hub → controller)"
            )
            print(f"  unusable: trial {b[0]} cycle {b[1]} {b[2]}: leg1 {b[3]:.2f} leg2 {b[4]:.2f} ms → {where}")


if __name__ == "__main__":
    main()
