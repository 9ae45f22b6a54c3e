"""FixedRateLoop on a simulated clock: deadlines, re-phasing, statistics, the overrun policy."""

from __future__ import annotations

import pytest

from trms_rt.runtime.loop import FixedRateLoop, OverrunPolicy, RunningStats, SimClock

MS = 1_000_000


def run(loop: FixedRateLoop, clock: SimClock, compute_ms: list[float]) -> list[int]:
    """Run one cycle per compute time; returns each cycle's deadline (ms)."""
    deadlines = []
    for c in compute_ms:
        tick = loop.wait()
        deadlines.append(tick.deadline_ns // MS)
        clock.advance(round(c * MS))
        loop.done()
    return deadlines


def test_deadlines_are_absolute_and_never_drift():
    clock = SimClock(1000 * MS)
    loop = FixedRateLoop(0.01, clock)
    loop.start()
    deadlines = run(loop, clock, [3.7] * 1000)
    assert deadlines == [1000 + 10 * k for k in range(1000)]  # start + k·period, not wake + period
    assert loop.overruns == 0 and loop.cycles == 1000


def test_an_overrun_is_counted_and_the_loop_rephases_instead_of_bursting():
    clock = SimClock(0)
    loop = FixedRateLoop(0.01, clock, OverrunPolicy(limit=100, grace_s=0))
    loop.start()
    deadlines = run(loop, clock, [1, 1, 25, 1, 1])
    # cycle 2 ran from 20 to 45 ms: deadlines 30 and 40 are gone; the next cycle waits for 50
    assert deadlines == [0, 10, 20, 50, 60]
    assert loop.overruns == 1 and loop.skipped_cycles == 2


def test_wake_latency_compute_and_age_statistics():
    clock = SimClock(0)
    loop = FixedRateLoop(0.001, clock)
    loop.start()
    for k in range(200):
        loop.wait()
        clock.advance(50_000 if k % 100 else 20_000)  # wake 50 µs late, mostly
        t_sampled = clock.now_ns()
        clock.advance(20_000)  # bus round trip
        t_meas = clock.now_ns()
        clock.advance(30_000)  # control law
        loop.done(received_ns=t_meas, sampled_ns=t_sampled)
    st = loop.stats()
    assert st["cycles"] == 200 and st["rate_hz"] == pytest.approx(1000)
    assert st["wake_latency_us"]["p50"] == 0.0  # the simulated clock wakes exactly on the deadline
    assert st["cycle_us"]["p50"] == pytest.approx(100.0) and st["cycle_us"]["max"] == pytest.approx(100.0)
    assert st["compute_us"]["p99"] == pytest.approx(30.0)
    assert st["measurement_age_us"]["p99"] == pytest.approx(50.0)


def test_running_stats_window_and_percentiles():
    s = RunningStats(100)
    for x in range(1, 301):
        s.add(float(x))
    summ = s.summary()
    assert summ["n"] == 300 and summ["max_all"] == 300.0
    assert summ["max"] == 300.0 and summ["p50"] == pytest.approx(250.5)  # only the last 100 values
    assert RunningStats(10).summary()["n"] == 0


def test_overrun_policy_stops_after_n_in_a_window_but_not_in_the_grace_period():
    clock = SimClock(0)
    loop = FixedRateLoop(0.01, clock, OverrunPolicy(limit=3, window_s=1.0, grace_s=0.5))
    loop.start()
    run(loop, clock, [15, 15, 15, 15])  # 4 overruns, all within the 0.5 s grace period
    assert loop.overruns == 4 and loop.stop_requested is None
    run(loop, clock, [1] * 60)  # past the grace period
    run(loop, clock, [15, 1, 15])
    assert loop.stop_requested is None  # 2 after the grace period
    run(loop, clock, [15])
    why = loop.stop_requested
    assert why is not None and "3 deadline overruns within 1 s" in why and "loop.overrun_limit" in why


def test_overruns_age_out_of_the_window():
    clock = SimClock(0)
    loop = FixedRateLoop(0.01, clock, OverrunPolicy(limit=3, window_s=0.2, grace_s=0.0))
    loop.start()
    run(loop, clock, [15, 1, 15])
    run(loop, clock, [1] * 30)  # 0.3 s later: both have left the window
    run(loop, clock, [15])
    assert loop.stop_requested is None and loop.overruns_in_window() == 1


def test_compute_cpu_time_counts_what_the_thread_ran_not_what_it_waited():
    """Wall-clock compute includes time the thread did not run; the CPU-time figure does not."""
    import time

    clock = SimClock(0)
    loop = FixedRateLoop(0.01, clock)
    loop.wait()
    cpu0 = time.thread_time_ns()
    t_end = time.perf_counter() + 0.003
    while time.perf_counter() < t_end:  # 3 ms of work
        pass
    clock.advance(3 * MS)
    loop.done(cpu_start_ns=cpu0)
    loop.wait()
    cpu0 = time.thread_time_ns()
    time.sleep(0.003)  # 3 ms not running (what a host's steal looks like to the thread)
    clock.advance(3 * MS)
    loop.done(cpu_start_ns=cpu0)
    busy, idle = loop.compute_cpu_us._buf[:2]
    assert busy >= 2000 and idle < 1000, (busy, idle)
    st = loop.stats()
    assert st["compute_cpu_us"]["n"] == 2 and st["compute_us"]["p50"] == pytest.approx(3000, rel=0.01)
