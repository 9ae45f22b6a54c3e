"""End-to-end protection, AUTOSAR E2E profile 1 style; pure.

Every protected frame carries in byte 0 a CRC-8 SAE J1850 (polynomial 0x1D, initial
value 0xFF, final XOR 0xFF) computed over the 16-bit data ID (low byte first) and the
payload bytes 1..n-1, and a 4-bit alive counter (0..15, wrapping) in the low nibble of
byte 1. A receiver classifies each frame against the last valid one.
"""

from __future__ import annotations

import enum
from typing import NamedTuple


def _table() -> tuple[int, ...]:
    out = []
    for b in range(256):
        crc = b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return tuple(out)


_CRC_TABLE = _table()


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (check value of b"123456789" is 0x4B)."""
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(data_id: int, payload: bytes | bytearray) -> int:
    """CRC of a protected frame: over the data ID (low, high byte) and payload[1:]."""
    crc = 0xFF
    for b in (data_id & 0xFF, (data_id >> 8) & 0xFF):
        crc = _CRC_TABLE[crc ^ b]
    for b in memoryview(payload)[1:]:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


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
    if state.last_counter < 0:
        return E2EState(counter), E2EStatus.INITIAL, 0
    delta = (counter - state.last_counter) % 16
    if delta == 0:
        return state, E2EStatus.REPEATED, 0
    if delta == 1:
        return E2EState(counter), E2EStatus.OK, 0
    if delta <= 1 + max_lost:
        return E2EState(counter), E2EStatus.OK_SOME_LOST, delta - 1
    # resynchronise on the new counter, but do not use this frame (AUTOSAR P1 behaviour)
    return E2EState(counter), E2EStatus.WRONG_SEQUENCE, 0


class E2EWindow(NamedTuple):
    """State machine of one frame kind over a sliding window of cycles (AUTOSAR E2E_SM style).

    ``history`` holds one bit per cycle, newest in bit 0: 1 = no usable frame of this kind
    in that cycle (lost, corrupted, repeated, stale, too old, out of range).
    """

    state: str = "nodata"  # nodata → init → valid ⇄ invalid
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
    if w.state == "nodata" and not usable:
        return w
    mask = (1 << size) - 1
    history = ((w.history << 1) | (0 if usable else 1)) & mask
    cycles = min(size, w.cycles + 1)
    errors = history.bit_count()
    ok = cycles - errors
    if errors > max_errors:
        state = "invalid"
    elif ok >= min_ok:
        state = "valid"
    else:
        state = "init" if w.state in ("nodata", "init") else w.state
    return E2EWindow(state, history, cycles)
