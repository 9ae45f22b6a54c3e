"""Any frame a bus can carry is classified without raising, and only the node's own frames are decoded."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from trms_rt.backends.can_bus import CanBackend
from trms_rt.protocol.codec import Arm, NodeState, Protocol, frame_rejection, node_conformance
from trms_rt.protocol.e2e import E2EState, E2EStatus, E2EWindow, e2e_check, e2e_window

PROTO = Protocol.load(Path(__file__).resolve().parents[2] / "config" / "trms.dbc", 4096)
IDS = sorted(PROTO.by_id)


def receiver() -> CanBackend:
    """The backend's classifier alone (no bus, no node): what `read` applies to every message."""
    b = object.__new__(CanBackend)
    b.proto, b._stats, b._fault = PROTO, Counter(), None
    return b


messages = st.builds(
    lambda aid, data, ext, rtr, err, fd: can.Message(
        arbitration_id=aid,
        data=None if rtr else data,
        is_extended_id=ext,
        is_remote_frame=rtr,
        is_error_frame=err,
        is_fd=fd,
        dlc=len(data) if rtr else None,
        check=False,
    ),
    st.sampled_from(IDS) | st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=64),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
)


@settings(max_examples=2000, deadline=None)
@given(messages)
def test_only_classic_standard_frames_of_the_node_are_decoded(msg):
    b = receiver()
    d = b._receive(msg)
    if d is not None:
        assert frame_rejection(msg) is None and not msg.is_extended_id and not msg.is_remote_frame
        assert d.name in ("MEAS_ANGLES", "MEAS_ROTOR", "HB_IONODE", "EMU_RESET_ACK")
        assert len(msg.data) == PROTO.frames[d.name].length
    elif (
        frame_rejection(msg) is None
        and msg.arbitration_id in PROTO.by_id
        and len(msg.data) == PROTO.by_id[msg.arbitration_id].length
    ):
        assert b._fault and "another sender" in b._fault  # a controller's frame from someone else


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=16))
def test_decode_never_raises(frame_id, data):
    d = PROTO.decode(frame_id, data)
    assert d is None or (d.name in PROTO.frames and isinstance(d.crc_ok, bool))


@settings(max_examples=2000, deadline=None)
@given(st.integers(-1, 15), st.integers(0, 255), st.booleans(), st.integers(0, 14))
def test_e2e_check_uses_only_valid_frames(last, counter, crc_ok, max_lost):
    state, status, lost = e2e_check(E2EState(last), counter & 0x0F, crc_ok, max_lost)
    assert isinstance(status, E2EStatus)
    if status.usable:
        assert crc_ok and 0 <= lost <= max_lost
    if not crc_ok:
        assert status is E2EStatus.WRONG_CRC and state.last_counter == last


@settings(max_examples=500, deadline=None)
@given(st.lists(st.booleans(), max_size=200), st.integers(1, 64), st.data())
def test_e2e_window_is_invalid_exactly_when_too_many_errors(usable, size, data):
    max_errors = data.draw(st.integers(0, size - 1))
    min_ok = data.draw(st.integers(1, size))
    w = E2EWindow()
    hist: list[bool] = []
    for u in usable:
        before = w.state
        w = e2e_window(w, u, size, max_errors, min_ok)
        if hist or u:
            hist.append(u)
        recent = hist[-size:]
        errors = sum(not x for x in recent)
        if recent and errors > max_errors:
            assert w.state == "invalid"
        if w.state == "valid":
            assert errors <= max_errors
            if before != "valid":  # entering valid (from init or invalid) needs min_ok usable cycles
                assert sum(recent) >= min_ok


@settings(max_examples=1000, deadline=None)
@given(st.integers(0, 15), st.integers(0, 15), st.sampled_from([Arm.ARMED, Arm.DISARMED, Arm.ESTOP, None]))
def test_a_node_that_does_not_follow_its_command_is_named(state, flags, commanded):
    why = node_conformance(state, flags, commanded)
    if commanded is Arm.ARMED and (state != NodeState.ARMED or flags & 3):
        assert why is not None
    if commanded in (Arm.DISARMED, Arm.ESTOP) and state == NodeState.ARMED:
        assert why is not None and "another sender of CMD" in why
    if state == NodeState.FAULT:
        assert why is not None
    if commanded is None and state != NodeState.FAULT:
        assert why is None  # a transition: either state is right
