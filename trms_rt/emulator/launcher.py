"""Start the loopback hub and the emulated node as separate OS processes (``trms-rt hil``, tests, benches)."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any, TextIO

from trms_rt.config import Config
from trms_rt.emulator.hub import LOOPBACK, free_port


def wait_for_port(port: int, timeout_s: float = 10.0) -> None:
    """Block until 127.0.0.1:``port`` accepts connections."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex((LOOPBACK, port)) == 0:
                return
        time.sleep(0.02)
    raise TimeoutError(f"hub on {LOOPBACK}:{port} did not start within {timeout_s:g} s")


def start_hub(port: int, sched_priority: int = 0, timing: Path | None = None) -> subprocess.Popen:
    """``trms-rt hub --port PORT`` as a child process, once it listens (SCHED_FIFO if a priority is given).

    ``timing``: a new ``.npy`` file the hub writes at exit, one row per forwarded frame.
    """
    cmd = [sys.executable, "-m", "trms_rt", "hub", "--port", str(port), "--sched-priority", str(sched_priority)]
    proc = subprocess.Popen(
        cmd + (["--timing", str(timing)] if timing is not None else []),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=child_env(),
    )
    try:
        wait_for_port(port)
    except TimeoutError:
        proc.kill()
        raise
    return proc


def start_emulator(
    config_path: str | Path | Sequence[str | Path],
    channel: str,
    mode: str | None = None,
    faults: Sequence[str] = (),
    interface: str = "remote",
    events_file=subprocess.PIPE,
) -> subprocess.Popen:
    """``trms-rt emulate`` as a child process on ``channel``; ``config_path`` may be layers (``-c`` each)."""
    layers = [config_path] if isinstance(config_path, (str, Path)) else list(config_path)
    cmd = [
        sys.executable,
        "-m",
        "trms_rt",
        "emulate",
        *(arg for layer in layers for arg in ("-c", str(layer))),
        "--channel",
        channel,
        "--interface",
        interface,
    ]
    if mode:
        cmd += ["--mode", mode]
    for f in faults:
        cmd += ["--fault", f]
    return subprocess.Popen(cmd, stdout=events_file, stderr=subprocess.PIPE, text=True, env=child_env())


def child_env() -> dict:
    """This environment, with the directory holding this ``trms_rt`` first on PYTHONPATH (a source
    tree or site-packages): a child process runs the same code as its parent."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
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
def hil_session(
    cfg: Config,
    config_path: str | Path | Sequence[str | Path],
    faults: Sequence[str] = (),
    log: TextIO | None = None,
    events_path: str | Path | None = None,
) -> Iterator[Config]:
    """Hub + emulator processes on a free loopback port; yields ``cfg`` pointed at that bus.

    The emulator's JSON-line events go to ``events_path`` if given. Without the ``hub`` extra it raises
    :class:`~trms_rt.errors.MissingExtra` at once (the hub process would only time out).
    """
    from trms_rt.errors import require_extra

    require_extra("can_remote", "hub", "hil's loopback CAN hub")
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    hub = start_hub(port, cfg.emulator.sched_priority if cfg.emulator.mode == "realtime" else 0)
    emu = None
    events: IO[Any] | int = open(events_path, "w") if events_path else subprocess.DEVNULL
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
        if not isinstance(events, int):
            events.close()
