"""Helpers of the multi-process tests and benches (not installed): the emulated node's JSON-line events."""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import subprocess
import threading
import time
from collections.abc import Callable
from typing import TypeVar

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

T = TypeVar("T")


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


@dataclasses.dataclass(frozen=True)
class Broken:
    """What one attempt of :func:`until_premise` saw instead of its premise (it has cleaned up after itself)."""

    why: object


def until_premise(attempt: Callable[[int], T | Broken], premise: str) -> T:
    """``attempt(i)``'s result for the first ``i`` < STALL_RETRIES whose premise held, else AssertionError.

    An attempt returns :class:`Broken` when a host stall broke the premise before the event under
    test (the node timed out, the trial ended early) and it has stopped what it started; the
    error lists each attempt's ``why``.
    """
    early = []
    for i in range(STALL_RETRIES):
        got = attempt(i)
        if not isinstance(got, Broken):
            return got
        early.append(got.why)
    raise AssertionError(f"{premise} held in none of {STALL_RETRIES} attempts: {early}")


def armed_rig(
    start_node, start_controller, before: str
) -> tuple[subprocess.Popen, queue.Queue[dict], subprocess.Popen]:
    """(node, its events, controller) 1 s into an armed trial with nothing zeroed: the premise of ``before``.

    ``start_node()`` and ``start_controller()`` start the processes. When a host stall zeroed the
    node or ended the controller first, both are killed and started again (:func:`until_premise`).
    """

    def attempt(_: int) -> tuple[subprocess.Popen, queue.Queue[dict], subprocess.Popen] | Broken:
        node = start_node()
        events = event_queue(node)
        wait_event(events, "boot")
        ctrl = start_controller()
        wait_event(events, "armed", timeout_s=20)
        time.sleep(1.0)
        zeroed = [e for e in drain(events) if e["event"] == "outputs_zeroed"]
        if not zeroed and ctrl.poll() is None:
            return node, events, ctrl
        why = zeroed or f"controller exited {ctrl.poll()}"
        for p in (ctrl, node):
            p.kill()
            p.wait(timeout=20)
        return Broken(why)

    return until_premise(attempt, f"a rig armed 1 s with nothing zeroed, before {before},")
