"""The live view must not touch the loop: timing with no client, one client and one stuck client.

Starts the hub, the emulated node (real time, with its real-time care) and `trms-rt serve --live`,
then runs trials of --seconds, interleaved: no client / a client reading /trms/cycle / a stuck
client (subscribed, never reading). The figure that settles the live view's cost is the
controller's thread CPU time per cycle (`cpu_us` of every cycle in the log), pooled per setting,
p99 against no client with a bootstrap over trials: the host's steal does not enter it. The
wall-clock figures follow, with what the C stall witness (bench/_witness.py) saw meanwhile.
From each trial's `loop_timing` event in the service's log:
compute p99 and wake-latency p99, and overruns; the ratio of each client setting to no client.
Per-trial p99s of a few µs scatter several-fold on a shared machine, so the wake latency is
also pooled: every cycle's latency from the log (its wake time against the trial's grid of
deadlines), the p99 of all cycles of a setting, and a bootstrap over trials of that ratio.
Then --estops e-stops through the live service `/trms/estop` during trials: the call's reply time,
and the time from the call to the cycle that stopped with 0 V (from the log, CLOCK_MONOTONIC).

On a shared host the hypervisor takes the CPU away in bursts (steal time), which puts hundreds
of µs into any p99 and hits the settings at random. A sampler reads the steal counter of
/proc/stat (of --loop-cpu's CPU, else of all) every 20 ms; the pooled p99 is then also given over
the cycles of 20 ms windows with no steal, for every setting alike (with the share excluded).
`cyclictest` (rt-tests) runs on the same CPU for 10 s before and after: the floor of any
user-space loop on this machine in this hour.

A trial that faults (a host too noisy for the node's deadlines) is rearmed and redone, up to
three times, and only trials that ran to the end are timed; the faults are counted.

With --client-cpus the clients (this process' threads, once the service runs) are kept on those
CPUs, as a lab keeps its viewer off a loop CPU it reserved; without it they run where the kernel
puts them, the loop's CPU included.

    python bench/bench_live.py [--rounds 2] [--seconds 10] [--estops 10] [--loop-cpu N] [--client-cpus 0]
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import yaml
from _tree import ROOT
from _witness import Witness

from hil.harness import event_queue, wait_event
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop
from trms_rt.logs.logread import iter_log
from trms_rt.service.control_socket import ctl_request

MAX_ATTEMPTS = 3  # a setting's trial is redone after a fault (a noisy host missing the node's deadlines)

# websockets warns on a connection used outside `with`; these live for a whole setting
warnings.filterwarnings("ignore", message=r"connect\(\) must be used as a context manager", category=DeprecationWarning)


def connect(port: int, read: bool):
    """A Foxglove client subscribed to /trms/cycle; reads on a thread unless ``read`` is False."""
    from websockets.sync.client import connect as ws_connect

    ws = ws_connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
    services: dict[str, int] = {}
    got = {"n": 0}
    while True:
        msg = json.loads(ws.recv(timeout=5))
        if msg["op"] == "advertise":
            cid = next(c["id"] for c in msg["channels"] if c["topic"] == "/trms/cycle")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": cid}]}))
        if msg["op"] == "advertiseServices":
            services = {s["name"]: s["id"] for s in msg["services"]}
            break
    if read:

        def pump():
            try:
                for _raw in ws:
                    got["n"] += 1
            except Exception:
                pass

        threading.Thread(target=pump, daemon=True).start()
    return ws, services, got


def cyclictest_floor(cpu: int | None, seconds: float = 10.0) -> str:
    """cyclictest's wake latency at 100 Hz, SCHED_FIFO 80, on ``cpu``: 'p50 / p99 / max µs', or why not."""
    import re
    import shutil

    if shutil.which("cyclictest") is None:
        return "not measured: cyclictest is not installed (Debian: apt-get install rt-tests)"
    cmd = ["cyclictest", "-m", "-t1", "-p", "80", "-i", "10000", "-l", str(round(seconds * 100)), "-q", "-h", "5000"]
    if cpu is not None:
        cmd += ["-a", str(cpu)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"not measured: {exc}"
    hist = [tuple(map(int, m.groups())) for m in re.finditer(r"^(\d+)\s+(\d+)$", out, re.M)]
    over = re.search(r"Histogram Overflows: (\d+)", out)
    top = re.search(r"Max Latencies: (\d+)", out)
    if not hist:
        return "not measured: no histogram in cyclictest's output"
    lat = np.repeat([b for b, _ in hist] + [5000], [c for _, c in hist] + [int(over.group(1)) if over else 0])
    return (
        f"p50 {np.percentile(lat, 50):.0f} / p99 {np.percentile(lat, 99):.0f} / max "
        f"{int(top.group(1)) if top else lat.max():.0f} µs ({len(lat)} wakes)"
    )


class StealSampler:
    """Samples the steal counter of /proc/stat every ``period_s`` on a thread: (monotonic ns, ticks)."""

    def __init__(self, cpu: int | None, period_s: float = 0.02) -> None:
        self.key = "cpu" if cpu is None else f"cpu{cpu}"
        self.period_s = period_s
        self.samples: list[tuple[int, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _read(self) -> int:
        with open("/proc/stat") as f:
            for line in f:
                fields = line.split()
                if fields[0] == self.key:
                    return int(fields[8])
        return 0

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.monotonic_ns(), self._read()))
            time.sleep(self.period_s)

    def start(self) -> StealSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def stolen(self, wake_ns: np.ndarray) -> np.ndarray:
        """True for each wake time in, or next to, a sample interval over which steal rose."""
        if len(self.samples) < 2:
            return np.zeros(len(wake_ns), dtype=bool)
        t = np.array([a for a, _ in self.samples], dtype=np.int64)
        rose = np.diff(np.array([b for _, b in self.samples], dtype=np.int64)) > 0
        # steal is counted in whole ticks when a tick ends: the neighbours of a rising interval count too
        near = rose | np.r_[rose[1:], False] | np.r_[False, rose[:-1]]
        j = np.searchsorted(t, wake_ns) - 1  # interval (t[j], t[j+1]]
        ok = (j >= 0) & (j < len(near))
        out = np.ones(len(wake_ns), dtype=bool)  # outside the sampled span: not known calm
        out[ok] = near[j[ok]]
        return out


def wake_latency_us(cycles: list[tuple[int, int]], period_ns: int = 10_000_000) -> np.ndarray:
    """Each cycle's wake latency in one trial, µs: its wake against the trial's grid of deadlines.

    The grid's origin is not logged; the earliest wake relative to it stands for latency 0 (the
    loop spins into each deadline, so its best wakes are within a few µs of it). After an
    overrun the loop re-phases to a later deadline, which shifts the grid by whole periods: the
    latency is taken modulo the period (a wake a period late is an overrun, counted apart).
    """
    a = np.array(cycles, dtype=np.int64)
    d = a[:, 1] - a[:, 0] * period_ns
    return ((d - d.min()) % period_ns) / 1000.0


def pooled_ratio(trials_of: dict[str, list[np.ndarray]], label: str, what: str = "wake p99") -> None:
    """Pooled p99 of each client setting against no client, with a bootstrap over trials."""
    rng = np.random.default_rng(1)
    none = trials_of["none"]
    p_none = np.percentile(np.concatenate(none), 99)
    for st in ("reading", "stuck"):
        mine = trials_of[st]
        p = np.percentile(np.concatenate(mine), 99)
        boot = []
        for _ in range(400):  # trials resampled within each setting
            a = [none[i] for i in rng.integers(0, len(none), len(none))]
            b = [mine[i] for i in rng.integers(0, len(mine), len(mine))]
            boot.append(np.percentile(np.concatenate(b), 99) / np.percentile(np.concatenate(a), 99))
        lo, hi = np.percentile(boot, [5, 95])
        print(
            f"pooled {what}{label}: none {p_none:.1f} µs, {st} {p:.1f} µs → {p / p_none:.2f}x "
            f"(90 % bootstrap over trials {lo:.2f}-{hi:.2f}x; {sum(map(len, mine))} cycles)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--estops", type=int, default=10)
    ap.add_argument("--loop-cpu", type=int, default=None, help="loop.cpu for the service (default: the config's)")
    ap.add_argument(
        "--client-cpus", default=None, help="CPUs for the clients, e.g. 0 or 0,2 (default: anywhere, the loop's too)"
    )
    args = ap.parse_args()
    client_cpus = None
    if args.client_cpus is not None:
        try:
            client_cpus = {int(c) for c in args.client_cpus.split(",")}
        except ValueError:
            ap.error(f"--client-cpus {args.client_cpus!r}: give CPU numbers joined by ',', e.g. 0 or 0,2")
        if not client_cpus <= os.sched_getaffinity(0):
            ap.error(f"--client-cpus {sorted(client_cpus)}: this machine's CPUs are {sorted(os.sched_getaffinity(0))}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_live"))
    port, live_port = free_port(), free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    data = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    data["bus"].update(channel=channel, interface="remote", dbc_file=str(ROOT / "config" / "trms.dbc"))
    data["trial"].update(duration_s=args.seconds, step_bounds=[])
    data["ilc"]["max_saturation_share"] = 1.0
    if args.loop_cpu is not None:
        data["loop"]["cpu"] = args.loop_cpu
    data["service"] = {
        "state_dir": str(tmp / "state"),
        "log_dir": str(tmp / "logs"),
        "control_socket": str(tmp / "control.sock"),
    }
    cfg = tmp / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    floor_before = cyclictest_floor(args.loop_cpu)
    hub = start_hub(port, 70)
    emu = start_emulator(cfg, channel, "realtime")
    srv = None
    sock = tmp / "control.sock"
    setting_of: dict[int, str] = {}  # trial number → client setting, for the trials that ran to the end
    faults: list[str] = []  # faults of trials that were redone
    estop_calls: list[tuple[int, float]] = []  # (monotonic ns of the call, reply ms)
    delivered: list[int] = []  # /trms/cycle messages the reading client got per trial
    sampler = StealSampler(args.loop_cpu).start()
    witness = Witness(7200).start()  # its own process: SCHED_FIFO 95, one thread per CPU
    try:
        wait_event(event_queue(emu), "boot")
        srv = subprocess.Popen(
            [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg), "--live", f"127.0.0.1:{live_port}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=child_env(),
        )
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                if ctl_request(sock, {"cmd": "status"}, 1.0)["status"].get("state") == "idle":
                    break
            except Exception:
                pass
            time.sleep(0.2)
        if client_cpus is not None:
            os.sched_setaffinity(0, client_cpus)  # this thread; the clients' threads start from it

        def one_trial() -> int | None:
            """One trial; its number, or None if the service faulted (then rearmed)."""
            first = ctl_request(sock, {"cmd": "status"}, 2.0)["status"]["trials_done"] + 1
            ctl_request(sock, {"cmd": "trials", "n": 1}, 2.0)
            time.sleep(0.5)
            while (st := ctl_request(sock, {"cmd": "status"}, 2.0)["status"])["state"] != "idle":
                if st["state"] == "fault":  # a host too noisy for the node's deadlines: note it, rearm, redo
                    faults.append(str(st.get("fault"))[:160])
                    ctl_request(sock, {"cmd": "rearm"}, 2.0)
                    time.sleep(0.5)
                    return None
                time.sleep(0.2)
            return first

        for _ in range(args.rounds):
            for setting in ("none", "reading", "stuck"):
                for _attempt in range(MAX_ATTEMPTS):
                    ws, got = connect(live_port, read=setting == "reading")[::2] if setting != "none" else (None, None)
                    n0 = got["n"] if got else 0
                    trial = one_trial()
                    if got is not None and setting == "reading" and trial is not None:
                        delivered.append(got["n"] - n0)
                    if ws is not None:
                        ws.close()
                    if trial is not None:
                        setting_of[trial] = setting
                        break
                else:
                    raise SystemExit(
                        f"bench_live: {MAX_ATTEMPTS} trials in a row faulted ({faults[-1]}); rerun on a quieter machine"
                    )
        ws, services, _ = connect(live_port, read=False)
        for k in range(args.estops):
            ctl_request(sock, {"cmd": "trials", "n": 1}, 2.0)
            time.sleep(1.5)
            enc = b"json"
            t = time.monotonic_ns()
            ws.send(struct.pack("<BIII", 0x02, services["/trms/estop"], k + 1, len(enc)) + enc + b"{}")
            while True:
                raw = ws.recv(timeout=5)
                if isinstance(raw, bytes) and raw[0] == 0x03:
                    break
            estop_calls.append((t, (time.monotonic_ns() - t) / 1e6))
            ctl_request(sock, {"cmd": "rearm"}, 2.0)
            time.sleep(0.5)
        ws.close()
    finally:
        sampler.stop()
        witness.stop()
        if srv is not None:
            srv.terminate()
            srv.wait(30)
        stop(emu)
        stop(hub)
    floor_after = cyclictest_floor(args.loop_cpu)
    print(f"cyclictest floor (same CPU, 100 Hz, FIFO 80): before {floor_before}; after {floor_after}")
    where = f"CPUs {sorted(client_cpus)}" if client_cpus is not None else "any CPU"
    print(f"loop CPU {args.loop_cpu if args.loop_cpu is not None else 'as configured'}; clients on {where}")
    timing: dict[int, dict] = {}  # trial → its loop_timing event
    stops = []
    groups: dict[int, list[tuple[int, int]]] = {}  # trial → (sample, wake_ns), in order
    cpu_of: dict[int, list[float]] = {}  # trial → each cycle's controller step in thread CPU time, µs
    for log in sorted((tmp / "logs").glob("*.mcap")):
        for rec in iter_log(log):
            if rec.kind != "message":
                continue
            v = rec.value
            if rec.name == "/trms/cycle":
                groups.setdefault(v["trial"], []).append((v["sample"], v["wake_ns"]))
                if v.get("cpu_us"):  # 0: not measured (an idle cycle between trials)
                    cpu_of.setdefault(v["trial"], []).append(v["cpu_us"])
            if rec.name == "/trms/event" and v.get("event") == "loop_timing":
                timing[v["detail"]["trial"]] = v["detail"]
            if rec.name == "/trms/cycle" and v["flags"]["fault"] and "e-stop" in v["flags"]["fault"]:
                stops.append(v["wake_ns"])
    print(f"{len(setting_of)} timed trials of {args.seconds:g} s, order {list(setting_of.values())}")
    if faults:
        print(f"{len(faults)} trial(s) faulted and were redone, e.g.: {faults[0]}")
    base = {}
    for setting in ("none", "reading", "stuck"):
        rows = [timing[k] for k, st in setting_of.items() if st == setting and k in timing]
        comp = float(np.median([r["compute_us"]["p99"] for r in rows]))
        wake = float(np.median([r["wake_latency_us"]["p99"] for r in rows]))
        over = sum(r["overruns"] for r in rows)
        base.setdefault("c", comp)
        base.setdefault("w", wake)
        print(
            f"  {setting:8s}: compute p99 {comp:7.0f} µs ({comp / base['c']:.2f}x), wake p99 {wake:7.0f} µs "
            f"({wake / base['w']:.2f}x), overruns {over}; per trial wake p99 "
            + " ".join(f"{r['wake_latency_us']['p99']:.0f}" for r in rows)
        )
    kept = [(k, groups[k]) for k in setting_of if len(groups.get(k, ())) >= 0.9 * args.seconds * 100]
    kept_order = [setting_of[k] for k, _ in kept]
    pooled = [wake_latency_us(g) for _, g in kept]
    calm = [~sampler.stolen(np.array([w for _, w in g], dtype=np.int64)) for _, g in kept]
    for label, masks in (("", None), (" (steal-free windows)", calm)):
        trials_of: dict[str, list[np.ndarray]] = {"none": [], "reading": [], "stuck": []}
        for i, (w, st) in enumerate(zip(pooled, kept_order)):
            trials_of[st].append(w if masks is None else w[masks[i]])
        if not all(len(np.concatenate(v)) > 100 for v in trials_of.values() if v) or not all(trials_of.values()):
            print(f"pooled wake p99{label}: too few cycles")
            continue
        if masks is not None:
            share = {
                st: 1 - sum(map(len, v)) / sum(len(w) for w, s2 in zip(pooled, kept_order) if s2 == st)
                for st, v in trials_of.items()
            }
            print("steal-free windows: excluded " + ", ".join(f"{st} {100 * x:.0f} %" for st, x in share.items()))
        pooled_ratio(trials_of, label)
    # what the software controls, whatever the host steals: the controller's CPU time per cycle
    cpu_trials: dict[str, list[np.ndarray]] = {"none": [], "reading": [], "stuck": []}
    for k, _ in kept:
        if cpu_of.get(k):
            cpu_trials[setting_of[k]].append(np.asarray(cpu_of[k]))
    if all(cpu_trials.values()):
        pooled_ratio(cpu_trials, "", what="compute CPU time p99 per cycle")
    else:
        print("pooled compute CPU time: too few trials with cpu_us in the log")
    print(witness.summary())
    if delivered:
        cycles = args.seconds * 100
        print(
            f"reading client: {np.median(delivered) / args.seconds:.1f} cycle messages/s delivered (median of "
            f"{len(delivered)} trials; {100 * min(delivered) / cycles:.1f}-{100 * max(delivered) / cycles:.1f} % of "
            "the trial's cycles, the pause's idle cycles included)"
        )
    replies = np.array([r for _, r in estop_calls])
    zero = [(s - t) / 1e6 for (t, _), s in zip(estop_calls, stops) if s > t]
    if len(replies):
        print(
            f"estop over the live service: reply p50 {np.percentile(replies, 50):.1f} ms, p99 "
            f"{np.percentile(replies, 99):.1f} ms over {len(replies)} calls"
        )
    if zero:
        print(
            f"  call → the 0 V stop cycle: p50 {np.percentile(zero, 50):.1f} ms, max {max(zero):.1f} ms "
            f"({len(zero)} stops)"
        )


if __name__ == "__main__":
    main()
