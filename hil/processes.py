"""Start the loopback hub and the emulator as separate OS processes (for ``trms-rt hil`` and tests)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator, TextIO

from hil.hub import LOOPBACK, free_port
from trms_rt.config import Config


def wait_for_port(port: int, timeout_s: float = 10.0) -> None:
    """Block until 127.0.0.1:``port`` accepts connections."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex((LOOPBACK, port)) == 0:
                return
        time.sleep(0.02)
    raise TimeoutError(f"hub on {LOOPBACK}:{port} did not start within {timeout_s:g} s")


def start_hub(port: int, sched_priority: int = 0) -> subprocess.Popen:
    """``python -m hil.hub --port PORT`` as a child process, once it listens (SCHED_FIFO if a priority is given)."""
    proc = subprocess.Popen([sys.executable, "-m", "hil.hub", "--port", str(port),
                             "--sched-priority", str(sched_priority)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=_env())
    try:
        wait_for_port(port)
    except TimeoutError:
        proc.kill()
        raise
    return proc


def start_emulator(config_path: str | Path, channel: str, mode: str | None = None, faults: list[str] = (),
                   interface: str = "remote", events_file=subprocess.PIPE) -> subprocess.Popen:
    """``trms-rt emulate`` (as ``python -m hil``) as a child process on ``channel``."""
    cmd = [sys.executable, "-m", "hil", "-c", str(config_path), "--channel", channel, "--interface", interface]
    if mode:
        cmd += ["--mode", mode]
    for f in faults:
        cmd += ["--fault", f]
    return subprocess.Popen(cmd, stdout=events_file, stderr=subprocess.PIPE, text=True, env=_env())


def _env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL if it does not exit."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def hil_session(cfg: Config, config_path: str | Path, faults: list[str] = (), log: TextIO | None = None,
                events_path: str | Path | None = None) -> Iterator[Config]:
    """Hub + emulator processes on a free loopback port; yields ``cfg`` pointed at that bus.

    The emulator's JSON-line events go to ``events_path`` if given.
    """
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    hub = start_hub(port, cfg.emulator.sched_priority if cfg.emulator.mode == "realtime" else 0)
    emu = None
    events = open(events_path, "w") if events_path else subprocess.DEVNULL
    try:
        emu = start_emulator(config_path, channel, cfg.emulator.mode, faults, events_file=events)
        yield dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, interface="remote", channel=channel))
    finally:
        if emu is not None:
            stop(emu)
            if log is not None and emu.stderr is not None:
                tail = emu.stderr.read()
                if tail.strip():
                    log.write("emulator: " + tail[-2000:])
        stop(hub)
        if events_path:
            events.close()


def event_queue(proc: subprocess.Popen) -> "queue.Queue[dict]":
    """The emulator's JSON-line events (stdout), parsed on a thread, in a queue."""
    q: queue.Queue = queue.Queue()

    def pump():
        for line in proc.stdout:
            try:
                q.put(json.loads(line))
            except ValueError:
                pass

    threading.Thread(target=pump, daemon=True).start()
    return q


def drain(q: "queue.Queue[dict]") -> list[dict]:
    """Every event the process has printed so far, without waiting."""
    out = []
    while not q.empty():
        out.append(q.get())
    return out


SLOW = float(os.environ.get("TRMS_RT_SLOW", "1") or 1)  # > 1 under emulation (the SocketCAN VM): waits scale


def wait_event(q: "queue.Queue[dict]", name: str, timeout_s: float = 20.0, **match) -> dict:
    """The next event ``name`` whose fields match, or AssertionError after ``timeout_s`` (× TRMS_RT_SLOW)."""
    timeout_s *= SLOW
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            ev = q.get(timeout=max(0.01, end - time.monotonic()))
        except queue.Empty:
            break
        if ev["event"] == name and all(ev.get(k) == v for k, v in match.items()):
            return ev
    raise AssertionError(f"no {name} event within {timeout_s} s")
