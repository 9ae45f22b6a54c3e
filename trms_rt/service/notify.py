"""systemd notify protocol (sd_notify): READY, STATUS, WATCHDOG, STOPPING over NOTIFY_SOCKET.

No libsystemd needed: one datagram per notification to the socket systemd passes in
``NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract namespace). Without it every call
is a no-op, so the same code runs in a terminal.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends sd_notify datagrams; knows the watchdog interval systemd asked for.

    Parameters
    ----------
    environ : mapping, optional
        Where NOTIFY_SOCKET, WATCHDOG_USEC and WATCHDOG_PID are read (default os.environ).
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + addr[1:] if addr.startswith("@") else addr
        self.sock: socket.socket | None = None
        if self.address:
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        raw = env.get("WATCHDOG_USEC", "0") or "0"
        usec = int(raw) if raw.isdigit() and len(raw) < 19 else 0
        if usec == 0 and raw != "0":  # sd_watchdog_enabled() refuses such a value too: no watchdog
            log.warning("WATCHDOG_USEC=%r is not a whole number of µs: running without the systemd watchdog", raw[:40])
        pid = env.get("WATCHDOG_PID")
        self.watchdog_usec = usec if (pid is None or pid == str(os.getpid())) else 0
        self.sent = 0
        self.failed = 0

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    @property
    def watchdog_period_ns(self) -> int:
        """How often to ping: half the watchdog timeout (sd_watchdog_enabled advice); 0 = no watchdog."""
        return self.watchdog_usec * 500

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines, e.g. ``notify(READY=1, STATUS="idle")``; False if it could not."""
        if self.sock is None:
            return False
        msg = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            self.sock.sendto(msg, self.address)
        except OSError:
            self.failed += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
