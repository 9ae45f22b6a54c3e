"""Helpers of the multi-process tests and benches (not installed): the emulated node's JSON-line events."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import threading
import time

from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop  # noqa: F401  (re-exported)


def event_queue(proc: subprocess.Popen) -> queue.Queue[dict]:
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


def drain(q: queue.Queue[dict]) -> list[dict]:
    """Every event the process has printed so far, without waiting."""
    out = []
    while not q.empty():
        out.append(q.get())
    return out


SLOW = float(os.environ.get("TRMS_RT_SLOW", "1") or 1)  # > 1 under emulation (the SocketCAN VM): waits scale
# A real-time HIL test whose premise a host stall broke before the event under test (the node timed
# out or the controller faulted on its own) starts again, at most this many times in all: more than
# that is a host that stalls every second, and a failure.
STALL_RETRIES = 3


def wait_event(q: queue.Queue[dict], name: str, timeout_s: float = 20.0, **match) -> dict:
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
