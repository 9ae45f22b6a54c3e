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
hub → controller, is what is left of the 8 ms budget). The hub writes one row per frame it
forwards (``hub --timing``), which splits leg 1 into controller → hub (the controller's send
and the hub's websocket read), hub (between its two threads) and hub → node, and times leg 3's
hub part too.

Beside the whole soak runs ``bench/stall_witness.c`` (compiled with gcc if present): a
SCHED_FIFO thread per CPU waking every 2 ms, as cyclictest does, that notes every wake over
1 ms late and every increase of the host's steal time, with their CLOCK_MONOTONIC times. An
unusable cycle with a witness stall beside it was a stall of the machine, not of a process.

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
from _tree import ROOT
from _witness import Witness

from trms_rt.config import load_config
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_hub, stop
from trms_rt.logs.logread import iter_log
from trms_rt.protocol.codec import Protocol


def one_run(tmp: Path, k: int, care: bool, trials: int, config: Path) -> dict:
    cfg = yaml.safe_load(config.read_text())
    cfg["bus"]["dbc_file"] = str((config.parent / cfg["bus"].get("dbc_file", "trms.dbc")).resolve())
    cfg["emulator"]["sched_priority"] = 70 if care else 0
    cfg_path = tmp / f"run{k}.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    hub_timing = tmp / f"hub{k}.npy"
    hub = start_hub(port, 70 if care else 0, timing=hub_timing)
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
    hub_rows = np.load(hub_timing) if hub_timing.exists() else np.zeros((0, 5), np.int64)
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
            bad.append((int(trial), int(cycle), status, l1, l2, int(wake), int(rx), int(tx)))
    not_ok = [(key, st) for key, (_, st) in cycles.items() if st != "ok"]
    return {
        "care": care,
        "code": ctl.returncode,
        "aborted": aborted,
        "leg1": leg1,
        "leg2": leg2,
        "bad": bad,
        "hub": hub_rows,
        "not_ok": len(not_ok),
        "cycles": len(cycles),
        "stderr": ctl.stderr[-600:] if ctl.returncode else "",
    }


def hub_split(hub: np.ndarray, ids: dict[str, int], b: tuple) -> str:
    """One unusable cycle through the hub: its SYNC (controller → hub → node) and its rotor answer back."""
    _, cycle, _, _, _, wake, node_rx, node_tx = b
    sync = hub[(hub[:, 0] == ids["SYNC"]) & (hub[:, 1] & 0xFFFF == cycle & 0xFFFF) & (hub[:, 2] >= wake - 1_000_000)]
    rot = hub[(hub[:, 0] == ids["MEAS_ROTOR"]) & ((hub[:, 1] >> 16) & 0xFFFF == cycle & 0xFFFF) & (hub[:, 2] >= wake)]
    parts = []
    if len(sync):
        r = sync[np.argmin(sync[:, 2])]
        parts.append(
            f"SYNC ctl→hub {(r[2] - wake) / 1e6:.2f}, in hub {(r[3] - r[2]) / 1e6:.2f}, "
            f"hub write {(r[4] - r[3]) / 1e6:.2f}, →node {(node_rx - r[4]) / 1e6:.2f} ms"
        )
    else:
        parts.append("SYNC not in the hub's rows")
    if len(rot):
        r = rot[np.argmin(rot[:, 2])]
        parts.append(
            f"answer node→hub {(r[2] - node_tx) / 1e6:.2f}, in hub {(r[3] - r[2]) / 1e6:.2f} ms, "
            f"written {(r[4] - wake) / 1e6:.2f} ms after wake"
        )
    return "; ".join(parts)


def witness_near(witness: dict, t_ns: int, span_ns: int = 60_000_000) -> str:
    """Witness stalls and steal within ``span_ns`` of ``t_ns``."""
    late = [(cpu, (t - t_ns) / 1e6, lat / 1e3) for cpu, t, lat in witness["late"] if abs(t - t_ns) <= span_ns]
    steal = [((t - t_ns) / 1e6, d) for t, d in witness["steal"] if abs(t - t_ns) <= 2 * span_ns]
    if not late and not steal:
        return "witness: nothing within ±60 ms"
    txt = ", ".join(f"cpu{c} {lat:.1f} ms late at {dt:+.0f} ms" for c, dt, lat in late[:4])
    if steal:
        txt += (", " if txt else "") + ", ".join(f"steal +{d} tick(s) at {dt:+.0f} ms" for dt, d in steal[:3])
    return "witness: " + txt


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
    per_run_s = 30 * args.trials + 40
    wit = Witness(per_run_s * args.runs * len(settings)).start()
    ids = {n: f.frame_id for n, f in Protocol.for_config(load_config(args.config)).frames.items()}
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
    wit.stop()
    witness = {"late": wit.late, "steal": wit.steal}
    print(f"\nfiles: {tmp}")
    print(wit.summary())
    for care, rs in results.items():
        leg1 = [x for r in rs for x in r["leg1"]]
        leg2 = [x for r in rs for x in r["leg2"]]
        bad = [(b, r["hub"]) for r in rs for b in r["bad"]]
        clean = sum(r["code"] == 0 and not r["aborted"] for r in rs)
        print(
            f"\ncare {'on ' if care else 'off'}: {clean}/{len(rs)} runs of {args.trials} trial(s) without a fault; "
            f"{sum(r['not_ok'] for r in rs)} unusable cycles of {sum(r['cycles'] for r in rs)}"
        )
        print(f"  leg 1 controller wake → node has SYNC: {pct(leg1)}")
        print(f"  leg 2 node SYNC → both answers sent:   {pct(leg2)}")
        if witness["late"]:
            late_ns = np.array([t for _, t, _ in witness["late"]], dtype=np.int64)
            near = sum(bool(np.any(np.abs(late_ns - b[5]) <= 15_000_000)) for b, _ in bad)
            probe = np.random.default_rng(0).integers(late_ns.min(), late_ns.max(), 5000)
            base = np.mean([np.any(np.abs(late_ns - t) <= 15_000_000) for t in probe])
            print(
                f"  {near} of {len(bad)} unusable cycles have a witness wake >= 1 ms late within ±15 ms "
                f"(a random instant: {100 * base:.1f} % of the time)"
            )
        for b, hub in bad[:40]:
            where = (
                "leg 1 (controller/hub → node)"
                if b[3] > 4
                else "leg 2 (node)"
                if b[4] > 4
                else "leg 3 (node → hub → controller)"
            )
            print(f"  unusable: trial {b[0]} cycle {b[1]} {b[2]}: leg1 {b[3]:.2f} leg2 {b[4]:.2f} ms → {where}")
            print(f"     {hub_split(hub, ids, b)}")
            print(f"     {witness_near(witness, b[5])}")


if __name__ == "__main__":
    main()
