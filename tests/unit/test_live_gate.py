"""The live view's gate: a web page from another site, a rebound host name and a connection flood are refused."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from trms_rt.logs.live_gate import DEFAULT_ALLOWED_ORIGINS, judge_handshake, machine_names, origin_allowed

NAMES = frozenset({"localhost", "labpc"})


def head(host: str = "127.0.0.1:8765", origin: str | None = None, extra: str = "") -> bytes:
    lines = ["GET / HTTP/1.1", f"Host: {host}", "Upgrade: websocket", "Connection: Upgrade"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    return ("\r\n".join(lines) + extra).encode()


@pytest.mark.parametrize(
    ("request_head", "status"),
    [
        (head(), 0),  # a program (no Origin) on a loopback address
        (head("localhost:8765"), 0),
        (head("[::1]:8765"), 0),
        (head("192.168.1.20:8765"), 0),  # an IP literal cannot be rebound
        (head("labpc:8765"), 0),
        (head(origin="https://app.foxglove.dev"), 0),
        (head(origin="http://localhost:3000"), 0),
        (head(origin="http://127.0.0.1"), 0),
        (head(origin="http://evil.example.com"), 403),
        (head(origin="https://app.foxglove.dev.evil.com"), 403),
        (head(origin="http://app.foxglove.dev"), 403),  # another scheme is another origin
        (head(origin="null"), 403),  # a file:// page or a sandboxed frame
        (head("evil.example.com:8765"), 403),  # DNS rebinding: the name resolves to 127.0.0.1 now
        (head("evil.example.com", origin="http://evil.example.com"), 403),
        (head("127.0.0.1@evil.example.com"), 403),
        (head(""), 403),
        (b"GET / HTTP/1.1\r\nUpgrade: websocket", 400),  # no Host
        (head(extra="\r\nHost: evil.example.com"), 400),  # two Hosts: which one a proxy read is unknown
        (head(origin="http://localhost", extra="\r\nOrigin: http://evil.example.com"), 400),
    ],
)
def test_the_handshake_is_judged_by_host_and_origin(request_head, status):
    verdict = judge_handshake(request_head, DEFAULT_ALLOWED_ORIGINS, NAMES)
    assert verdict.status == status, verdict.reason
    if status == 403:
        assert "Origin" in verdict.reason or "Host" in verdict.reason


def test_an_added_origin_is_let_in_and_the_machine_knows_its_names():
    assert origin_allowed("https://lab.example.org:8443", ["https://lab.example.org"])
    assert not origin_allowed("https://lab.example.org:8443", ["https://lab.example.org:9000"])
    assert (
        judge_handshake(head("lab.example.org", "https://lab.example.org"), ["https://lab.example.org"], NAMES).status
        == 0
    )
    assert "localhost" in machine_names() and socket.gethostname().lower() in machine_names()


foxglove = pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'trms-rt[live]')")
websockets = pytest.importorskip("websockets", reason="the websockets client is not installed")
from websockets.sync.client import connect  # noqa: E402


@pytest.fixture
def live():
    from trms_rt.logs.live import LiveRecorder

    queued: list[dict] = []

    def submit(msg):
        queued.append(msg)
        return None

    lv = LiveRecorder(None, "127.0.0.1", 0, status=dict, submit=submit, control=True, max_clients=8)
    lv.queued = queued
    yield lv
    lv.stop()


def ws(port: int, **kw):
    return connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5, **kw)


def test_a_page_from_another_site_gets_403_and_a_local_program_the_server(live):
    with pytest.raises(websockets.InvalidStatus) as exc:
        ws(live.port, origin="http://evil.example.com")
    assert exc.value.response.status_code == 403 and b"evil.example.com" in exc.value.response.body
    rebound = socket.create_connection(("127.0.0.1", live.port), timeout=5)  # one Host, a rebinding site's
    rebound.sendall(head("evil.example.com:8765", extra="\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"))
    assert rebound.recv(100).startswith(b"HTTP/1.1 403")
    rebound.close()
    for origin in (None, "https://app.foxglove.dev", "http://localhost:5173"):
        with ws(live.port, origin=origin) as client:
            info = json.loads(client.recv(timeout=5))
            assert info["op"] == "serverInfo" and info["name"] == "trms-rt"
    assert live.queued == []  # nothing that was refused reached the service


def test_a_flood_of_connections_gets_503_beyond_the_cap_and_the_view_serves_after_it(live):
    held = []
    try:
        for _ in range(8):
            s = socket.create_connection(("127.0.0.1", live.port))
            held.append(s)
        deadline = time.monotonic() + 5
        while live.gate.connections < 8 and time.monotonic() < deadline:
            time.sleep(0.01)
        extra = socket.create_connection(("127.0.0.1", live.port), timeout=5)
        assert extra.recv(100).startswith(b"HTTP/1.1 503")
        extra.close()
    finally:
        for s in held:
            s.close()
    deadline = time.monotonic() + 5
    while live.gate.connections and time.monotonic() < deadline:
        time.sleep(0.01)
    with ws(live.port) as client:
        assert json.loads(client.recv(timeout=5))["op"] == "serverInfo"


def test_a_slow_handshake_is_closed_at_its_deadline():
    from trms_rt.logs.live_gate import LiveGate

    gate = LiveGate("127.0.0.1", 0, ("127.0.0.1", 9), handshake_timeout_s=0.3)
    try:
        s = socket.create_connection(("127.0.0.1", gate.port), timeout=5)
        s.sendall(b"GET / HTTP/1.1\r\nHo")
        assert s.recv(100) == b""  # closed by the gate
    finally:
        gate.close()


EMFILE = """
import resource, socket, sys, time
from trms_rt.logs.live_gate import LiveGate
resource.setrlimit(resource.RLIMIT_NOFILE, (48, 48))
echo = socket.socket(); echo.bind(("127.0.0.1", 0)); echo.listen(512)
gate = LiveGate("127.0.0.1", 0, echo.getsockname(), max_clients=500)
print(gate.port, flush=True)
sys.stdin.readline()
print(gate.accept_failures, gate._thread.is_alive(), flush=True)
sys.stdin.readline()
"""


def test_out_of_file_descriptors_the_gate_pauses_and_accepts_again():
    """~1010 connections ended the SDK's listener for good (EMFILE); the gate keeps listening."""
    proc = subprocess.Popen([sys.executable, "-c", EMFILE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        port = int(proc.stdout.readline())
        flood = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(80)]
        time.sleep(0.5)
        for s in flood:
            s.close()
        proc.stdin.write("\n")
        proc.stdin.flush()
        failures, alive = proc.stdout.readline().split()
        assert int(failures) > 0 and alive == "True"
        deadline = time.monotonic() + 10
        while True:  # the descriptors come back as the closed connections are reaped
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET / HTTP/1.1\r\nHost: evil.example.com\r\n\r\n")
            s.settimeout(2)
            try:
                answer = s.recv(100)
            except TimeoutError:
                answer = b""
            s.close()
            if answer.startswith(b"HTTP/1.1 403") or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert answer.startswith(b"HTTP/1.1 403")  # judged: the gate is listening and reading again
    finally:
        proc.kill()
        proc.wait()


def test_a_client_sending_garbage_costs_a_line_a_second_not_a_line_a_message(live, caplog):
    """The SDK wrote one line per malformed message: 43 008 lines (4 MB) in 18 s."""
    import logging

    caplog.set_level(logging.WARNING)
    with ws(live.port) as client:
        for _ in range(500):
            client.send("{not json")
        time.sleep(0.5)
    lines = [r for r in caplog.records if "foxglove-sdk" in r.getMessage()]
    assert 1 <= len(lines) <= 2, [r.getMessage()[:80] for r in lines]
