"""The node-check runner on fake buses: no node is NoNode, a failing bus is a BusError, the
voltage guard holds, and the check leaves the node disarmed."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from trms_rt.backends.can_bus import BusError
from trms_rt.backends.nodecheck import MAX_TEST_VOLTAGE_V, NodeChecker, NoNode
from trms_rt.config import Config
from trms_rt.protocol.codec import Arm, Protocol

DBC = Path(__file__).resolve().parents[2] / "config" / "trms.dbc"
PROTO = Protocol.load(DBC, counts_per_rev=4096)


class QuietBus:
    """Takes every frame, answers nothing."""

    def __init__(self, fail_recv: bool = False):
        self.sent: list[can.Message] = []
        self.fail_recv = fail_recv

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def recv(self, timeout=None):
        if self.fail_recv:
            raise can.CanOperationError("Network is down")
        return None


def cfg(wait_s: float = 0.2) -> Config:
    c = Config()
    import dataclasses

    return dataclasses.replace(c, bus=dataclasses.replace(c.bus, node_wait_s=wait_s))


def test_no_node_is_no_node_and_nothing_is_commanded():
    bus = QuietBus()
    with pytest.raises(NoNode, match="bus.node_wait_s"):
        NodeChecker(cfg(), bus, PROTO, 0.5).run()
    assert all(m.arbitration_id != PROTO.frames["CMD"].frame_id for m in bus.sent)  # nothing armed, nothing sent
    assert any(m.arbitration_id == PROTO.frames["HB_CONTROLLER"].frame_id for m in bus.sent)


def test_a_failing_bus_is_a_bus_error_not_a_traceback():
    with pytest.raises(BusError, match="is the interface still up"):
        NodeChecker(cfg(), QuietBus(fail_recv=True), PROTO, 0.5).wait_for_node()


@pytest.mark.parametrize("volts", [0.0, -0.5, MAX_TEST_VOLTAGE_V + 0.01, float("nan")])
def test_the_test_voltage_is_bounded(volts):
    with pytest.raises(ValueError, match="test voltage"):
        NodeChecker(cfg(), QuietBus(), PROTO, volts)


def test_every_command_passes_the_voltage_guard():
    from trms_rt.protocol.conformance import CmdKind, Phase, PlannedCycle

    checker = NodeChecker(cfg(), QuietBus(), PROTO, 0.3)
    with pytest.raises(AssertionError, match="refused to send"):
        checker._command(0, PlannedCycle(Phase.ARMED, CmdKind.VALID, Arm.ARMED, 0.3, 0.31))
