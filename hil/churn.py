"""A hostile local client: opens connections to a Unix socket in a loop and drops them, for SECONDS.

It holds up to 40 at a time and drops the oldest, so the server sees a storm of new connections
(the client that denied `ctl estop` 9 times in 10 when the server's cap evicted the oldest one).

    python hil/churn.py SOCKET SECONDS
"""

from __future__ import annotations

import socket
import sys
import time


def churn(path: str, seconds: float, hold: int = 40) -> int:
    """Connect and drop until ``seconds`` have passed; returns how many connections were made."""
    end = time.monotonic() + seconds
    held: list[socket.socket] = []
    made = 0
    while time.monotonic() < end:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(path)
        except OSError:  # the backlog is full, or the server is gone: try again
            s.close()
            continue
        made += 1
        held.append(s)
        if len(held) > hold:
            held.pop(0).close()
    return made


if __name__ == "__main__":
    churn(sys.argv[1], float(sys.argv[2]))
