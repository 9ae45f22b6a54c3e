"""A reboot of the I/O node is two heartbeats that agree, never one frame that passes the 8-bit CRC."""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import can
import pytest

from trms_rt.backends.can_bus import CanBackend
from trms_rt.backends.emulated import can_node_backend
from trms_rt.emulator.node import IoNode
from trms_rt.protocol.codec import Nmt, Protocol

DBC = str(Path(__file__).resolve().parents[2] / "config" / "trms.dbc")


@pytest.fixture
def backend(make_config):
    cfg = make_config({"bus": {"interface": "virtual", "channel": f"boot-{uuid.uuid4().hex}", "dbc_file": DBC}})
    bus = can.Bus(interface="virtual", channel=cfg.bus.channel)
    node = IoNode(cfg, bus, Protocol.for_config(cfg), events=open("/dev/null", "w"))
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    b = can_node_backend(cfg)
    yield b
    b.close()
    node.running = False
    t.join(5)
    bus.shutdown()


def _heartbeat(b: CanBackend, boot: int, counter: int):
    frame = b.proto.frames["HB_IONODE"]
    return b.proto.decode(
        frame.frame_id, b.proto.encode("HB_IONODE", {"State": int(Nmt.OPERATIONAL), "BootCount": boot}, counter)
    )


def test_one_heartbeat_with_another_boot_count_is_no_reboot(backend):
    """An idle serve faulted "I/O node rebooted (0 → 1)" on one frame while the node's heartbeats said 0."""
    assert backend.node_boot_count == 0
    backend._handle_heartbeat(_heartbeat(backend, 1, 7))  # one frame: corrupt, forged or misread
    assert backend.fault is None and backend.node_boot_count == 0
    backend._handle_heartbeat(_heartbeat(backend, 1, 9))  # not the next counter: not the same node talking
    assert backend.fault is None
    assert backend.stats["node_boot_count_unconfirmed"] == 2


def test_two_consecutive_heartbeats_with_a_new_boot_count_are_a_reboot(backend):
    backend._handle_heartbeat(_heartbeat(backend, 1, 0))  # a rebooted node restarts its counter
    backend._handle_heartbeat(_heartbeat(backend, 1, 1))
    assert "I/O node rebooted (boot count 0 → 1)" in (backend.fault or "")
    assert backend.node_boot_count == 1
