"""A witness for stalls of the whole machine, inside the test process.

A shared VM can stop all of its CPUs for tens of milliseconds (steal time). In the middle of a
real-time HIL test that breaks a 30 ms deadline, and no process of the test is at fault. This
thread sleeps 1 ms at a time and notes each wake that came late by more than
:data:`RECORD_MS`. A real-time test that fails while the witness saw a gap of :data:`STALL_MS`
(or of its ``stall_ms`` marker) is rerun (see ``tests/hil/conftest.py``). A test that fails
without one fails.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Generator
from pathlib import Path

import pytest

SLOW = float(os.environ.get("TRMS_RT_SLOW", "1") or 1)  # > 1 under emulation: the witness scales too
# a late wake this long (twice CPython's default GIL switch interval, the most another thread of
# the test process holds the witness for) is the machine's; shorter ones end runs (docs/realtime.md)
STALL_MS = 10.0 * SLOW
STALL_RERUNS = 2  # reruns of a test that failed while the machine stalled; then it fails
PERIOD_S = 0.001 * SLOW
RECORD_MS = 2.0 * SLOW  # the shortest late wake noted: a test's ``stall_ms`` marker may ask for stalls this short


class HostStalled(AssertionError):
    """A HIL assertion failed while the machine was seen stalled; the original is its cause."""


class StallWitness:
    """Background thread recording (monotonic time, late ms) of every wake later than ``RECORD_MS``."""

    def __init__(self) -> None:
        self.stalls: list[tuple[float, float]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._watch, name="stall-witness", daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        try:  # above the test's own processes where allowed, so that it is not their victim
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
        except (OSError, AttributeError):
            pass
        while True:
            t0 = time.monotonic()
            time.sleep(PERIOD_S)
            late_ms = (time.monotonic() - t0 - PERIOD_S) * 1e3
            if late_ms > RECORD_MS:
                with self._lock:
                    self.stalls.append((t0, late_ms))
                    del self.stalls[:-1000]  # bounded: only recent ones are asked for

    def worst_since(self, t: float) -> float:
        """The longest stall (ms) that ended after monotonic time ``t``; 0 if none.

        By its end: the witness may have gone to sleep just before ``t`` (while the test's
        thread held the interpreter to fork a process) and woken only after the stall.
        """
        with self._lock:
            return max((ms for start, ms in self.stalls if start + ms / 1e3 >= t), default=0.0)


class StallReruns:
    """The pytest plugin of this rule for the tests under ``root``; register it from a conftest's ``pytest_configure``.

    Each test there may be rerun (at most STALL_RERUNS times, by pytest-rerunfailures), but only as
    :class:`HostStalled`: a failure while the witness saw a stall is turned into one. A stall is
    STALL_MS long, or what the test's ``@pytest.mark.stall_ms(MS)`` says (× TRMS_RT_SLOW, at least
    RECORD_MS): a test whose subject is a budget shorter than the node's 30 ms timeout (an 8 ms
    answer) is broken by shorter stalls.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.witness = StallWitness()

    def _ours(self, item) -> bool:
        return Path(item.path).is_relative_to(self.root)

    def pytest_collection_modifyitems(self, items: list) -> None:
        for item in items:
            if self._ours(item):
                item.add_marker(pytest.mark.flaky(reruns=STALL_RERUNS, only_rerun=["HostStalled"]))

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_call(self, item) -> Generator[None, object, None]:
        start = time.monotonic()
        outcome = yield
        if not self._ours(item):
            return
        exc = outcome.exception  # type: ignore[attr-defined]
        worst_ms = self.witness.worst_since(start)
        marker = item.get_closest_marker("stall_ms")
        stall_ms = max(RECORD_MS, float(marker.args[0]) * SLOW) if marker else STALL_MS
        if exc is not None and not isinstance(exc, HostStalled) and worst_ms >= stall_ms:
            stalled = HostStalled(
                f"the machine stalled for {worst_ms:.0f} ms during this real-time test (a wake of the test "
                f"process that late; no process of the test causes that alone): {type(exc).__name__}: "
                f"{str(exc)[:300]}"
            )
            stalled.__cause__ = exc
            outcome.force_exception(stalled)  # type: ignore[attr-defined]
