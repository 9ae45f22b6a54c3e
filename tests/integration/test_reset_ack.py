"""EMU_RESET is acknowledged: the controller starts a trial once the emulated rig is reset, and
a node that never acknowledges (a real node) costs one wait and one warning, not one per trial."""

from __future__ import annotations

import dataclasses
import logging
import threading
import uuid
from pathlib import Path

import can
import pytest

from trms_rt.backends.emulated import can_node_backend
from trms_rt.emulator.node import IoNode
from trms_rt.protocol.codec import Protocol

DBC = str(Path(__file__).resolve().parents[2] / "config" / "trms.dbc")


@pytest.fixture
def node_on_virtual_bus(make_config):
    """(config, start(acknowledge)) for an emulated node on a private virtual bus, on a thread."""
    cfg = make_config(
        {
            "bus": {
                "interface": "virtual",
                "channel": f"ack-{uuid.uuid4().hex}",
                "reset_ack_timeout_s": 0.3,
                "dbc_file": DBC,
            }
        }
    )
    nodes = []

    def start(acknowledge: bool):
        proto = Protocol.for_config(cfg)
        node_proto = proto
        if not acknowledge:  # a node configured from a DBC without the frame
            node_proto = Protocol(
                {k: v for k, v in proto.frames.items() if k != "EMU_RESET_ACK"}, proto.node_timeout_cycles, proto.source
            )
        bus = can.Bus(interface="virtual", channel=cfg.bus.channel)
        node = IoNode(cfg, bus, node_proto, events=open("/dev/null", "w"))
        t = threading.Thread(target=node.run, daemon=True)
        t.start()
        nodes.append((node, t, bus))
        return node

    yield cfg, start
    for node, t, bus in nodes:
        node.running = False
        t.join(5)
        bus.shutdown()


def test_begin_trial_waits_for_the_acknowledgement(node_on_virtual_bus):
    cfg, start = node_on_virtual_bus
    start(acknowledge=True)
    backend = can_node_backend(cfg)
    try:
        for trial in (1, 2, 3):
            backend.begin_trial(cfg.trial.initial_angles_rad, trial)
            assert backend.trial_reset.ack_s is not None and backend.trial_reset.ack_s < cfg.bus.reset_ack_timeout_s
            s = backend.read(0)  # the first SYNC after the acknowledgement measures the reset pose
            assert s.fresh and abs(s.measurement.pitch - cfg.trial.initial_angles_rad[1]) < 0.01
        assert backend.stats["reset_not_acknowledged"] == 0
    finally:
        backend.close()


def test_a_node_that_never_acknowledges_is_waited_for_once(node_on_virtual_bus, caplog):
    cfg, start = node_on_virtual_bus
    start(acknowledge=False)
    backend = can_node_backend(cfg)
    try:
        with caplog.at_level(logging.WARNING, logger="trms_rt"):
            for trial in (1, 2, 3):
                backend.begin_trial(cfg.trial.initial_angles_rad, trial)
        assert backend.stats["reset_not_acknowledged"] == 1
        warnings = [r for r in caplog.records if "did not acknowledge EMU_RESET" in r.getMessage()]
        assert len(warnings) == 1 and "bus.reset_ack_timeout_s" in warnings[0].getMessage()
        assert backend.fault is None
    finally:
        backend.close()


def test_a_dbc_without_the_frame_is_accepted_and_nothing_is_awaited(make_config, tmp_path):
    text = Path(DBC).read_text()
    start = text.index("BO_ 2024 EMU_RESET_ACK")
    stripped = text[:start] + text[text.index("\n\n", start) + 2 :]
    stripped = "\n".join(line for line in stripped.splitlines() if " 2024 " not in line)
    dbc = tmp_path / "old.dbc"
    dbc.write_text(stripped)
    cfg = make_config({"bus": {"dbc_file": DBC}})
    proto = Protocol.for_config(dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, dbc_file=str(dbc))))
    assert "EMU_RESET_ACK" not in proto.frames and "EMU_RESET" in proto.frames
