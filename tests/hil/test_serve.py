"""`trms-rt serve` as systemd would run it: a fake NOTIFY_SOCKET, the emulator on the bus, ctl, SIGTERM."""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.harness import SLOW, drain
from hil.harness import event_queue as _events
from hil.harness import wait_event as _wait
from trms_rt.emulator.launcher import child_env
from trms_rt.logs.logread import read_log
from trms_rt.service.store import config_fingerprint, load_feedforward


class NotifySocket:
    """A datagram socket standing in for systemd's NOTIFY_SOCKET; records (time, fields)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            self.messages.append((time.monotonic(), fields))

    def wait_for(self, key: str, value: str | None = None, timeout_s: float = 20.0, after: float = 0.0) -> float:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for t, f in list(self.messages):
                if t >= after and key in f and (value is None or f[key] == value):
                    return t
            time.sleep(0.02)
        raise AssertionError(f"no {key}={value} on the notify socket within {timeout_s} s; got {self.messages[-5:]}")

    def times(self, key: str) -> list[float]:
        return [t for t, f in self.messages if key in f]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


def ctl(cfg: Path, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "trms_rt", "ctl", "-c", str(cfg), "--json", *args],
        capture_output=True,
        text=True,
        timeout=20,
        env=child_env(),
    )
    assert out.returncode == 0, out.stderr + out.stdout
    return json.loads(out.stdout)


def wait_status(cfg: Path, pred, timeout_s: float = 30.0) -> dict:
    end = time.monotonic() + timeout_s
    st = {}
    while time.monotonic() < end:
        st = ctl(cfg, "status")["status"]
        if pred(st):
            return st
        time.sleep(0.2)
    raise AssertionError(f"status never matched; last: {st}")


@contextlib.contextmanager
def serving(tmp_path, hil_config, transport, emulator, overrides: dict):
    """The emulator on the bus and a way to start `trms-rt serve` on the config with ``overrides``."""
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            **overrides,
            "bus": {"interface": interface, "channel": channel},
            "service": {
                "state_dir": str(tmp_path / "state"),
                "log_dir": str(tmp_path / "logs"),
                "control_socket": str(tmp_path / "control.sock"),
            },
        }
    )
    emu = emulator(cfg, interface, channel, mode="realtime")
    events = _events(emu)
    _wait(events, "boot")
    notify = NotifySocket(tmp_path / "notify.sock")
    procs: list[subprocess.Popen] = []

    def start_serve() -> subprocess.Popen:
        env = {**child_env(), "NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "1000000"}
        p = subprocess.Popen(
            [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        procs.append(p)
        return p

    try:
        yield cfg, events, notify, start_serve, tmp_path
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        notify.close()


@pytest.fixture
def serve_setup(tmp_path, hil_config, transport, emulator):
    overrides = {
        "trial": {"duration_s": 3.0, "step_bounds": []},
        # this test is about saving after each update: 3 s trials in real time vary more than 5 %
        # from one to the next, so the rejection of worse updates (tested elsewhere) is widened here
        "ilc": {"reject_margin": 10.0},
        "loop": {"pause_s": 0.5, "safe_stop_ramp_s": 0.3},
    }
    with serving(tmp_path, hil_config, transport, emulator, overrides) as setup:
        yield setup


def test_status_says_when_the_service_plans_the_next_trial(tmp_path, hil_config, transport, emulator):
    """`ctl status` during a settle plan: the pause says it is planning (a 239-simulation plan, 5+ s)."""
    overrides = {
        "trial": {"duration_s": 12.0, "step_bounds": [{"t_s": 6.0, "axis": "yaw", "bound_s": 2.2}]},
        "reference": {"period_s": 12.0},
        "settle_plan": {"after_trial": 1, "before_s": 5.9, "after_s": 5.9, "piece_s": 0.1, "settle_s": 1.0},
        "ilc": {"reject_margin": 10.0},
    }
    with serving(tmp_path, hil_config, transport, emulator, overrides) as (cfg, events, notify, start_serve, _):
        srv = start_serve()
        notify.wait_for("READY", "1", timeout_s=30)
        assert not wait_status(cfg, lambda s: s["state"] == "idle")["planning"]
        # a trial with a deadline overrun is not learned from, nor planned after: three give three chances
        assert ctl(cfg, "trials", "3")["ok"]
        st = wait_status(
            cfg, lambda s: s["planning"] or (s["trials_done"] == 3 and s["state"] == "idle"), timeout_s=150 * SLOW
        )
        if not st["planning"] and st["loop"]["overruns"] >= 3 and st["saved_feedforward_trial"] == 0:
            pytest.skip(
                f"every trial had a deadline overrun on this loaded machine ({st['loop']['overruns']}): none planned"
            )
        assert st["planning"] and st["state"] == "pause", f"no plan seen: {st}"
        line = f"pause: planning the yaw steps of trial {st['trial'] + 1} on the rig model"
        assert st["line"].startswith(line), st["line"]
        st = wait_status(cfg, lambda s: s["trials_done"] == 3 and s["state"] == "idle", timeout_s=150 * SLOW)
        assert not st["planning"] and st["line"].startswith("idle"), st
        srv.send_signal(signal.SIGTERM)
        assert srv.wait(15) == 0


def test_serve_ready_watchdog_trials_sigterm_and_resume(serve_setup):
    cfg, events, notify, start_serve, tmp = serve_setup
    srv = start_serve()
    t_ready = notify.wait_for("READY", "1", timeout_s=30)
    assert wait_status(cfg, lambda s: s["state"] == "idle")["trials_done"] == 0

    assert ctl(cfg, "trials", "2")["ok"]
    _wait(events, "armed", timeout_s=10)
    st = wait_status(cfg, lambda s: s["trials_done"] == 2 and s["state"] == "idle", timeout_s=30)
    assert st["last_trial"]["trial"] == 2 and st["last_trial"]["aborted"] is None
    # learned from both and saved after each update; on a noisy machine a deadline overrun in
    # trial 2 means it is (rightly) not learned from, which the log check below accounts for
    assert st["saved_feedforward_trial"] == 2 or st["last_trial"]["overruns"] > 0, st["last_trial"]
    assert st["loop"]["cycles"] > 600

    # WATCHDOG=1 from the loop, every half WATCHDOG_USEC (0.5 s), idle and in trials alike
    pings = [t for t in notify.times("WATCHDOG") if t > t_ready]
    assert len(pings) >= 8, pings
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    assert max(gaps) < 0.9, f"watchdog gaps {max(gaps):.3f} s (WATCHDOG_USEC 1 s)"
    assert any("STATUS" in f for _, f in notify.messages)

    # SIGTERM in the middle of a trial: ramp to 0 V, disarm, save, finish the log, exit 0
    stalled = 0  # trials the node zeroed on its own before SIGTERM (a host stall past its command timeout)
    while True:
        drain(events)  # trials 1 and 2 ended with outputs_zeroed (disarmed): only this batch's events count
        assert ctl(cfg, "trials", "5")["ok"]
        _wait(events, "armed", timeout_s=10)
        time.sleep(1.0)
        if not [e for e in drain(events) if e["event"] == "outputs_zeroed"]:
            break
        # the run faulted, rightly; an operator would rearm, and so does this test, a bounded number of times
        stalled += 1
        assert stalled < 3, "the node timed out before SIGTERM in 3 attempts: the host stalls the bus every second"
        wait_status(cfg, lambda s: s["state"] == "fault", timeout_s=10)
        assert ctl(cfg, "rearm")["ok"]
    t_term = time.time()
    srv.send_signal(signal.SIGTERM)
    zeroed = _wait(events, "outputs_zeroed", timeout_s=5)
    assert zeroed["why"] in ("disarmed", "timeout")  # the controller's disarm, or the node's timeout if the hub stalled
    assert 0 <= zeroed["wall"] - t_term < 0.3 + 0.2, zeroed  # safe_stop_ramp_s + margin
    assert srv.wait(15) == 0, srv.stderr.read()
    err = srv.stderr.read()
    assert "feedforward saved" in err
    notify.wait_for("STOPPING", "1", timeout_s=1)

    logs = sorted((tmp / "logs").glob("*.mcap"))
    assert len(logs) == 1
    log = read_log(logs[0])
    assert log.indexed, log.problems  # finished, not just flushed
    names = [e["event"] for e in log.messages["/trms/event"]]
    assert names[0] == "service_start" and names[-1] == "stop" and "trial_aborted" in names
    summaries = log.messages["/trms/trial_summary"]
    assert [s["trial"] for s in summaries] == list(range(1, 4 + stalled))
    assert all(x["update"] == "accepted" or x["overruns"] > 0 for x in summaries[:2]), summaries
    n_learned = sum(x["update"] == "accepted" for x in summaries)
    assert n_learned >= 1 and all(x["update"] == "rejected" for x in summaries[2:])

    from trms_rt.config import load_config
    from trms_rt.runtime.trials import make_scenario

    c = load_config(cfg)
    mu, msg, learned, _problem = load_feedforward(
        tmp / "state" / "feedforward.json", config_fingerprint(c), (make_scenario(c).n_outer, 2)
    )
    assert mu is not None and learned == n_learned, msg  # the aborted third trial was not learned from

    # restart: it resumes that feedforward and says so
    srv2 = start_serve()
    notify.wait_for("READY", "1", timeout_s=30, after=time.monotonic())
    srv2.send_signal(signal.SIGTERM)
    assert srv2.wait(15) == 0
    err2 = srv2.stderr.read()
    assert f"resumed the feedforward learned from {n_learned} trial(s)" in err2, err2


def _raw_ctl(path: Path, data: bytes) -> dict:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(str(path))
    s.sendall(data)
    reply = json.loads(s.makefile("rb").readline())
    s.close()
    return reply


def test_serve_survives_hostile_requests_own_state_files_and_a_second_instance(serve_setup):
    cfg, events, notify, start_serve, tmp = serve_setup
    state = tmp / "state"
    state.mkdir()
    (state / "feedforward.json").write_text("[]")  # not a feedforward: refused and moved aside, never a crash loop
    srv = start_serve()
    notify.wait_for("READY", "1", timeout_s=30)
    sock = tmp / "control.sock"
    for line in (b'{"cmd":"trials","n":1,"name":"x"}\n', b"[" * 900 + b"\n", b'{"cmd":"trials","n":true}\n', b"\xff\n"):
        reply = _raw_ctl(sock, line)
        assert reply["ok"] is False, reply
    # idle clients do not take the e-stop away
    idle = [socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) for _ in range(16)]
    for c in idle:
        c.connect(str(sock))
    assert ctl(cfg, "estop")["ok"]
    for c in idle:
        c.close()
    # a second serve is refused before it touches the live socket, the state or the bus
    second = start_serve()
    assert second.wait(30) == 2
    err2 = second.stderr.read()
    assert f"pid {srv.pid}" in err2 and "another trms-rt serve" in err2, err2
    assert wait_status(cfg, lambda s: s["state"] == "idle")["fault"] is None  # the first is untouched
    srv.send_signal(signal.SIGTERM)
    assert srv.wait(15) == 0
    err = srv.stderr.read()
    assert "is not a feedforward file" in err and "moved aside" in err, err
    assert "Traceback" not in err
    assert list(state.glob("feedforward.json.rejected-*"))
