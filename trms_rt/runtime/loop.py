"""Fixed-rate cycle timing: absolute deadlines, wake/compute statistics, the overrun policy.

Cycle k starts at ``start + k·period`` (never ``last wake + period``, so no drift
accumulates). A cycle that ends after the next deadline is an overrun: it is counted and
the loop re-phases to the next deadline still ahead instead of bursting through the missed
ones. The clock is injected: :class:`WallClock` for real time, :class:`SimClock` for
lockstep and offline runs and for tests.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Clock(Protocol):
    """Monotonic time in ns and a way to wait for an absolute deadline."""

    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...


class WallClock:
    """CLOCK_MONOTONIC; sleeps with clock_nanosleep (``time.sleep``), then spins the last ``spin_us``.

    The spin turns the kernel's wake-up latency (tens to hundreds of µs on a VM) into a
    little CPU time: with 200 µs at 100 Hz the loop burns 2 % of a core.
    """

    def __init__(self, spin_us: float = 0.0) -> None:
        self.spin_ns = round(spin_us * 1000)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        left = deadline_ns - self.spin_ns - time.monotonic_ns()
        if left > 0:
            time.sleep(left * 1e-9)
        if self.spin_ns:
            now = time.monotonic_ns
            while now() < deadline_ns:
                pass


class SimClock:
    """Simulated time: sleeping jumps to the deadline; :meth:`advance` models compute time."""

    def __init__(self, start_ns: int = 0) -> None:
        self.t_ns = start_ns

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until(self, deadline_ns: int) -> None:
        self.t_ns = max(self.t_ns, deadline_ns)

    def advance(self, dt_ns: int) -> None:
        self.t_ns += dt_ns


class RunningStats:
    """p50/p99/max over the last ``window`` values (a ring buffer), plus the all-time max."""

    def __init__(self, window: int) -> None:
        self._buf = np.zeros(window)
        self._n = 0
        self.max_all = 0.0

    def add(self, x: float) -> None:
        self._buf[self._n % len(self._buf)] = x
        self._n += 1
        if x > self.max_all:
            self.max_all = x

    @property
    def count(self) -> int:
        return self._n

    def summary(self) -> dict[str, float]:
        """``{"p50", "p99", "max", "max_all", "n"}`` of the window (zeros before the first value).

        Safe from another thread (``ctl status``): the window is copied in one step while the GIL is
        held, and the percentiles are computed on that private copy, never on the buffer the
        control thread is writing.
        """
        n = self._n
        vals = self._buf.copy()[: min(n, len(self._buf))]
        if not len(vals):
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "max_all": 0.0, "n": 0}
        p50, p99 = np.percentile(vals, (50, 99))
        return {"p50": float(p50), "p99": float(p99), "max": float(vals.max()), "max_all": self.max_all, "n": n}


@dataclass(frozen=True)
class OverrunPolicy:
    """Stop safely after ``limit`` overruns within ``window_s``, ignoring the first ``grace_s``."""

    limit: int = 5
    window_s: float = 1.0
    grace_s: float = 1.0


@dataclass(frozen=True)
class Tick:
    """The start of one cycle."""

    cycle: int  # k: deadline = start + k·period
    deadline_ns: int
    wake_ns: int

    @property
    def wake_latency_ns(self) -> int:
        return self.wake_ns - self.deadline_ns


class FixedRateLoop:
    """Deadlines, timing statistics and the overrun policy of one control loop.

    Use ``tick = loop.wait()`` at the top of a cycle and ``loop.done(...)`` after the
    command is written.

    Parameters
    ----------
    period_s : float
        Cycle period, s (0.01 = 100 Hz).
    clock : Clock
    policy : OverrunPolicy
    stats_window : int
        Cycles kept for the p50/p99 statistics (default: 60 s worth).
    """

    def __init__(
        self, period_s: float, clock: Clock, policy: OverrunPolicy = OverrunPolicy(), stats_window: int | None = None
    ) -> None:
        self.period_ns = round(period_s * 1e9)
        self.clock = clock
        self.policy = policy
        window = stats_window or max(100, round(60.0 / period_s))
        self.wake_latency_us = RunningStats(window)
        self.compute_us = RunningStats(window)  # measurement complete → command sent
        # the same span in this thread's CPU time: what the software costs, whatever the host steals
        self.compute_cpu_us = RunningStats(window)
        self.cycle_us = RunningStats(window)  # wake → command sent (includes the bus round trip)
        self.measurement_age_us = RunningStats(window)
        self.overruns = 0
        self.skipped_cycles = 0
        self.cycles = 0
        self._recent: collections.deque[int] = collections.deque()
        self._start_ns: int | None = None
        self._k = 0
        self._tick: Tick | None = None

    def start(self, start_ns: int | None = None) -> None:
        """(Re)start the deadlines: cycle 0 is due now (or at ``start_ns``); the grace period begins."""
        self._start_ns = self.clock.now_ns() if start_ns is None else start_ns
        self._k = 0
        self._recent.clear()

    @property
    def next_deadline_ns(self) -> int:
        assert self._start_ns is not None, "start() first"
        return self._start_ns + self._k * self.period_ns

    def wait(self) -> Tick:
        """Sleep until the next deadline and return the cycle's tick."""
        if self._start_ns is None:
            self.start()
        deadline = self.next_deadline_ns
        self.clock.sleep_until(deadline)
        wake = self.clock.now_ns()
        self._tick = Tick(self._k, deadline, wake)
        self.wake_latency_us.add((wake - deadline) / 1000.0)
        return self._tick

    def done(
        self, received_ns: int | None = None, sampled_ns: int | None = None, cpu_start_ns: int | None = None
    ) -> bool:
        """End the cycle (command written); returns True if it overran its period.

        Parameters
        ----------
        received_ns : int, optional
            Clock time the cycle's measurement was complete: compute time is measured from
            there to now (control law, encode, send). Without it, from the wake-up.
        sampled_ns : int, optional
            Clock time the measurement was sampled (the SYNC): measurement age = now − that.
        cpu_start_ns : int, optional
            ``time.thread_time_ns()`` when the compute began: its CPU time is counted beside the wall
            time (the difference is time the thread did not run: steal, preemption).
        """
        tick = self._tick
        assert tick is not None, "wait() first"
        end = self.clock.now_ns()
        self.cycle_us.add((end - tick.wake_ns) / 1000.0)
        self.compute_us.add((end - (received_ns or tick.wake_ns)) / 1000.0)
        if cpu_start_ns is not None:
            self.compute_cpu_us.add((time.thread_time_ns() - cpu_start_ns) / 1000.0)
        if sampled_ns:
            self.measurement_age_us.add((end - sampled_ns) / 1000.0)
        self.cycles += 1
        next_k = self._k + 1
        assert self._start_ns is not None, "wait() first"
        overrun = end > self._start_ns + next_k * self.period_ns
        if overrun:
            self.overruns += 1
            self._recent.append(end)
            # re-phase: the next deadline still ahead, not a burst through the missed ones
            ahead = (end - self._start_ns) // self.period_ns + 1
            self.skipped_cycles += ahead - next_k
            next_k = ahead
        self._k = next_k
        return overrun

    @property
    def stop_requested(self) -> str | None:
        """Why the overrun policy asks for a safe stop, or None."""
        if not self._recent or self._start_ns is None:
            return None
        self._prune()
        grace_end = self._start_ns + round(self.policy.grace_s * 1e9)
        late = [t for t in self._recent if t >= grace_end]
        if len(late) >= self.policy.limit:
            return (
                f"{len(late)} deadline overruns within {self.policy.window_s:g} s "
                f"(loop.overrun_limit {self.policy.limit}): CPU cannot hold {1e9 / self.period_ns:g} Hz"
            )
        return None

    def overruns_in_window(self) -> int:
        """Overruns within the policy window (what the watchdog looks at)."""
        self._prune()
        return len(self._recent)

    def _prune(self) -> None:
        """Forget overruns older than the policy window."""
        horizon = self.clock.now_ns() - round(self.policy.window_s * 1e9)
        while self._recent and self._recent[0] < horizon:
            self._recent.popleft()

    def stats(self) -> dict:
        """Timing statistics for the log and ``status`` (µs)."""
        return {
            "rate_hz": 1e9 / self.period_ns,
            "cycles": self.cycles,
            "overruns": self.overruns,
            "skipped_cycles": self.skipped_cycles,
            "wake_latency_us": self.wake_latency_us.summary(),
            "compute_us": self.compute_us.summary(),
            "compute_cpu_us": self.compute_cpu_us.summary(),
            "cycle_us": self.cycle_us.summary(),
            "measurement_age_us": self.measurement_age_us.summary(),
        }
