"""``trms-rt hub --timing``: a real hub process times each frame it forwards and writes them at SIGTERM."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_hub, stop

can = pytest.importorskip("can")


@pytest.mark.parametrize("name", ["hub.npy", "hub-timing"])
def test_hub_writes_one_row_per_forwarded_frame(tmp_path, name):
    port = free_port()
    timing = tmp_path / name  # written at exactly this name: numpy.save would append .npy to the second
    hub = start_hub(port, timing=timing)
    channel = f"ws://{LOOPBACK}:{port}/"
    try:
        tx = can.Bus(interface="remote", channel=channel)
        rx = can.Bus(interface="remote", channel=channel)
        try:
            time.sleep(0.2)  # both connections registered on the hub's bus
            sent_ns = []
            for cycle in range(20):
                sent_ns.append(time.monotonic_ns())
                tx.send(can.Message(arbitration_id=0x080, data=cycle.to_bytes(2, "little"), is_extended_id=False))
                assert rx.recv(2.0) is not None
        finally:
            tx.shutdown()
            rx.shutdown()
    finally:
        stop(hub)
    assert hub.returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
    rows = np.load(timing)
    assert rows.shape == (20, 5)
    assert list(rows[:, 0]) == [0x080] * 20
    assert list(rows[:, 1] & 0xFFFF) == list(range(20))
    received, start, end = rows[:, 2], rows[:, 3], rows[:, 4]
    assert np.all(received >= np.array(sent_ns) - 2_000_000)  # stamped after the sender sent it
    assert np.all(start >= received - 2_000_000) and np.all(end >= start)


def test_hub_refuses_a_timing_file_that_exists(tmp_path):
    existing = tmp_path / "hub.npy"
    existing.write_bytes(b"keep")
    r = subprocess.run(
        [sys.executable, "-m", "trms_rt", "hub", "--port", str(free_port()), "--timing", str(existing)],
        capture_output=True,
        text=True,
        env=child_env(),
        timeout=60,
    )
    assert r.returncode == 2
    assert "--timing" in r.stderr and "exists" in r.stderr and "Traceback" not in r.stderr
    assert existing.read_bytes() == b"keep"
