"""Hostile input on the bus and the hub, each party a real process on a real python-can bus.

A forger, a second controller, frames of the wrong kind carrying the node's IDs, a node that
stops obeying, and a web page that tries the loopback hub: each is a fault or a refusal,
and none reaches the control law or arms the rig unnoticed.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import can

from hil.harness import SLOW, drain, event_queue, simulate_over_can, wait_event
from trms_rt.emulator.hub import LOOPBACK
from trms_rt.emulator.launcher import child_env
from trms_rt.logs.logread import read_log

ATTACKER = Path(__file__).with_name("attacker.py")
TRIAL = {"duration_s": 3.0, "step_bounds": []}


def attacker(channel: str, dbc: Path, mode: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ATTACKER), mode, "--channel", channel, "--dbc", str(dbc), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )


def controller(cfg: Path, log: Path, *extra: str, timeout_s: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        simulate_over_can(cfg, "--json", "--log", str(log), *extra),
        capture_output=True,
        text=True,
        timeout=timeout_s * SLOW,
        env=child_env(),
    )


def bus_counts(log) -> dict:
    ev = [e for e in log.messages.get("/trms/event", []) if e["event"] == "bus_stats"]
    return ev[-1]["detail"]["counts"] if ev else {}


def test_frames_of_other_kinds_with_the_measurement_id_are_never_used(transport, hil_config, emulator, tmp_path):
    interface, channel = transport[:2]
    cfg = hil_config({"trial": TRIAL, "bus": {"interface": interface, "channel": channel}})
    events = event_queue(emulator(cfg, interface, channel, mode="lockstep"))
    wait_event(events, "boot")
    # lives until terminated below (under emulation the controller alone needs ~20 s to start)
    atk = attacker(channel, tmp_path / "trms.dbc", "shadow", "--interface", interface, "--seconds", "600")
    try:
        assert json.loads(atk.stdout.readline())["event"] == "ready"
        proc = controller(cfg, tmp_path / "run.mcap")
    finally:  # a forger left running would write on the next test's bus
        atk.terminate()
        atk.wait(10 * SLOW)
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout.splitlines()[0])
    assert row["aborted"] is None
    log = read_log(tmp_path / "run.mcap")
    yaws = [c["angles_rad"]["yaw"] for c in log.messages["/trms/cycle"]]
    assert max(abs(y) for y in yaws) < 1.0  # the forged 3.0 rad never reached the control law
    counts = bus_counts(log)
    print("ignored:", {k: v for k, v in counts.items() if k.startswith("rx:")})
    # what reaches a receiver depends on the transport: SocketCAN delivers error frames only to
    # sockets that ask for them, and FD frames only to FD sockets; each that arrives is refused
    kinds = ("rx:extended_id", "rx:remote_frame") + (("rx:error_frame", "rx:fd_frame") if interface == "remote" else ())
    for kind in kinds:
        assert counts.get(kind, 0) >= 100, (kind, counts)


def test_a_forged_arm_command_while_disarmed_is_a_fault(hil_config, emulator, tmp_path):
    channel, hub = _hub(tmp_path)
    try:
        cfg = hil_config(
            {"trial": TRIAL, "loop": {"warmup_s": 3.0}, "bus": {"interface": "remote", "channel": channel}}
        )
        events = event_queue(emulator(cfg, "remote", channel, mode="realtime"))
        wait_event(events, "boot")
        atk = attacker(channel, tmp_path / "trms.dbc", "forged-cmd", "--after", "50")
        assert json.loads(atk.stdout.readline())["event"] == "ready"
        log = tmp_path / "run.mcap"
        proc = subprocess.run(
            [sys.executable, "-m", "trms_rt", "run", "-c", str(cfg), "--json", "--no-progress", "--log", str(log)],
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )
        out, _ = atk.communicate(timeout=40)
        forged = [json.loads(x) for x in out.splitlines() if '"forged_cmd"' in x]
        assert forged, out
        assert proc.returncode == 1, proc.stderr
        assert "FAULT" in proc.stderr and ("another sender of CMD" in proc.stderr or "reports Armed" in proc.stderr)
        assert proc.stdout.strip() == ""  # no trial ran: the fault came during the disarmed warm-up
        faults = [e for e in read_log(log).messages["/trms/event"] if e["event"] == "fault"]
        assert len(faults) == 1
        t_fault = faults[0]["timestamp"]["sec"] * 10**9 + faults[0]["timestamp"]["nsec"]
        cycles = (t_fault - forged[0]["time_ns"]) / 10e6
        print(f"forged CMD → fault in {cycles:.1f} cycles: {faults[0]['detail']['reason']}")
        assert cycles < 10
        node = drain(events)
        armed = [e for e in node if e["event"] == "armed"]
        zeroed = [e for e in node if e["event"] == "outputs_zeroed"]
        assert len(armed) <= 1 and len(zeroed) >= len(armed)  # armed by the forger at most once, then zeroed
    finally:
        _stop(hub)


def test_two_controllers_on_one_bus_are_an_alarm(hil_config, emulator, tmp_path):
    channel, hub = _hub(tmp_path)
    try:
        cfg = hil_config(
            {"trial": {"duration_s": 30.0, "step_bounds": []}, "bus": {"interface": "remote", "channel": channel}}
        )
        events = event_queue(emulator(cfg, "remote", channel, mode="lockstep"))
        wait_event(events, "boot")
        first = subprocess.Popen(
            simulate_over_can(cfg, "--json", "--log", str(tmp_path / "first.mcap"), "-n", "3"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=child_env(),
        )
        wait_event(events, "armed", timeout_s=30)
        second = controller(cfg, tmp_path / "second.mcap", "-n", "1")
        out1, err1 = first.communicate(timeout=120)
        assert second.returncode == 2 and "another sender of" in second.stderr, second.stderr
        assert first.returncode == 1, err1
        row = json.loads(out1.splitlines()[0])
        assert row["aborted"].startswith("fault") and "another sender of" in row["aborted"], row["aborted"]
        stop = [c for c in read_log(tmp_path / "first.mcap").messages["/trms/cycle"] if c["flags"]["fault"]]
        assert len(stop) == 1 and stop[0]["command"] == {"tail": 0.0, "main": 0.0}
        print(
            f"second controller refused: {second.stderr.strip().splitlines()[-1]}; "
            f"first faulted at cycle {stop[0]['sample']}: {row['aborted']}"
        )
    finally:
        _stop(hub)


def test_a_node_that_stops_obeying_is_a_fault_and_not_learned_from(hil_config, emulator, tmp_path):
    channel, hub = _hub(tmp_path)
    try:
        cfg = hil_config({"trial": TRIAL, "bus": {"interface": "remote", "channel": channel}})
        events = event_queue(emulator(cfg, "remote", channel, mode="lockstep", faults=["deaf:angles:100:10"]))
        wait_event(events, "boot")
        proc = controller(cfg, tmp_path / "run.mcap")
        assert proc.returncode == 1, proc.stderr
        row = json.loads(proc.stdout.splitlines()[0])
        assert "TimeoutZeroed" in row["aborted"] and "commanded Armed" in row["aborted"], row["aborted"]
        assert row["update"] == "rejected"
        stop = [c for c in read_log(tmp_path / "run.mcap").messages["/trms/cycle"] if c["flags"]["fault"]]
        assert len(stop) == 1 and 100 < stop[0]["sample"] <= 100 + 3 + 2  # node timeout (3) + report latency
        assert any(e["event"] == "outputs_zeroed" and e["why"] == "timeout" for e in drain(events))
    finally:
        _stop(hub)


# ---------------------------------------------------------------------------- the hub


def _hub(tmp_path):
    from trms_rt.emulator.hub import free_port
    from trms_rt.emulator.launcher import start_hub

    port = free_port()
    return f"ws://{LOOPBACK}:{port}/", start_hub(port)


def _stop(proc):
    from trms_rt.emulator.launcher import stop

    stop(proc)


def _raw_http(port: int, request: bytes) -> bytes:
    with socket.create_connection((LOOPBACK, port), timeout=5) as s:
        s.sendall(request)
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = s.recv(4096)
            if not chunk:
                break
            buf += chunk
        return buf


def test_the_hub_serves_no_files_and_refuses_other_origins(tmp_path):
    channel, hub = _hub(tmp_path)
    port = int(channel.rsplit(":", 1)[1].strip("/"))
    upgrade = (
        b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
        b"Sec-WebSocket-Version: 13\r\n"
    )
    try:
        for path in (b"/../../../etc/shadow", b"/", b"/index.html", b"/%2e%2e/%2e%2e/etc/passwd"):
            r = _raw_http(port, b"GET " + path + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert r.startswith(b"HTTP/1.1 404"), r[:80]
        r = _raw_http(port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nOrigin: http://evil.example\r\n" + upgrade + b"\r\n")
        assert r.startswith(b"HTTP/1.1 403"), r[:80]
        r = _raw_http(port, b"GET / HTTP/1.1\r\nHost: evil.example:80\r\n" + upgrade + b"\r\n")  # DNS rebinding
        assert r.startswith(b"HTTP/1.1 403"), r[:80]
        r = _raw_http(
            port, b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nOrigin: http://localhost:8000\r\n" + upgrade + b"\r\n"
        )
        assert r.startswith(b"HTTP/1.1 101"), r[:80]
        # python-can's own client (no Origin) still works
        a = can.Bus(interface="remote", channel=channel, ignore_config=True)
        b = can.Bus(interface="remote", channel=channel, ignore_config=True)
        try:
            time.sleep(0.2)
            a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
            got = b.recv(5.0)
            assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02"
        finally:
            a.shutdown()
            b.shutdown()
        assert hub.poll() is None  # hostile clients ended only their own connections
    finally:
        _stop(hub)
