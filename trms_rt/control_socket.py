"""The local control socket of ``trms-rt serve`` and the client of ``trms-rt ctl``.

A Unix stream socket (mode 0660 or 0600: owner and group only). One request per
connection: a line of JSON ``{"cmd": "status" | "trials" | "stop" | "estop" | "rearm", "n": N}``,
answered by one line of JSON. The server thread only parses and queues: the control loop
picks commands up between cycles, so nothing here touches the bus or the plant.

Nothing a client sends can stop another client from being served, above all ``estop``:
one thread multiplexes every connection without blocking (``selectors``); a request line
is at most :data:`MAX_LINE_BYTES` and nested at most :data:`MAX_DEPTH`; a connection that
has not sent its line within ``deadline_s`` is closed; when ``max_clients`` are connected,
the oldest connection is closed to make room for the new one. :class:`InstanceLock` keeps
a second ``serve`` away from a live socket.
"""

from __future__ import annotations

import collections
import enum
import errno
import fcntl
import json
import logging
import os
import selectors
import socket
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from trms_rt.errors import ControlSocketError, TrmsError

log = logging.getLogger("trms_rt.control")

MAX_LINE_BYTES = 1024  # the longest valid request is ~40 bytes
MAX_DEPTH = 1  # requests are flat objects
MAX_REPLY_BYTES = 1 << 20


class Command(enum.Enum):
    """What a client may ask of the service."""

    STATUS = "status"
    TRIALS = "trials"
    STOP = "stop"
    ESTOP = "estop"
    REARM = "rearm"


# keys each command accepts besides "cmd"
_KEYS: dict[Command, frozenset[str]] = {c: frozenset() for c in Command}
_KEYS[Command.TRIALS] = frozenset({"n"})
MAX_TRIALS = 100_000


class ControlRequest(NamedTuple):
    """One validated request: the command and, for ``trials``, how many (1..MAX_TRIALS)."""

    cmd: Command
    n: int = 0


class RequestError(TrmsError, ValueError):
    """A control request that is not valid; the message says what is allowed."""


def _depth(text: str) -> int:
    """Deepest nesting of JSON arrays/objects in ``text`` (strings skipped), without recursion."""
    depth = deepest = 0
    in_str = escaped = False
    for ch in text:
        if in_str:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def parse_request(line: bytes) -> ControlRequest:
    """Validate one request line (pure).

    Raises
    ------
    RequestError
        Too long, not UTF-8, not JSON, nested, not an object, unknown command, unknown key,
        or ``n`` not a whole number in 1..MAX_TRIALS.
    """
    valid = ", ".join(c.value for c in Command)
    if len(line) > MAX_LINE_BYTES:
        raise RequestError(f'request of {len(line)} bytes; at most {MAX_LINE_BYTES}, e.g. {{"cmd": "status"}}')
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise RequestError('request is not UTF-8 text; send one line of JSON, e.g. {"cmd": "status"}') from None
    if _depth(text) > MAX_DEPTH:
        raise RequestError('request is nested; send a flat JSON object, e.g. {"cmd": "trials", "n": 3}')
    try:
        req = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestError(f'request is not JSON ({exc.msg}); e.g. {{"cmd": "status"}}') from None
    if not isinstance(req, dict):
        raise RequestError(f'request is a JSON {type(req).__name__}, not an object; e.g. {{"cmd": "status"}}')
    raw = req.get("cmd")
    try:
        cmd = Command(raw)
    except (ValueError, TypeError):
        raise RequestError(f"unknown command {_short(raw)}; valid: {valid}") from None
    extra = sorted(set(req) - {"cmd"} - _KEYS[cmd])
    if extra:
        allowed = ", ".join(["cmd", *sorted(_KEYS[cmd])])
        raise RequestError(f"{cmd.value}: unknown key(s) {', '.join(_short(k) for k in extra)}; allowed: {allowed}")
    if cmd is Command.TRIALS:
        n = req.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_TRIALS:
            raise RequestError(f"trials: n = {_short(n)}; give a whole number from 1 to {MAX_TRIALS}")
        return ControlRequest(cmd, n)
    return ControlRequest(cmd)


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def service_dir(configured: str, env: str, fallback: str) -> Path:
    """A service directory: the configured path, else systemd's ``$env`` (its first entry), else ``fallback``."""
    if configured:
        return Path(configured)
    return Path(os.environ.get(env, "").split(":")[0] or fallback)


