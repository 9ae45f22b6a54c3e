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


def simulate_over_can(cfg, *extra: str) -> list[str]:
    """The argv of ``trms-rt simulate --backend can -c CFG --no-progress EXTRA…``: the controller as a process."""
    import sys

    return [sys.executable, "-m", "trms_rt", "simulate", "-c", str(cfg), "--backend", "can", "--no-progress", *extra]


def armed_rig(
    start_node, start_controller, before: str
) -> tuple[subprocess.Popen, queue.Queue[dict], subprocess.Popen]:
    """(node, its events, controller) 1 s into an armed trial with nothing zeroed: the premise of ``before``.

    ``start_node()`` and ``start_controller()`` start the processes. When a host stall zeroed the
    node or ended the controller first, both are killed and started again, STALL_RETRIES times in
    all; then AssertionError lists what happened each time.
    """
    early = []
    for _ in range(STALL_RETRIES):
        node = start_node()
        events = event_queue(node)
        wait_event(events, "boot")
        ctrl = start_controller()
        wait_event(events, "armed", timeout_s=20)
        time.sleep(1.0)
        zeroed = [e for e in drain(events) if e["event"] == "outputs_zeroed"]
        if not zeroed and ctrl.poll() is None:
            return node, events, ctrl
        early.append(zeroed or f"controller exited {ctrl.poll()}")
        for p in (ctrl, node):
            p.kill()
            p.wait(timeout=20)
    raise AssertionError(f"the rig stopped before {before} in all {STALL_RETRIES} attempts: {early}")
