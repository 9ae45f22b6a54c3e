"""The control socket: owner/group permissions, requests queued for the loop, status answered."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trms_rt.errors import ControlSocketError
from trms_rt.service.control_socket import (
    MAX_LINE_BYTES,
    Command,
    ControlRequest,
    ControlServer,
    InstanceLock,
    RequestError,
    ctl_request,
    default_socket_path,
    parse_request,
)


@pytest.fixture
def server(tmp_path):
    srv = ControlServer(tmp_path / "run" / "control.sock", 0o660, lambda: {"state": "idle", "trials_done": 4}).start()
    yield srv
    srv.close()


def test_permissions_are_owner_and_group_only(server):
    mode = stat.S_IMODE(server.path.stat().st_mode)
    assert mode == 0o660 and stat.S_ISSOCK(server.path.stat().st_mode)


def test_status_is_answered_and_commands_are_queued(server):
    assert ctl_request(server.path, {"cmd": "status"}) == {"ok": True, "status": {"state": "idle", "trials_done": 4}}
    assert ctl_request(server.path, {"cmd": "trials", "n": 3}) == {"ok": True, "queued": "trials"}
    assert ctl_request(server.path, {"cmd": "estop"})["ok"]
    assert list(server.commands) == [ControlRequest(Command.TRIALS, 3), ControlRequest(Command.ESTOP)]


@pytest.mark.parametrize(
    "req, text",
    [
        ({"cmd": "fly"}, "unknown command"),
        ({"cmd": "trials", "n": 0}, "from 1 to"),
        ({"cmd": "trials", "n": "3"}, "whole number"),
    ],
)
def test_bad_requests_are_refused_with_the_fix(server, req, text):
    reply = ctl_request(server.path, req)
    assert reply["ok"] is False and text in reply["error"]
    assert not server.commands


def test_no_server_names_the_fix(tmp_path):
    with pytest.raises(ControlSocketError, match="is `trms-rt serve` running"):
        ctl_request(tmp_path / "nothing.sock", {"cmd": "status"})


def test_a_stale_socket_is_replaced_but_a_regular_file_is_not(tmp_path):
    p = tmp_path / "c.sock"
    ControlServer(p, 0o600, dict).close()
    p.write_text("not a socket")
    with pytest.raises(ControlSocketError, match="not a socket"):
        ControlServer(p, 0o600, dict)


def test_default_path_follows_systemd_runtime_directory(monkeypatch):
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/trms-rt")
    assert str(default_socket_path("")) == "/run/trms-rt/control.sock"
    assert str(default_socket_path("/tmp/x.sock")) == "/tmp/x.sock"


# ---------------------------------------------------------------------------- hostile clients


def raw_exchange(path, data: bytes, timeout_s: float = 3.0) -> dict:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    s.connect(str(path))
    try:
        s.sendall(data)
        buf = b""
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
        return json.loads(buf)
    finally:
        s.close()


@pytest.mark.parametrize(
    "payload, text",
    [
        (b"[" * 4096 + b"\n", "at most"),
        (b"[" * 500 + b"\n", "nested"),
        (b'{"cmd": "status", "x": [[[[1]]]]}\n', "nested"),
        (b'{"cmd": "trials", "n": 1, "name": "x"}\n', "unknown key"),
        (b'{"cmd": "estop", "n": 1}\n', "unknown key"),
        (b'{"cmd": "trials", "n": true}\n', "whole number"),
        (b'{"cmd": "trials", "n": 1e300}\n', "whole number"),
        (b'{"cmd": "trials", "n": 10000000000}\n', "from 1 to"),
        (b'{"cmd": ["status"]}\n', "nested"),
        (b'{"cmd": null}\n', "unknown command"),
        (b"\xff\xfe\n", "not UTF-8"),
        (b"[]\n", "not an object"),
        (b"NaN\n", "not an object"),
        (b"x" * (MAX_LINE_BYTES + 10), "bytes"),
        (b'{"cmd": "status"', "not JSON"),  # no newline, then half-close: answered, not hung
    ],
    ids=lambda v: repr(v)[:30] if isinstance(v, bytes) else None,
)
def test_hostile_lines_get_an_error_reply_and_queue_nothing(server, payload, text):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(3.0)
    s.connect(str(server.path))
    s.sendall(payload)
    if not payload.endswith(b"\n") and len(payload) <= MAX_LINE_BYTES:
        s.shutdown(socket.SHUT_WR)
    reply = json.loads(s.makefile("rb").readline())
    s.close()
    assert reply["ok"] is False and text in reply["error"], reply
    assert not server.commands
    assert ctl_request(server.path, {"cmd": "status"})["ok"]  # the server thread lives on


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2 * MAX_LINE_BYTES))
def test_parser_never_raises_anything_but_a_request_error(data):
    try:
        req = parse_request(data)
    except RequestError:
        return
    assert isinstance(req, ControlRequest) and isinstance(req.cmd, Command)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["cmd", "n", "name", "x"]),
        st.sampled_from(["status", "trials", "stop", "estop", "rearm"]) | json_values,
        max_size=4,
    )
)
def test_parser_accepts_exactly_the_schema(req):
    line = json.dumps(req).encode()
    try:
        got = parse_request(line)
    except RequestError:
        ok_trials = (
            req.get("cmd") == "trials"
            and set(req) == {"cmd", "n"}
            and type(req["n"]) is int
            and 1 <= req["n"] <= 100_000
        )
        ok_other = req.get("cmd") in ("status", "stop", "estop", "rearm") and set(req) == {"cmd"}
        assert not (ok_trials or ok_other), req
        return
    assert got.cmd.value == req["cmd"] and set(req) <= {"cmd", "n"}


def test_a_failing_status_callback_is_an_error_reply_not_a_dead_thread(tmp_path):
    def boom():
        raise RuntimeError("deque mutated during iteration")

    srv = ControlServer(tmp_path / "c.sock", 0o600, boom).start()
    try:
        reply = ctl_request(srv.path, {"cmd": "status"})
        assert reply["ok"] is False and "could not answer" in reply["error"]
        assert ctl_request(srv.path, {"cmd": "estop"})["ok"]
    finally:
        srv.close()


def test_estop_is_served_with_idle_and_dripping_clients_connected(server):
    idle = []
    for _ in range(64):
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.connect(str(server.path))
        idle.append(c)
    drip = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    drip.connect(str(server.path))
    stop = threading.Event()

    def dripping():
        for b in b'{"cmd": "sta':
            if stop.wait(0.1):
                return
            try:
                drip.send(bytes([b]))
            except OSError:
                return

    t = threading.Thread(target=dripping)
    t.start()
    try:
        t0 = time.monotonic()
        for _ in range(10):
            assert ctl_request(server.path, {"cmd": "estop"}, timeout_s=2.0) == {"ok": True, "queued": "estop"}
        assert time.monotonic() - t0 < 5.0  # ten answers, not ten deadlines (the old server took 11.7 s for one)
    finally:
        stop.set()
        t.join()
        for c in idle + [drip]:
            c.close()


def test_idle_connections_are_closed_at_their_deadline(tmp_path):
    srv = ControlServer(tmp_path / "c.sock", 0o600, dict, deadline_s=0.3).start()
    try:
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.connect(str(srv.path))
        c.settimeout(3.0)
        assert c.recv(10) == b""  # closed by the server, not by us
        assert srv.stats["deadline"] == 1
    finally:
        srv.close()


def test_a_full_house_evicts_the_oldest_so_a_new_client_is_still_served(tmp_path):
    srv = ControlServer(tmp_path / "c.sock", 0o600, dict, max_clients=8).start()
    hogs = []
    try:
        for _ in range(20):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(srv.path))
            hogs.append(c)
        assert ctl_request(srv.path, {"cmd": "estop"}, timeout_s=2.0)["ok"]
        assert srv.stats["evicted"] >= 12
    finally:
        for c in hogs:
            c.close()
        srv.close()


def test_a_second_instance_is_refused_and_names_the_holder(tmp_path):
    sock = tmp_path / "run" / "control.sock"
    lock = InstanceLock(sock)
    try:
        code = f"import sys; from trms_rt.service.control_socket import InstanceLock\nInstanceLock({str(sock)!r})"
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
        assert r.returncode != 0 and f"pid {os.getpid()}" in r.stderr
        with pytest.raises(ControlSocketError, match=f"pid {os.getpid()}"):
            InstanceLock(sock)  # flock is per open file: a second open in this process is refused too
    finally:
        lock.release()
    InstanceLock(sock).release()  # free again once released


CHURN = str(Path(__file__).resolve().parents[2] / "hil" / "churn.py")


def test_estop_gets_through_a_client_churning_connections(tmp_path):
    """A local client opening and dropping connections in a loop denied `ctl estop` 9 times in 10."""
    srv = ControlServer(tmp_path / "c.sock", 0o600, dict, max_clients=32).start()
    churners = [
        subprocess.Popen([sys.executable, CHURN, str(srv.path), "30"], stderr=subprocess.DEVNULL) for _ in range(2)
    ]
    idle = []
    try:
        for _ in range(16):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(srv.path))
            idle.append(c)
        time.sleep(0.3)  # the storm is on
        delivered, times = 0, []
        for _ in range(50):
            t0 = time.monotonic()
            try:
                delivered += ctl_request(srv.path, {"cmd": "estop"}, timeout_s=2.0) == {"ok": True, "queued": "estop"}
            except ControlSocketError:
                pass
            times.append(time.monotonic() - t0)
        assert all(p.poll() is None for p in churners), "the churn ended before the e-stops did"
        assert delivered == 50, f"{delivered} of 50 e-stops delivered; evicted {srv.stats['evicted']}"
    finally:
        for p in churners:
            p.kill()
            p.wait()
        for c in idle:
            c.close()
        srv.close()


def test_a_live_socket_is_not_taken_over_when_its_lock_file_was_deleted(tmp_path):
    """After `rm control.sock.lock` a second serve unlinked the running one's socket and left it unreachable."""
    path = tmp_path / "run" / "control.sock"
    lock = InstanceLock(path)
    first = ControlServer(path, 0o600, lambda: {"who": "first"}).start()
    try:
        lock.path.unlink()  # anyone who can write the directory can do this
        second_lock = InstanceLock(path)  # a new file, a new lock: the lock alone cannot tell
        with pytest.raises(ControlSocketError, match="another trms-rt serve answers on"):
            ControlServer(path, 0o600, lambda: {"who": "second"})
        second_lock.release()
        assert ctl_request(path, {"cmd": "status"}, timeout_s=2.0)["status"] == {"who": "first"}
    finally:
        first.close()
        lock.release()


def test_a_removed_socket_file_is_made_again_by_the_running_server(tmp_path):
    path = tmp_path / "control.sock"
    srv = ControlServer(path, 0o600, lambda: {"state": "idle"}).start()
    try:
        path.unlink()
        deadline = time.monotonic() + 5
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert stat.S_ISSOCK(path.lstat().st_mode) and stat.S_IMODE(path.lstat().st_mode) == 0o600
        assert ctl_request(path, {"cmd": "estop"}, timeout_s=2.0) == {"ok": True, "queued": "estop"}
        assert srv.stats["rebound"] == 1
    finally:
        srv.close()
    assert not path.exists()
