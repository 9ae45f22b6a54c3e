"""Diagnostics through :mod:`logging`, one handler on the command's stderr.

People read the same lines as before (``%(message)s``); under systemd, where stderr is the journal
(``JOURNAL_STREAM`` is set), each line starts with its syslog priority (``<3>`` error, ``<4>``
warning, ``<6>`` info, ``<7>`` debug), which journald turns into the entry's level
(``journalctl -p warning -u trms-rt``).
"""

from __future__ import annotations

import logging
import os
from typing import TextIO

_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}


class JournalFormatter(logging.Formatter):
    """``<priority>message`` per line: journald's level prefix (sd-daemon(3))."""

    def format(self, record: logging.LogRecord) -> str:
        prio = _PRIORITY.get(record.levelno, 6 if record.levelno < logging.WARNING else 3)
        return "\n".join(f"<{prio}>{line}" for line in super().format(record).splitlines())


def configure_logging(err: TextIO) -> logging.Handler:
    """Send ``trms_rt`` loggers to ``err`` (INFO and up; DEBUG with TRMS_RT_DEBUG=1); returns the handler."""
    root = logging.getLogger("trms_rt")
    for h in list(root.handlers):
        if getattr(h, "_trms_rt", False):  # main() called again in one process (tests): one handler only
            root.removeHandler(h)
    handler = logging.StreamHandler(err)
    handler._trms_rt = True  # type: ignore[attr-defined]
    handler.setFormatter(
        JournalFormatter("%(message)s") if os.environ.get("JOURNAL_STREAM") else logging.Formatter("%(message)s")
    )
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if os.environ.get("TRMS_RT_DEBUG") else logging.INFO)
    return handler
