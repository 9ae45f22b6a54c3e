"""The live publisher works only in a window after each cycle's record, clear of the loop's next wake."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'trms-rt[live]')")

from trms_rt.logs.live import LiveRecorder


def wait_for(cond, timeout_s: float = 2.0) -> bool:
    end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.005)
    return cond()


def test_records_wait_while_a_cycle_window_is_spent_and_flow_when_the_next_opens(monkeypatch):
    import trms_rt.logs.live as live

    monkeypatch.setattr(live, "LOOP_GONE_S", 60.0)  # the loop counts as running throughout
    rec = LiveRecorder(None, "127.0.0.1", 0, window_s=0.004)
    try:
        rec._arrival = time.monotonic() - 0.02  # this cycle's window has passed
        rec.event(0, "held")
        time.sleep(0.05)
        assert rec.published == 0 and len(rec.q) == 1  # nothing touched the GIL late in the cycle
        rec._arrival = time.monotonic()  # the next cycle's record arrives
        assert wait_for(lambda: rec.published == 1)
        monkeypatch.setattr(live, "LOOP_GONE_S", 0.1)
        rec._arrival = time.monotonic() - 1.0  # no cycle for longer than LOOP_GONE_S: no windows any more
        rec.event(0, "free")
        assert wait_for(lambda: rec.published == 2)
    finally:
        rec.stop()


def test_stop_publishes_what_is_queued_even_outside_a_window():
    rec = LiveRecorder(None, "127.0.0.1", 0, window_s=0.004)
    rec._arrival = time.monotonic() - 0.02
    for k in range(5):
        rec.event(k, "queued")
    rec.stop()
    assert rec.published == 5 and not rec.q
