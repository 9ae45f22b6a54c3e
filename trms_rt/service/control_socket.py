"""The local control socket of ``trms-rt serve`` and the client of ``trms-rt ctl``.

A Unix stream socket (mode 0660 or 0600: owner and group only). One request per
connection: a line of JSON ``{"cmd": "status" | "trials" | "stop" | "estop" | "rearm", "n": N}``,
answered by one line of JSON. The server thread only parses and queues: the control loop
picks commands up between cycles, so nothing here touches the bus or the plant.

Nothing a client sends can stop another client from being served, above all ``estop``:
one thread multiplexes every connection without blocking (``selectors``); a request line
is at most :data:`MAX_LINE_BYTES` and nested at most :data:`MAX_DEPTH`; a connection that
has not sent its line within ``deadline_s`` is closed; a new connection is read at once (an
estop line that is already there is queued before anything else is accepted); when
``max_clients`` are connected, what has arrived is served first and then the oldest connection
that has sent nothing is closed, so a client that churns or holds connections evicts its own.
:func:`ctl_request` sends an idempotent request again within its deadline when a busy server
refused or dropped it. :class:`InstanceLock` keeps a second ``serve`` away from a live socket.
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
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from trms_rt.errors import ControlSocketError, DuplicateKeyError, TrmsError, reject_duplicate_keys

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 1024  # the longest valid request is ~40 bytes
MAX_DEPTH = 1  # requests are flat objects
MAX_REPLY_BYTES = 1 << 20
MAX_CLIENTS = 256  # connections at once; the unit's LimitNOFILE stays far above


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
        req = json.loads(text, object_pairs_hook=reject_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise RequestError(f'request is not JSON ({exc.msg}); e.g. {{"cmd": "status"}}') from None
    except DuplicateKeyError as exc:  # {"cmd":"estop","cmd":"trials"}: json keeps the last one silently
        raise RequestError(str(exc)) from None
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


_PATH_CHECK_S = 1.0  # how often the server checks that its socket file is still its own


def _remove_stale_socket(path: Path) -> None:
    """Remove a socket file nobody serves; refuse a non-socket and a socket a live server answers on.

    The instance lock alone is a file anyone can delete: a second ``serve`` then took a new lock and
    unlinked the running one's socket. A connect tells a live socket from a stale one whatever the
    lock file says.
    """
    if not (path.exists() or path.is_symlink()):
        return
    if not stat.S_ISSOCK(path.lstat().st_mode):
        raise ControlSocketError(
            f"service.control_socket: {path} exists and is not a socket; remove it or choose another path"
        )
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_NONBLOCK)
    try:
        probe.connect(str(path))
        live = True
    except BlockingIOError:  # its backlog is full: very much alive
        live = True
    except OSError:  # ECONNREFUSED: nobody listens (a previous run's file)
        live = False
    finally:
        probe.close()
    if live:
        raise ControlSocketError(
            f"another trms-rt serve answers on {path} (its lock file {path}.lock was removed?); "
            "stop it first (`systemctl stop trms-rt`) or give this one another service.control_socket"
        )
    path.unlink()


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
        max_clients: int = MAX_CLIENTS,
        deadline_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        self.status = status
        self.refuse = refuse
        self.max_clients = max_clients
        self.deadline_s = deadline_s
        self.commands: collections.deque[ControlRequest] = collections.deque()
        self.stats: collections.Counter[str] = collections.Counter()
        self.mode = mode
        self.path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_socket(self.path)
        self.sock = self._bind()
        self._bound_inode = self.path.lstat().st_ino
        self._next_check = time.monotonic() + _PATH_CHECK_S
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}  # insertion order = age
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="control-socket", daemon=True)

    def _bind(self) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
        old = os.umask(0o777 & ~self.mode)  # no window in which the socket is world-accessible
        try:
            sock.bind(str(self.path))
        except OSError:
            sock.close()
            raise
        finally:
            os.umask(old)
        os.chmod(self.path, self.mode)
        sock.listen(128)
        return sock

    def _keep_path(self) -> None:
        """Bind again if our socket file was removed (``rm``, a tmpfiles clean-up): ``ctl estop`` must find us.

        A file someone else put at the path is left alone and said once; a new bind only goes where
        nothing is.
        """
        try:
            ino = self.path.lstat().st_ino
        except FileNotFoundError:
            ino = None
        except OSError:
            return
        if ino == self._bound_inode:
            return
        if ino is not None:
            if self.stats["path_taken"] == 0:
                log.warning("control socket: %s is no longer ours (replaced); ctl cannot reach this service", self.path)
            self.stats["path_taken"] += 1
            return
        try:
            fresh = self._bind()
        except OSError as exc:
            log.warning("control socket: %s was removed and cannot be made again: %s", self.path, exc)
            return
        self._sel.unregister(self.sock)
        self.sock.close()
        self.sock = fresh
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self._bound_inode = self.path.lstat().st_ino
        self.stats["rebound"] += 1
        log.warning("control socket: %s was removed; listening there again", self.path)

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
            if self.path.lstat().st_ino == self._bound_inode:  # never another instance's socket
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
        if now >= self._next_check:
            self._next_check = now + _PATH_CHECK_S
            self._keep_path()

    def _accept(self) -> None:
        for _ in range(64):  # a burst at a time: the connections already here get their turn between bursts
            try:
                conn, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and the like: free a descriptor, and do not spin on the backlog
                self.stats["accept_failed"] += 1
                if self.stats["accept_failed"] in (1, 10, 100) or self.stats["accept_failed"] % 1000 == 0:
                    log.warning("control socket: accept failed (%d times): %s", self.stats["accept_failed"], exc)
                if self._clients:
                    self._evict()
                time.sleep(0.01)
                return
            conn.setblocking(False)
            if len(self._clients) >= self.max_clients:
                self._make_room()
            c = _Client(conn, time.monotonic() + self.deadline_s)
            self._clients[conn.fileno()] = c
            self._sel.register(conn, selectors.EVENT_READ, c)
            self._read(c)  # ctl sends its line right after connecting: an estop is taken before the next accept

    def _make_room(self) -> None:
        """At the cap: serve what has arrived (and drop the closed), then evict an idle connection if still full."""
        for c in list(self._clients.values()):
            if c.open() and not c.answered:
                self._read(c)
        while len(self._clients) >= self.max_clients:
            self._evict()

    def _evict(self) -> None:
        """Close the oldest connection that has sent nothing (a request being sent or answered is kept)."""
        victim = next((c for c in self._clients.values() if not c.inbuf and not c.answered), None)
        self.stats["evicted"] += 1
        self._drop(victim if victim is not None else next(iter(self._clients.values())))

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


# answers that are safe to ask for twice: a request lost to a busy server is sent again within the deadline
_IDEMPOTENT = frozenset({"status", "stop", "estop"})


class _NoAnswer(OSError):
    """The server closed the connection before answering (it evicted it, or was at its descriptor limit)."""


def ctl_request(path: Path, request: dict, timeout_s: float = 5.0) -> dict:
    """Send one request to a running ``serve`` and return its answer (a JSON object).

    A server busy with other clients may refuse a connection (``EAGAIN``: its backlog is full) or
    close it unanswered; the request is then sent again until ``timeout_s`` is spent, a ``trials``
    or ``rearm`` only while it cannot have been delivered.
    """
    if Path(path).exists() and not stat.S_ISSOCK(Path(path).stat().st_mode):
        raise ControlSocketError(
            f"{path} is not a socket; pass the service's control socket with --socket "
            "(default $RUNTIME_DIRECTORY/control.sock)"
        )
    end = time.monotonic() + timeout_s
    resend = request.get("cmd") in _IDEMPOTENT
    tries = 0
    while True:
        tries += 1
        try:
            return _ctl_once(path, request, max(0.05, end - time.monotonic()))
        except (BlockingIOError, _NoAnswer, ConnectionResetError, BrokenPipeError) as exc:
            delivered = not isinstance(exc, BlockingIOError)
            if time.monotonic() >= end or (delivered and not resend):
                raise ControlSocketError(
                    f"{path}: the service did not take the request after {tries} tries in {timeout_s:g} s "
                    f"({exc.strerror or exc}); it is busy with other clients: try again"
                ) from None
            time.sleep(min(0.005 * tries, 0.05))


def _ctl_once(path: Path, request: dict, timeout_s: float) -> dict:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    # a blocking connect waits in the kernel's queue for room in a full backlog, woken in turn as
    # the server accepts (SO_SNDTIMEO bounds it); with a Python timeout the socket is non-blocking
    # and a full backlog is an EAGAIN to poll again, a race a client in a tight loop always wins
    whole = int(timeout_s)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, struct.pack("ll", whole, int((timeout_s - whole) * 1e6)))
    try:
        s.connect(str(path))
        s.settimeout(timeout_s)
        s.sendall((json.dumps(request) + "\n").encode())
        line = _read_line(s, MAX_REPLY_BYTES)
        if not line:
            raise _NoAnswer(0, "closed without an answer")
        reply = json.loads(line)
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
    except (BlockingIOError, _NoAnswer, ConnectionResetError, BrokenPipeError):
        raise
    except (OSError, ValueError) as exc:
        raise ControlSocketError(f"{path}: {exc}") from None
    finally:
        s.close()
