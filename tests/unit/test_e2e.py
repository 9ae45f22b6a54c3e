"""E2E protection: AUTOSAR E2E Profile 1 (checked against the profile's definition) and classification."""

import pytest
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_protect
from hypothesis import given, settings
from hypothesis import strategies as st

from trms_rt.protocol.e2e import (
    COUNTER_MODULO,
    E2EState,
    E2EStatus,
    E2EWindow,
    crc_ok,
    e2e_check,
    e2e_window,
    next_counter,
    protect,
)


def reference_p01_crc(data_id: int, payload: bytes) -> int:
    """P01's CRC written from the profile's text: CRC-8 SAE J1850 (poly 0x1D) with start value 0x00 and no
    final XOR (the profile XORs the library CRC's 0xFF in and out) over id low, id high, payload[1:]."""
    crc = 0x00
    for b in bytes([data_id & 0xFF, data_id >> 8]) + payload[1:]:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def test_crc8_sae_j1850_check_value_of_the_reference():
    # CRC-8/SAE-J1850 (init 0xFF, xorout 0xFF) of "123456789" is 0x4B; P01 differs only in init/xorout
    crc = 0xFF
    for b in b"123456789":
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    assert crc ^ 0xFF == 0x4B


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_protect_is_p01_as_the_profile_defines_it(data_id, payload):
    data = bytearray(payload)
    protect(data, data_id)
    assert data[0] == reference_p01_crc(data_id, bytes(payload))
    assert data[1:] == bytearray(payload[1:])  # the counter is the caller's
    assert crc_ok(data, data_id)


def test_frame_crc_covers_data_id_and_payload():
    payload = bytearray([0, 1, 2, 3, 4, 5, 6, 7])
    protect(payload, 0x1100)
    assert crc_ok(payload, 0x1100)
    assert not crc_ok(payload, 0x1101)  # wrong data ID is detected
    bad = bytearray(payload)
    bad[3] ^= 0x08
    assert not crc_ok(bad, 0x1100)


def test_counter_runs_0_to_14():
    assert [next_counter(c) for c in (0, 13, 14)] == [1, 14, 0] and COUNTER_MODULO == 15
    s, st_, _ = e2e_check(E2EState(14), 15, True, 2)
    assert st_ is E2EStatus.WRONG_SEQUENCE and s.last_counter == 14  # 15 is never sent: not a valid frame


@pytest.mark.parametrize(
    "last,counter,status,lost",
    [
        (5, 6, E2EStatus.OK, 0),
        (14, 0, E2EStatus.OK, 0),
        (13, 1, E2EStatus.OK_SOME_LOST, 2),
        (5, 5, E2EStatus.REPEATED, 0),
        (5, 7, E2EStatus.OK_SOME_LOST, 1),
        (5, 8, E2EStatus.OK_SOME_LOST, 2),
        (5, 9, E2EStatus.WRONG_SEQUENCE, 0),
        (5, 4, E2EStatus.WRONG_SEQUENCE, 0),
    ],
)
def test_counter_classification(last, counter, status, lost):
    state, got, n = e2e_check(E2EState(last), counter, True, max_lost=2)
    assert (got, n) == (status, lost)
    assert got.usable == (status in (E2EStatus.OK, E2EStatus.OK_SOME_LOST))
    assert state.last_counter == (last if status is E2EStatus.REPEATED else counter)


def test_bad_crc_keeps_state_and_first_frame_is_initial():
    s, st, _ = e2e_check(E2EState(3), 4, False, 2)
    assert st is E2EStatus.WRONG_CRC and s.last_counter == 3 and not st.usable
    s, st, _ = e2e_check(E2EState(), 9, True, 2)
    assert st is E2EStatus.INITIAL and st.usable and s.last_counter == 9


def feed(results, size=10, max_errors=3, min_ok=1):
    w = E2EWindow()
    states = []
    for usable in results:
        w = e2e_window(w, usable, size, max_errors, min_ok)
        states.append(w.state)
    return states


def test_window_waits_for_data_then_needs_min_ok_usable_cycles():
    assert feed([False, False]) == ["nodata", "nodata"]  # nothing heard yet is not an error window
    assert feed([True, True, True], min_ok=3) == ["init", "init", "valid"]
    assert feed([True, False, True, True], min_ok=3) == ["init", "init", "init", "valid"]


def test_window_goes_invalid_on_intermittent_loss_that_is_never_three_in_a_row():
    # every third cycle lost: the hold rule (3 in a row) never fires, the window does
    states = feed([True] * 5 + [i % 3 != 0 for i in range(30)], size=10, max_errors=3)
    first_invalid = states.index("invalid")
    assert states[:first_invalid].count("invalid") == 0 and first_invalid == 5 + 9  # the 4th loss in 10 cycles
    assert "valid" in states[:5]


def test_window_recovers_when_the_errors_leave_it():
    states = feed([True] * 3 + [False] * 4 + [True] * 10, size=10, max_errors=3)
    assert states[6] == "invalid"
    # the 4 losses (cycles 3-6) stay in the 10-cycle window until cycle 12; one leaves at 13
    assert states[12] == "invalid" and states[13:] == ["valid"] * 4


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8), st.integers(0, 255))
def test_protect_and_check_agree_with_the_librarys_explicit_call(data_id, payload, crc):
    # protect steps the counter back and lets the library step it forward (its fast default call);
    # the bytes must be those of the explicit "mode BOTH, no increment" call, counter 15 included
    ours, ref = bytearray(payload), bytearray(payload)
    protect(ours, data_id)
    e2e_p01_protect(ref, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
    assert ours == ref
    frame = bytearray([crc, *payload[1:]])
    assert crc_ok(frame, data_id) == (crc == ref[0])
    assert frame == bytearray([crc, *payload[1:]])  # the check does not write into the frame
