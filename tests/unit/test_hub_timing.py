"""The hub's per-frame timing ring: order, wrap-around, payload and clock mapping."""

from __future__ import annotations

import time

import numpy as np

from trms_rt.emulator.hub_timing import COLUMNS, HubTiming


def test_rows_come_back_oldest_first_after_the_ring_wraps():
    t = HubTiming(rows=4)
    for k in range(6):
        t.record(0x100 + k, bytes([k, 0]), time.time(), 10 * k, 10 * k + 1)
    rows = t.in_order()
    assert rows.shape == (4, len(COLUMNS))
    assert list(rows[:, 0]) == [0x102, 0x103, 0x104, 0x105]
    assert list(rows[:, 3]) == [20, 30, 40, 50]


def test_payload_is_the_first_eight_bytes_little_endian():
    t = HubTiming(rows=8)
    t.record(0x10, (0x1234).to_bytes(2, "little"), time.time(), 0, 0)
    t.record(0x11, bytes(range(1, 9)) + b"\xff", time.time(), 0, 0)
    rows = t.in_order()
    assert rows[0, 1] & 0xFFFF == 0x1234
    assert rows[1, 1] == int.from_bytes(bytes(range(1, 9)), "little")


def test_the_bus_stamp_lands_on_the_monotonic_clock():
    t = HubTiming(rows=2)
    before = time.monotonic_ns()
    t.record(1, b"", time.time(), 0, 0)
    after = time.monotonic_ns()
    received = int(t.in_order()[0, 2])
    assert before - 2_000_000 <= received <= after + 2_000_000  # within the clocks' read-out skew
    assert np.all(HubTiming(rows=3).in_order().shape == (0, 5))
