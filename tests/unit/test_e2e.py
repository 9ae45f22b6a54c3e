"""E2E protection: CRC-8 SAE J1850 and alive-counter classification."""

import pytest

from trms_rt.protocol.e2e import E2EState, E2EStatus, E2EWindow, crc8_j1850, e2e_check, e2e_window, frame_crc


def test_crc8_j1850_check_value():
    assert crc8_j1850(b"123456789") == 0x4B  # the standard check value of CRC-8/SAE-J1850
    assert crc8_j1850(b"") == 0x00


def test_frame_crc_covers_data_id_and_payload():
    payload = bytes([0, 1, 2, 3, 4, 5, 6, 7])
    a = frame_crc(0x1100, payload)
    assert a == crc8_j1850(bytes([0x00, 0x11]) + payload[1:])
    assert frame_crc(0x1101, payload) != a  # wrong data ID is detected
    assert frame_crc(0x1100, payload[:3] + b"\x09" + payload[4:]) != a
    assert frame_crc(0x1100, b"\xff" + payload[1:]) == a  # byte 0 holds the CRC itself


@pytest.mark.parametrize("last,counter,status,lost", [
    (5, 6, E2EStatus.OK, 0), (15, 0, E2EStatus.OK, 0), (5, 5, E2EStatus.REPEATED, 0),
    (5, 7, E2EStatus.OK_SOME_LOST, 1), (5, 8, E2EStatus.OK_SOME_LOST, 2), (5, 9, E2EStatus.WRONG_SEQUENCE, 0),
    (5, 4, E2EStatus.WRONG_SEQUENCE, 0)])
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
