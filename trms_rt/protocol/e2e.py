"""End-to-end protection: AUTOSAR E2E Profile 1 (P01), data-ID mode BOTH; pure.

Every protected frame carries in byte 0 the P01 CRC — CRC-8 SAE J1850 (polynomial 0x1D) over
the 16-bit data ID (low byte, then high byte) and the payload bytes 1..n-1, start value 0x00,
no final XOR, as the profile specifies — and in the low nibble of byte 1 the alive counter,
0..14 (15 is never sent), incremented by one per frame and wrapping 14 → 0. The CRC is
computed and checked by the ``autosar-e2e`` package (C core, ``e2e.p01``), a kept
implementation of the standard; a node set up for P01 with these data IDs accepts these
frames. A receiver classifies each frame against the last valid one (the P01 check's states).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect

COUNTER_MODULO = 15  # P01: the alive counter runs 0..14


def next_counter(counter: int) -> int:
    """The alive counter after ``counter`` (14 wraps to 0)."""
    return (counter + 1) % COUNTER_MODULO


def protect(data: bytearray, data_id: int) -> None:
    """Write the P01 CRC into ``data[0]`` (the counter in byte 1 is left as it is)."""
    counter = data[1] & 0x0F
    if counter == 15:  # the library's increment would wrap it; only test frames carry 15
        e2e_p01_protect(data, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
        return
    # The library's defaults are mode BOTH and "increment the counter first"; its keyword parsing
    # costs 0.7 µs a call, three times the CRC. So the counter is stepped back one and the library
    # steps it forward again: the same bytes as the keyword call (checked in tests/unit/test_e2e.py).
    data[1] = (data[1] & 0xF0) | ((counter - 1) % COUNTER_MODULO)
    e2e_p01_protect(data, data_id)


def crc_ok(data: bytes | bytearray, data_id: int) -> bool:
    """Whether ``data[0]`` is the P01 CRC of the frame for ``data_id`` (the counter is judged by :func:`e2e_check`).

    The library's own check also fails a frame whose counter is 15; comparing CRCs keeps that
    apart, so such a frame is classified as a bad sequence, not as corruption.
    """
    if len(data) >= 2 and data[1] & 0x0F != 15:
        return bool(e2e_p01_check(bytearray(data), data_id))  # it wants a writable buffer; it does not write
    ref = bytearray(data)
    e2e_p01_protect(ref, data_id, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=False)
    return ref[0] == data[0]


class E2EStatus(enum.Enum):
    """Classification of one received frame (AUTOSAR E2E P1 names)."""

    INITIAL = "initial"  # first valid frame: data usable
    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"  # valid, but 1..max_lost frames were lost before it
    REPEATED = "repeated"  # same counter again: stale, not used
    WRONG_SEQUENCE = "wrong_sequence"  # counter jumped too far or backwards: not used
    WRONG_CRC = "wrong_crc"  # corrupted or wrong data ID: dropped
    NO_NEW_DATA = "no_new_data"  # nothing arrived in time

    @property
    def usable(self) -> bool:
        """Whether the frame's data may reach the control law."""
        return self in (E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST)


class E2EState(NamedTuple):
    """Receiver memory of one frame kind."""

    last_counter: int = -1  # -1: nothing valid received yet


def e2e_check(state: E2EState, counter: int, crc_ok: bool, max_lost: int) -> tuple[E2EState, E2EStatus, int]:
    """Classify one received frame.

    Returns
    -------
    (state, status, lost)
        ``lost`` is the number of frames missing before this one (for OK_SOME_LOST).
    """
    if not crc_ok:
        return state, E2EStatus.WRONG_CRC, 0
    if not 0 <= counter < COUNTER_MODULO:  # 15 is never sent by a P01 sender: not a valid frame
        return state, E2EStatus.WRONG_SEQUENCE, 0
    if state.last_counter < 0:
        return E2EState(counter), E2EStatus.INITIAL, 0
    delta = (counter - state.last_counter) % COUNTER_MODULO
    if delta == 0:
        return state, E2EStatus.REPEATED, 0
    if delta == 1:
        return E2EState(counter), E2EStatus.OK, 0
    if delta <= 1 + max_lost:
        return E2EState(counter), E2EStatus.OK_SOME_LOST, delta - 1
    # resynchronise on the new counter, but do not use this frame (AUTOSAR P1 behaviour)
    return E2EState(counter), E2EStatus.WRONG_SEQUENCE, 0


class WindowState(enum.StrEnum):
    """State of one frame kind's E2E window (AUTOSAR E2E_SM: NODATA → INIT → VALID ⇄ INVALID)."""

    NODATA = "nodata"
    INIT = "init"
    VALID = "valid"
    INVALID = "invalid"


class E2EWindow(NamedTuple):
    """State machine of one frame kind over a sliding window of cycles (AUTOSAR E2E_SM style).

    ``history`` holds one bit per cycle, newest in bit 0: 1 = no usable frame of this kind
    in that cycle (lost, corrupted, repeated, stale, too old, out of range).
    """

    state: WindowState = WindowState.NODATA
    history: int = 0
    cycles: int = 0  # cycles seen, at most the window size


def e2e_window(w: E2EWindow, usable: bool, size: int, max_errors: int, min_ok: int) -> E2EWindow:
    """One cycle's result into the window; the new state.

    Parameters
    ----------
    usable : bool
        Whether a usable frame of this kind arrived in this cycle.
    size : int
        Window length in cycles.
    max_errors : int
        More errors than this in the window → ``invalid``.
    min_ok : int
        Usable cycles in the window needed to leave ``init`` (and ``invalid``) for ``valid``.
    """
    if w.state is WindowState.NODATA and not usable:
        return w
    mask = (1 << size) - 1
    history = ((w.history << 1) | (0 if usable else 1)) & mask
    cycles = min(size, w.cycles + 1)
    errors = history.bit_count()
    ok = cycles - errors
    if errors > max_errors:
        state = WindowState.INVALID
    elif ok >= min_ok:
        state = WindowState.VALID
    else:
        state = WindowState.INIT if w.state in (WindowState.NODATA, WindowState.INIT) else w.state
    return E2EWindow(state, history, cycles)
