"""The Foxglove live view, tested as a Foxglove client would: the real WebSocket protocol
(``foxglove.sdk.v1``: serverInfo → advertise → subscribe → binary message frames; service calls)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import threading
import time

import pytest

from hil.harness import SLOW
from trms_rt.config import Config
from trms_rt.emulator.hub import free_port
from trms_rt.emulator.launcher import child_env

pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'trms-rt[live]')")
websockets = pytest.importorskip("websockets", reason="the websockets client is not installed")
from websockets.sync.client import connect  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # websockets: connect() outside `with`


class Client:
    """A minimal Foxglove WebSocket client on a thread: subscribes to topics, keeps what arrives."""

    def __init__(self, port: int, topics: tuple[str, ...], timeout_s: float = 60.0):
        self.port, self.topics = port, topics
        self.messages: dict[str, list[dict]] = {t: [] for t in topics}
        self.channels: dict[str, dict] = {}
        self.services: dict[str, int] = {}
        self.responses: dict[int, tuple[int, bytes]] = {}
        self.errors: list[str] = []
        self.parameters: dict[str, object] | None = None
        self.statuses: list[str] = []
        self._subs: dict[int, str] = {}
        self.ws = self._connect(timeout_s)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _connect(self, timeout_s: float):
        end = time.monotonic() + timeout_s
        while True:
            try:
                return connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2)
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.05)

    def _run(self) -> None:
        try:
            for raw in self.ws:
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            self.channels[ch["topic"]] = ch
                            if ch["topic"] in self.topics:
                                sid = len(self._subs) + 1
                                self._subs[sid] = ch["topic"]
                                subs.append({"id": sid, "channelId": ch["id"]})
                        if subs:
                            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    elif msg["op"] == "advertiseServices":
                        self.services.update({s["name"]: s["id"] for s in msg["services"]})
                    elif msg["op"] == "parameterValues":
                        self.parameters = {p["name"]: p.get("value") for p in msg["parameters"]}
                    elif msg["op"] == "status":
                        self.statuses.append(msg["message"])
                    elif msg["op"] == "serviceCallFailure":
                        self.responses[msg["callId"]] = (-1, msg["message"].encode())
                elif raw[0] == 0x01:  # message data: op, subscription id, log time, payload
                    sid = struct.unpack_from("<I", raw, 1)[0]
                    self.messages[self._subs[sid]].append(json.loads(raw[13:]))
                elif raw[0] == 0x03:  # service call response: op, service id, call id, encoding, payload
                    _, call_id, n = struct.unpack_from("<III", raw, 1)
                    self.responses[call_id] = (0, raw[13 + n :])
        except websockets.ConnectionClosed:
            pass
        except Exception as exc:  # the test reports it
            self.errors.append(repr(exc))

    def call(self, service: str, payload: dict | bytes, call_id: int, timeout_s: float = 10.0) -> tuple[int, bytes]:
        end = time.monotonic() + timeout_s
        while service not in self.services and time.monotonic() < end:
            time.sleep(0.02)
        enc = b"json"
        body = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        frame = struct.pack("<BIII", 0x02, self.services[service], call_id, len(enc)) + enc + body
        self.ws.send(frame)
        while call_id not in self.responses and time.monotonic() < end:
            time.sleep(0.005)
        return self.responses[call_id]

    def close(self) -> None:
        self.ws.close()
        self.thread.join(5)


def test_a_client_sees_every_cycle_of_a_real_time_hil_run_in_order(hil_config, tmp_path):
    port = free_port()
    cfg = hil_config({"trial": {"duration_s": 3.0, "step_bounds": []}, "emulator": {"mode": "realtime"}})
    proc = subprocess.Popen(
        [sys.executable, "-m", "trms_rt", "hil", "-c", str(cfg), "-n", "1", "--json", "--live", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )
    client = Client(port, ("/trms/cycle", "/trms/trial_summary"))
    out, err = proc.communicate(timeout=120 * SLOW)
    client.close()
    assert proc.returncode == 0, err[-2000:]
    assert not client.errors
    assert {"/trms/cycle", "/trms/event", "/trms/trial_summary"} <= set(client.channels)
    assert json.loads(client.channels["/trms/cycle"]["schema"])["title"] == "trms.Cycle"  # the log's schema
    samples = [m["sample"] for m in client.messages["/trms/cycle"]]
    assert len(samples) >= 0.99 * 300, (len(samples), err[-1000:])
    assert samples == sorted(samples) and samples[-1] == 299
    assert client.messages["/trms/trial_summary"] and client.messages["/trms/trial_summary"][0]["trial"] == 1
    assert "live view: ws://127.0.0.1:" in err


def _serve_live(transport, hil_config, emulator, tmp_path, *flags: str, **overrides) -> tuple[subprocess.Popen, int]:
    """The emulated node (real time) and `trms-rt serve --live` on a free port, with its dirs under tmp_path."""
    interface, channel = transport[:2]
    port = free_port()
    cfg = hil_config(
        {
            "bus": {"interface": interface, "channel": channel},
            "emulator": {"mode": "realtime"},
            "service": {
                "state_dir": str(tmp_path / "state"),
                "log_dir": str(tmp_path / "logs"),
                "control_socket": str(tmp_path / "ctl.sock"),
            },
            **overrides,
        }
    )
    emulator(cfg, interface, channel, mode="realtime")
    srv = subprocess.Popen(
        [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg), "--live", f"127.0.0.1:{port}", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )
    return srv, port


def _wait_idle(client: Client) -> None:
    """Until the service reports idle (it waits for the node first)."""
    end, state, call, body = time.monotonic() + 60 * SLOW, None, 100, b""
    while state != "idle" and time.monotonic() < end:
        call += 1
        code, body = client.call("/trms/status", {}, call)
        state = json.loads(body)["status"]["state"] if code == 0 else None
        time.sleep(0.1)
    assert state == "idle", body


def test_serve_offers_estop_always_and_trials_only_with_live_control(transport, hil_config, emulator, tmp_path):
    srv, port = _serve_live(transport, hil_config, emulator, tmp_path)
    try:
        client = Client(port, ("/trms/event",))
        _wait_idle(client)
        assert {"/trms/status", "/trms/stop", "/trms/estop"} <= set(client.services)
        assert not {"/trms/trials", "/trms/rearm"} & set(client.services)  # not even advertised
        for k, junk in enumerate((b"\xff\xfe not json", b"[1, 2]", b"{" * 5000, b" " * 100_000)):
            code, body = client.call("/trms/stop", junk, 50 + k)  # refused with a reason, or harmless
            assert code in (-1, 0), body
        code, body = client.call("/trms/estop", {}, 2)
        assert code == 0 and json.loads(body) == {"ok": True, "queued": "estop"}, body
        code, body = client.call("/trms/status", {}, 3)
        assert code == 0 and json.loads(body)["status"]["state"] == "idle"
        client.ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "p1"}))
        end = time.monotonic() + 10 * SLOW
        while client.parameters is None and time.monotonic() < end:
            time.sleep(0.02)
        assert client.parameters["control.sample_time_s"] == 0.01
        assert client.parameters["control.actuator.voltage_limit_V"] == 2.5
        client.parameters = None  # a set is refused: the reply carries the unchanged value
        client.ws.send(
            json.dumps(
                {
                    "op": "setParameters",
                    "id": "p2",
                    "parameters": [{"name": "control.actuator.voltage_limit_V", "value": 24.0}],
                }
            )
        )
        end = time.monotonic() + 10 * SLOW
        while client.parameters is None and time.monotonic() < end:
            time.sleep(0.02)
        assert client.parameters == {"control.actuator.voltage_limit_V": 2.5}
        client.close()
    finally:
        srv.terminate()
        out, err = srv.communicate(timeout=30 * SLOW)
    assert srv.returncode == 0, err[-2000:]


def _set(client: Client, rid: str, **values) -> dict:
    client.parameters = None
    params = [{"name": k.replace("__", "."), "value": v} for k, v in values.items()]
    client.ws.send(json.dumps({"op": "setParameters", "id": rid, "parameters": params}))
    end = time.monotonic() + 10 * SLOW
    while client.parameters is None and time.monotonic() < end:
        time.sleep(0.02)
    assert client.parameters is not None, client.errors
    return client.parameters


def test_live_control_sets_a_learning_setting_for_the_next_batch_and_refuses_the_rest(
    transport, hil_config, emulator, tmp_path
):
    from trms_rt.logs.logread import iter_log

    srv, port = _serve_live(
        transport,
        hil_config,
        emulator,
        tmp_path,
        "--live-control",
        trial={"duration_s": 1.0, "step_bounds": []},
        ilc={"max_saturation_share": 1.0},
    )
    try:
        client = Client(port, ("/trms/event",))
        _wait_idle(client)
        assert _set(client, "p1", ilc__change_weight=[0.002, 0.0004]) == {"ilc.change_weight": [0.002, 0.0004]}
        # a safety limit, a bad value and an unknown name: unchanged, and the client is told why
        got = _set(client, "p2", control__actuator__voltage_limit_V=24.0, ilc__q_filter_s=[-1.0, 0.1], nope=1)
        assert got == {"control.actuator.voltage_limit_V": 2.5, "ilc.q_filter_s": list(Config().ilc.q_filter_s)}, got
        end = time.monotonic() + 10 * SLOW
        while len(client.statuses) < 3 and time.monotonic() < end:
            time.sleep(0.02)
        text = " | ".join(client.statuses)
        assert "voltage_limit_V is read-only" in text and "ilc.q_filter_s" in text and "out of range" in text, text
        code, body = client.call("/trms/status", {}, 1)
        assert json.loads(body)["status"]["settings_changed"] == {"ilc.change_weight": [0.002, 0.0004]}
        code, body = client.call("/trms/trials", {"n": 1}, 2)
        assert code == 0, body
        end = time.monotonic() + 60 * SLOW
        while not any(m.get("event") == "disarm" for m in client.messages["/trms/event"]) and time.monotonic() < end:
            time.sleep(0.05)
        client.close()
    finally:
        srv.terminate()
        out, err = srv.communicate(timeout=30 * SLOW)
    assert srv.returncode == 0, err[-2000:]
    assert "Callback failed" not in err, err[-2000:]  # the SDK calls every listener method on a subscribe
    (log,) = (tmp_path / "logs").glob("*.mcap")
    events = [r.value for r in iter_log(log) if r.kind == "message" and r.name == "/trms/event"]
    names = [e["event"] for e in events]
    assert "settings" in names and "arm" in names and names.index("settings") < names.index("arm"), names
    (changed,) = [e["detail"] for e in events if e["event"] == "settings"]
    assert changed["changes"] == {"ilc.change_weight": [0.002, 0.0004]}


def test_a_non_loopback_live_address_needs_an_explicit_flag(hil_config):
    cfg = hil_config()
    proc = subprocess.run(
        [sys.executable, "-m", "trms_rt", "hil", "-c", str(cfg), "-n", "1", "--live", "0.0.0.0:8765"],
        capture_output=True,
        text=True,
        timeout=120,
        env=child_env(),
    )
    assert proc.returncode == 2 and "--live-public" in proc.stderr and "SSH tunnel" in proc.stderr


def test_replay_plays_a_log_to_the_live_view_in_order(tmp_path):
    log = tmp_path / "run.mcap"
    cfg = tmp_path / "short.yaml"
    import yaml

    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    c = yaml.safe_load((root / "config" / "trms.yaml").read_text())
    c["trial"].update(duration_s=2.0, step_bounds=[])
    c["bus"]["dbc_file"] = str(root / "config" / "trms.dbc")
    cfg.write_text(yaml.safe_dump(c))
    made = subprocess.run(
        [sys.executable, "-m", "trms_rt", "simulate", "-c", str(cfg), "-n", "1", "--log", str(log)],
        capture_output=True,
        text=True,
        timeout=120,
        env=child_env(),
    )
    assert made.returncode == 0, made.stderr
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trms_rt",
            "replay",
            str(log),
            "--live",
            f"127.0.0.1:{port}",
            "--speed",
            "20",
            "--wait",
            str(3 * SLOW),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )
    client = Client(port, ("/trms/cycle", "/trms/trial_summary"))
    out, err = proc.communicate(timeout=120 * SLOW)
    client.close()
    assert proc.returncode == 0, err
    samples = [m["sample"] for m in client.messages["/trms/cycle"]]
    assert samples == list(range(200)) and "replayed" in out
    assert len(client.messages["/trms/trial_summary"]) == 1


def test_hostile_service_requests_get_a_failure_and_the_server_keeps_serving():
    from trms_rt.logs.live import LiveRecorder
    from trms_rt.service.control_socket import RequestError, parse_request

    queued: list[dict] = []

    def submit(msg: dict) -> str | None:  # the service's path: the control socket's own parser
        try:
            parse_request(json.dumps(msg).encode())
        except RequestError as exc:
            return str(exc)
        queued.append(msg)
        return None

    live = LiveRecorder(None, "127.0.0.1", 0, status=lambda: {"state": "idle"}, submit=submit, control=True)
    client = Client(live.port, ())
    try:
        hostile = [
            b"[" * 100_000,  # nesting past Python's recursion limit
            b"{" + b'"a": 1, ' * 2000 + b'"n": 1}',  # far past a request's size
            b"\xff\xfe\xfd",
            b"[1, 2]",
            json.dumps({"n": "3"}).encode(),
            json.dumps({"n": 10**12}).encode(),
            json.dumps({"n": 1.5}).encode(),
        ]
        for i, payload in enumerate(hostile, 1):
            code, body = client.call("/trms/trials", payload, i)
            assert code == -1 and body, (payload[:40], body)
        assert queued == []
        code, body = client.call("/trms/estop", {}, 100)  # still serving, and the right thing still works
        assert code == 0 and json.loads(body) == {"ok": True, "queued": "estop"}
        assert queued == [{"cmd": "estop"}] and client.errors == []
        # an estop stops whatever its body: these were refused as "not a JSON object"
        odd = [b"null", b"[]", b'""', b"1", b"true", b"\xff\xfe", b"x" * 5000, b'{"cmd": "trials"}', b""]
        for i, payload in enumerate(odd, 200):
            code, body = client.call("/trms/estop", payload, i)
            assert code == 0 and json.loads(body) == {"ok": True, "queued": "estop"}, (payload[:20], body)
        code, body = client.call("/trms/trials", b'{"n": 1, "n": 50}', 300)  # which n? refused, not guessed
        assert code == -1 and b"twice" in body
        assert queued == [{"cmd": "estop"}] * (1 + len(odd))
    finally:
        client.close()
        live.close()


def test_one_set_parameters_message_with_many_names_disconnects_nobody():
    """≥ 1024 refused names gave one status each: the SDK's control queue overflowed and closed every client."""
    from trms_rt.logs.live import LiveRecorder

    live = LiveRecorder(None, "127.0.0.1", 0, status=dict, submit=lambda m: None, parameters={"ilc.learning_gain": 0.5})
    reader = Client(live.port, ("/trms/event",))
    writer = Client(live.port, ())
    try:
        for round_ in range(5):
            names = [{"name": f"no.such.{round_}.{k}", "value": 1.0} for k in range(3000)]
            writer.ws.send(json.dumps({"op": "setParameters", "id": f"s{round_}", "parameters": names}))
        end = time.monotonic() + 10 * SLOW
        while len(reader.statuses) < 5 and time.monotonic() < end:
            time.sleep(0.02)
        assert len(reader.statuses) == 5 and all("3000 parameter" in t or "more" in t for t in reader.statuses)
        live.event(1, "still_here")
        end = time.monotonic() + 10 * SLOW
        while not reader.messages["/trms/event"] and time.monotonic() < end:
            time.sleep(0.02)
        assert reader.messages["/trms/event"][0]["event"] == "still_here"  # the reading client is still served
        assert reader.errors == [] and writer.errors == []
    finally:
        reader.close()
        writer.close()
        live.close()


