"""Where a frame spends its time inside the hub: one row per frame forwarded to one client.

A frame crosses the hub in two threads: the sender's connection thread reads it off its
websocket and puts it on the in-process ``virtual`` bus (python-can stamps it then, wall
clock), and each other client's connection thread takes it off that bus and writes it to its
websocket. A row is ``(frame_id, payload, received_ns, send_start_ns, send_end_ns)``, the
three times on CLOCK_MONOTONIC (shared with the node's and the controller's timing), and
``payload`` the first 8 data bytes as a little-endian integer (the SYNC cycle is its low 16
bits). Rows fill a fixed ring, so recording never allocates on the frame path.
"""

from __future__ import annotations

import threading
import time

import numpy as np

TIMING_ROWS = 1 << 20  # ≈ 29 min at 6 forwarded frames per 10 ms cycle; older rows are overwritten
COLUMNS = ("frame_id", "payload", "received_ns", "send_start_ns", "send_end_ns")


class HubTiming:
    """A ring of :data:`TIMING_ROWS` rows, written by every connection's send thread."""

    def __init__(self, rows: int = TIMING_ROWS) -> None:
        self.rows = np.zeros((rows, len(COLUMNS)), dtype=np.int64)
        self.count = 0
        self._lock = threading.Lock()
        # the virtual bus stamps frames with time.time(); one offset maps that to CLOCK_MONOTONIC
        self._wall_to_mono_ns = time.monotonic_ns() - time.time_ns()

    def record(self, frame_id: int, data: bytes, stamped_wall_s: float, start_ns: int, end_ns: int) -> None:
        """One forwarded frame: its wall-clock bus stamp and the monotonic span of its websocket write."""
        payload = int.from_bytes(bytes(data[:8]), "little", signed=False) & 0x7FFF_FFFF_FFFF_FFFF
        received_ns = int(stamped_wall_s * 1e9) + self._wall_to_mono_ns
        with self._lock:
            row = self.rows[self.count % len(self.rows)]
            row[0], row[1], row[2], row[3], row[4] = frame_id, payload, received_ns, start_ns, end_ns
            self.count += 1

    def in_order(self) -> np.ndarray:
        """The rows held, oldest first, shape ``(n, 5)``."""
        with self._lock:
            n, size = self.count, len(self.rows)
            if n <= size:
                return self.rows[:n].copy()
            k = n % size
            return np.concatenate([self.rows[k:], self.rows[:k]])