def default_socket_path(configured: str) -> Path:
    """``service.control_socket``, else $RUNTIME_DIRECTORY/control.sock, else /run/trms-rt/control.sock."""
    return Path(configured) if configured else service_dir("", "RUNTIME_DIRECTORY", "/run/trms-rt") / "control.sock"


class InstanceLock:
    """One ``serve`` per control socket: an ``flock`` on ``<socket>.lock``, holding its PID.

    Raises
    ------
    ControlSocketError
        Another process holds the lock (its PID is named), or the lock file cannot be made.
    """

    def __init__(self, socket_path: Path) -> None:
        self.path = Path(str(socket_path) + ".lock")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
        except OSError as exc:
            raise ControlSocketError(
                f"service.control_socket: cannot create the lock {self.path}: "
                f"{exc.strerror}; choose a writable directory"
            ) from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise ControlSocketError(
                    f"another trms-rt serve (pid {holder}) holds {self.path} and its control "
                    f"socket {socket_path}; stop it first (`systemctl stop trms-rt`) or give "
                    f"this one another service.control_socket"
                ) from None
            raise ControlSocketError(f"cannot lock {self.path}: {exc.strerror}") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        """Drop the lock (the file stays: removing it would race a starting successor)."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class _Client:
    __slots__ = ("sock", "inbuf", "outbuf", "deadline", "answered")

    def __init__(self, sock: socket.socket, deadline: float) -> None:
        self.sock = sock
        self.inbuf = b""
        self.outbuf = b""
        self.deadline = deadline
        self.answered = False

    def open(self) -> bool:
        return self.sock.fileno() >= 0


class ControlServer:
    """Accepts control requests on a thread; ``commands`` is drained by the loop.

    Parameters
    ----------
    path : Path
    mode : int
        Permission bits of the socket file (0o660 or 0o600).
    status : callable returning a dict
        Answers ``status`` (called on the server thread; must be cheap and thread-safe).
    refuse : callable(ControlRequest) -> str or None, optional
        Why a valid request cannot be taken now (e.g. trials while faulted).
    max_clients : int
        Connections served at once; a new one beyond this closes the oldest.
    deadline_s : float
        Time a connection has to send its request line and read the answer.
    """

    def __init__(
        self,
        path: Path,
        mode: int,
        status: Callable[[], dict],
        refuse: Callable[[ControlRequest], str | None] | None = None,
        max_clients: int = 256,
        deadline_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        self.status = status
        self.refuse = refuse
        self.max_clients = max_clients
        self.deadline_s = deadline_s
        self.commands: collections.deque[ControlRequest] = collections.deque()
        self.stats: collections.Counter[str] = collections.Counter()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise ControlSocketError(
                    f"service.control_socket: {self.path} exists and is not a socket; remove it or choose another path"
                )
            self.path.unlink()  # a stale socket of a previous run (the instance lock says no one serves it)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        old = os.umask(0o777 & ~mode)  # no window in which the socket is world-accessible
        try:
            self.sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, mode)
        self.sock.listen(128)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}  # insertion order = age
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="control-socket", daemon=True)

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for c in list(self._clients.values()):
            self._drop(c)
        self._sel.close()
        self.sock.close()
        try:
            self.path.unlink()
        except OSError:
            pass

    # ------------------------------------------------------------------ server thread

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                self._once(0.1)
            except Exception:  # the e-stop path must outlive any bug in one connection's handling
                log.exception("control socket: unexpected error; the server goes on")
                self.stats["internal_error"] += 1

    def _once(self, timeout_s: float) -> None:
        for key, events in self._sel.select(timeout_s):
            if key.data is None:
                self._accept()
                continue
            c: _Client = key.data
            if events & selectors.EVENT_READ and not c.answered:
                self._read(c)
            if events & selectors.EVENT_WRITE and c.open():
                self._write(c)
        now = time.monotonic()
        for c in [c for c in self._clients.values() if c.deadline < now]:
            self.stats["deadline"] += 1
            self._drop(c)

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and the like: leave the backlog, and do not spin on it
                log.warning("control socket: accept failed: %s", exc)
                time.sleep(0.05)
                return
            conn.setblocking(False)
            while len(self._clients) >= self.max_clients:
                self.stats["evicted"] += 1
                self._drop(next(iter(self._clients.values())))
            c = _Client(conn, time.monotonic() + self.deadline_s)
            self._clients[conn.fileno()] = c
            self._sel.register(conn, selectors.EVENT_READ, c)

    def _read(self, c: _Client) -> None:
        try:
            chunk = c.sock.recv(4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        if not chunk:  # closed before a whole line: answer what there is, if anything
            if c.inbuf:
                self._answer(c, c.inbuf)
            else:
                self._drop(c)
            return
        c.inbuf += chunk
        if b"\n" in c.inbuf:
            self._answer(c, c.inbuf.split(b"\n", 1)[0])
        elif len(c.inbuf) > MAX_LINE_BYTES:
            self._answer(c, c.inbuf)  # refused for its length

    def _answer(self, c: _Client, line: bytes) -> None:
        c.answered = True
        c.outbuf = (json.dumps(self._handle(line)) + "\n").encode()
        self._write(c)

    def _write(self, c: _Client) -> None:
        try:
            sent = c.sock.send(c.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(c)
            return
        c.outbuf = c.outbuf[sent:]
        if not c.outbuf:
            self._drop(c)
        else:
            self._sel.modify(c.sock, selectors.EVENT_WRITE, c)

    def _drop(self, c: _Client) -> None:
        fd = c.sock.fileno()
        if fd >= 0:
            try:
                self._sel.unregister(c.sock)
            except (KeyError, ValueError):
                pass
            self._clients.pop(fd, None)
        c.sock.close()

    def handle_request(self, line: bytes) -> dict:
        """Answer one request line as ``trms-rt ctl`` gets it (the live view's services use it too)."""
        return self._handle(line)

    def _handle(self, line: bytes) -> dict:
        try:
            req = parse_request(line)
        except RequestError as exc:
            self.stats["refused"] += 1
            return {"ok": False, "error": str(exc)}
        try:
            if req.cmd is Command.STATUS:
                return {"ok": True, "status": self.status()}
            why = self.refuse(req) if self.refuse is not None else None
        except Exception as exc:  # status/refuse are the session's: report, never die
            log.exception("control socket: answering %s failed", req.cmd.value)
            return {"ok": False, "error": f"{req.cmd.value}: the service could not answer ({type(exc).__name__})"}
        if why:
            return {"ok": False, "error": why}
        self.commands.append(req)
        return {"ok": True, "queued": req.cmd.value}


def _read_line(conn: socket.socket, limit: int) -> bytes:
    buf = b""
    while b"\n" not in buf and len(buf) <= limit:
        chunk = conn.recv(65536)
        if not chunk:
            break
        buf += chunk
    if len(buf) > limit:
        raise ValueError(f"answer longer than {limit} bytes")
    return buf.split(b"\n", 1)[0]


def ctl_request(path: Path, request: dict, timeout_s: float = 5.0) -> dict:
    """Send one request to a running ``serve`` and return its answer (a JSON object)."""
    if Path(path).exists() and not stat.S_ISSOCK(Path(path).stat().st_mode):
        raise ControlSocketError(
            f"{path} is not a socket; pass the service's control socket with --socket "
            "(default $RUNTIME_DIRECTORY/control.sock)"
        )
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    try:
        s.connect(str(path))
        s.sendall((json.dumps(request) + "\n").encode())
        reply = json.loads(_read_line(s, MAX_REPLY_BYTES))
        if not isinstance(reply, dict):
            raise ValueError(f"answer is a JSON {type(reply).__name__}, not an object")
        return reply
    except FileNotFoundError:
        raise ControlSocketError(
            f"no control socket at {path}: is `trms-rt serve` running (systemctl status trms-rt)? Or pass --socket PATH"
        ) from None
    except PermissionError:
        raise ControlSocketError(f"{path}: permission denied; join the service's group (e.g. trms-rt)") from None
    except ConnectionRefusedError:
        raise ControlSocketError(
            f"{path}: connection refused: the service that made it is gone (systemctl status trms-rt)"
        ) from None
    except TimeoutError:
        raise ControlSocketError(
            f"{path}: no answer within {timeout_s:g} s; is the service hung? (systemctl status trms-rt)"
        ) from None
    except (OSError, ValueError) as exc:
        raise ControlSocketError(f"{path}: {exc}") from None
    finally:
        s.close()