def test_replay_does_not_wait_out_a_gap_of_weeks_in_a_log(tmp_path):
    """A crafted log with 53 days between two messages kept replay waiting silently for 53 days."""
    from trms_rt.logs.recorder import Recorder

    log = tmp_path / "gap.mcap"
    with Recorder(log, metadata={"config": "x"}) as rec:
        rec.event(0, "first")
        rec.event(53 * 86400 * 10**9, "second")
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "trms_rt", "replay", str(log), "--live", "127.0.0.1:0", "--speed", "10"],
        capture_output=True,
        text=True,
        timeout=60 * SLOW,
        env=child_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert "replayed 2 messages" in proc.stdout and "without messages in the log" in proc.stderr
    assert time.monotonic() - t0 < 30 * SLOW


CHURN = str(__import__("pathlib").Path(__file__).resolve().parents[2] / "hil" / "churn.py")


def test_a_real_serve_refuses_foreign_pages_outlives_floods_and_keeps_its_socket(
    transport, hil_config, emulator, tmp_path
):
    """The four ways the probe drove or silenced a running serve, against the real process."""
    import socket

    from trms_rt.service.control_socket import ctl_request

    srv, port = _serve_live(transport, hil_config, emulator, tmp_path, "--live-control")
    sock = tmp_path / "ctl.sock"
    try:
        client = Client(port, ("/trms/event",))
        _wait_idle(client)
        # 1. a page from another site, and a rebound host name: refused before the SDK sees them
        with pytest.raises(websockets.InvalidStatus) as exc:
            connect(f"ws://127.0.0.1:{port}", origin="http://evil.example.com", open_timeout=5 * SLOW)
        assert exc.value.response.status_code == 403
        raw = socket.create_connection(("127.0.0.1", port), timeout=5 * SLOW)
        raw.sendall(b"GET / HTTP/1.1\r\nHost: evil.example.com\r\nUpgrade: websocket\r\n\r\n")
        assert raw.recv(100).startswith(b"HTTP/1.1 403")
        raw.close()
        # 3. a flood of connections: answered 503 beyond the cap, and the view serves afterwards
        flood = [socket.create_connection(("127.0.0.1", port), timeout=5 * SLOW) for _ in range(80)]
        flood[-1].settimeout(5 * SLOW)
        assert flood[-1].recv(100).startswith(b"HTTP/1.1 503")
        for s in flood:
            s.close()
        # 2. e-stops while a process churns connections on the control socket and 32 sit idle
        churn = subprocess.Popen([sys.executable, CHURN, str(sock), str(30 * SLOW)])
        idle = []
        for _ in range(32):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(sock))
            idle.append(c)
        try:
            time.sleep(0.3)
            delivered = sum(ctl_request(sock, {"cmd": "estop"}, 2.0 * SLOW)["ok"] for _ in range(20))
        finally:
            churn.kill()
            churn.wait()
            for c in idle:
                c.close()
        assert delivered == 20
        code, body = client.call("/trms/status", {}, 900)  # the first live client was never dropped
        assert code == 0, body
        client.close()
        # 5. the lock file removed: a second serve is refused and the first keeps its socket
        (tmp_path / "ctl.sock.lock").unlink()
        cfg = next(tmp_path.glob("*.yaml"))
        second = subprocess.run(
            [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg)],
            capture_output=True,
            text=True,
            timeout=60 * SLOW,
            env=child_env(),
        )
        assert second.returncode == 2 and "another trms-rt serve answers on" in second.stderr, second.stderr
        assert ctl_request(sock, {"cmd": "status"}, 2.0 * SLOW)["ok"]
    finally:
        srv.terminate()
        out, err = srv.communicate(timeout=30 * SLOW)
    assert srv.returncode == 0, err[-2000:]
