"""The local control socket of ``trms-rt serve`` and the client of ``trms-rt ctl``.

A Unix stream socket (mode 0660 or 0600: owner and group only). One request per
connection: a line of JSON ``{"cmd": "status" | "trials" | "stop" | "estop", "n": N}``, answered
by one line of JSON. The server thread only parses and queues: the control loop picks
commands up between cycles, so nothing here touches the bus or the plant.
"""

from __future__ import annotations

import collections
import json
import os
import socket
import stat
import threading
from pathlib import Path
from typing import Callable

from trms_rt.errors import ControlSocketError

COMMANDS = ("status", "trials", "stop", "estop", "rearm")


def default_socket_path(configured: str) -> Path:
    """``service.control_socket``, else $RUNTIME_DIRECTORY/control.sock, else /run/trms-rt/control.sock."""
    if configured:
        return Path(configured)
    runtime = os.environ.get("RUNTIME_DIRECTORY", "").split(":")[0]
    return Path(runtime or "/run/trms-rt") / "control.sock"


class ControlServer:
    """Accepts control requests on a thread; ``commands`` is drained by the loop.

    Parameters
    ----------
    path : Path
    mode : int
        Permission bits of the socket file (0o660 or 0o600).
    status : callable returning a dict
        Answers ``status`` (called on the server thread; must be cheap and thread-safe).
    refuse : callable(request) -> str or None, optional
        Why a valid request cannot be taken now (e.g. trials while faulted).
    """

    def __init__(self, path: Path, mode: int, status: Callable[[], dict],
                 refuse: Callable[[dict], str | None] | None = None) -> None:
        self.path = Path(path)
        self.status = status
        self.refuse = refuse
        self.commands: collections.deque[dict] = collections.deque()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise ControlSocketError(f"service.control_socket: {self.path} exists and is not a socket; "
                                         "remove it or choose another path")
            self.path.unlink()  # a stale socket of a previous run
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o777 & ~mode)  # no window in which the socket is world-accessible
        try:
            self.sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        self.sock.listen(4)
        self.sock.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="control-socket", daemon=True)

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.sock.close()
        try:
            self.path.unlink()
        except OSError:
            pass

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            with conn:
                conn.settimeout(1.0)
                try:
                    reply = self._handle(_read_line(conn))
                except (OSError, ValueError) as exc:
                    reply = {"ok": False, "error": str(exc)}
                try:
                    conn.sendall((json.dumps(reply) + "\n").encode())
                except OSError:
                    pass

    def _handle(self, line: bytes) -> dict:
        req = json.loads(line)
        cmd = req.get("cmd") if isinstance(req, dict) else None
        if cmd not in COMMANDS:
            return {"ok": False, "error": f"unknown command {cmd!r}; valid: {', '.join(COMMANDS)}"}
        if cmd == "status":
            return {"ok": True, "status": self.status()}
        if cmd == "trials":
            n = req.get("n")
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                return {"ok": False, "error": f"trials: n = {n!r}; give a whole number >= 1"}
        why = self.refuse(req) if self.refuse is not None else None
        if why:
            return {"ok": False, "error": why}
        self.commands.append(req)
        return {"ok": True, "queued": cmd}


def _read_line(conn: socket.socket, limit: int = 4096) -> bytes:
    buf = b""
    while b"\n" not in buf and len(buf) < limit:
        chunk = conn.recv(1024)
        if not chunk:
            break
        buf += chunk
    return buf.split(b"\n", 1)[0]


def ctl_request(path: Path, request: dict, timeout_s: float = 5.0) -> dict:
    """Send one request to a running ``serve`` and return its answer."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    try:
        s.connect(str(path))
        s.sendall((json.dumps(request) + "\n").encode())
        return json.loads(_read_line(s, 1 << 20))
    except FileNotFoundError:
        raise ControlSocketError(f"no control socket at {path}: is `trms-rt serve` running "
                                 "(systemctl status trms-rt)? Or pass --socket PATH") from None
    except PermissionError:
        raise ControlSocketError(f"{path}: permission denied; join the service's group (e.g. trms-rt)") from None
    except (OSError, ValueError) as exc:
        raise ControlSocketError(f"{path}: {exc}") from None
    finally:
        s.close()
