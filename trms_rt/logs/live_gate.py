"""The gate in front of the live view's WebSocket server: who may connect, and how many at once.

foxglove-sdk's server takes a handshake from any ``Origin`` and any ``Host``, so any web page the
lab PC's browser opens could drive the rig through it (``Host: evil.example.com`` after a DNS
rebinding, or a page on another site). The SDK has no hook for the handshake, so the gate stands
before it: it listens on the live view's address, reads each connection's HTTP upgrade request
(at most :data:`MAX_HEADER_BYTES`, within ``handshake_timeout_s``) and

* answers **403** to a ``Host`` that is not an IP literal, ``localhost``, this machine's name or an
  allowed origin's host (a rebinding attacker's name is none of these), and to an ``Origin`` that a
  browser sends from a page not in ``allowed_origins`` (programs that send no Origin are let in:
  a browser always sends one on a WebSocket handshake);
* answers **503** beyond ``max_clients`` connections, so the process keeps file descriptors for
  the control socket, the bus and the log whatever connects;
* relays the bytes of an accepted connection both ways to the SDK's server, which listens on a
  random address of 127/8 and a random port that no page can guess.

One thread multiplexes every connection (``selectors``) with bounded buffers: a slow reader
stops the relay's reads from the server, so the SDK's own per-client queue drops its oldest
messages, as it does without the gate. Failures to accept (``EMFILE``) pause the listener
briefly instead of ending it.
"""

from __future__ import annotations

import enum
import errno
import ipaddress
import logging
import selectors
import socket
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

# Foxglove's web app and pages served from this machine (any port)
DEFAULT_ALLOWED_ORIGINS = ("https://app.foxglove.dev", "http://localhost", "http://127.0.0.1", "http://[::1]")
MAX_HEADER_BYTES = 8192
HANDSHAKE_TIMEOUT_S = 5.0
MAX_CLIENTS = 64
RELAY_BUFFER_BYTES = 1 << 20  # per direction and connection; beyond it the source is not read
_CHUNK = 65536
_ACCEPT_PAUSE_S = 0.1


class _State(enum.Enum):
    HANDSHAKE = "handshake"
    RELAY = "relay"
    CLOSING = "closing"  # an answer is being flushed, then the connection closes


@dataclass(eq=False)
class _Conn:
    client: socket.socket
    deadline: float
    state: _State = _State.HANDSHAKE
    server: socket.socket | None = None
    head: bytearray = field(default_factory=bytearray)
    to_server: bytearray = field(default_factory=bytearray)
    to_client: bytearray = field(default_factory=bytearray)
    client_eof: bool = False
    server_eof: bool = False


@dataclass(frozen=True)
class Verdict:
    """Whether a handshake may pass: ``status`` 0 to pass, else the HTTP status and the reason."""

    status: int
    reason: str = ""


def authority_host(authority: str) -> str | None:
    """The host of ``host[:port]`` or ``scheme://host[:port]``, lower case and unbracketed; None if malformed."""
    text = authority.strip()
    netloc = urlsplit(text).netloc if "://" in text else text
    try:
        host = urlsplit("//" + netloc).hostname
    except ValueError:
        return None
    return host.lower() if host else None


def _is_ip_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _split_origin(origin: str) -> tuple[str, str, int | None] | None:
    """(scheme, host, port or None) of an origin such as ``http://localhost:8080``; None if malformed."""
    try:
        parts = urlsplit(origin.strip().lower())
        port = parts.port
    except ValueError:
        return None
    if not parts.scheme or not parts.hostname or parts.path not in ("", "/") or parts.query or parts.username:
        return None
    return parts.scheme, parts.hostname, port


def origin_allowed(origin: str, allowed: Iterable[str]) -> bool:
    """Whether a browser's ``Origin`` matches an allowed one (same scheme and host; an entry without a port: any port)."""
    got = _split_origin(origin)
    if got is None:
        return False  # "null" (a file:// page, a sandboxed frame) and anything malformed
    for entry in allowed:
        want = _split_origin(entry)
        if want is not None and want[:2] == got[:2] and (want[2] is None or want[2] == got[2]):
            return True
    return False


def machine_names() -> frozenset[str]:
    """The names this machine answers to besides IP literals: localhost, its host name and FQDN."""
    names = {"localhost", "localhost.localdomain"}
    for name in (socket.gethostname(), socket.getfqdn()):
        if name:
            names.add(name.lower())
    return frozenset(names)


def judge_handshake(head: bytes, allowed_origins: Iterable[str], names: frozenset[str]) -> Verdict:
    """Judge one HTTP upgrade request's ``Host`` and ``Origin`` (pure).

    Parameters
    ----------
    head : bytes
        The request line and headers, up to the blank line.
    allowed_origins : iterable of str
        Origins whose pages may connect (see :func:`origin_allowed`).
    names : frozenset of str
        Host names (lower case) that are this machine's; IP literals always pass.
    """
    allowed_origins = tuple(allowed_origins)
    try:
        lines = head.decode("latin-1").split("\r\n")
    except UnicodeDecodeError:  # latin-1 decodes every byte; kept for the type checker's sake
        return Verdict(400, "the request is not HTTP")
    headers: dict[str, list[str]] = {}
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if sep:
            headers.setdefault(name.strip().lower(), []).append(value.strip())
    hosts, origins = headers.get("host", []), headers.get("origin", [])
    if len(hosts) != 1 or len(origins) > 1:
        return Verdict(400, "give exactly one Host header and at most one Origin header")
    host = authority_host(hosts[0])
    origin_hosts = {o[1] for o in map(_split_origin, allowed_origins) if o is not None}
    if host is None or not (_is_ip_literal(host) or host in names or host in origin_hosts):
        return Verdict(403, f"Host {hosts[0][:80]!r} is not this machine (DNS rebinding is refused)")
    if origins and not origin_allowed(origins[0], allowed_origins):
        return Verdict(
            403,
            f"pages from Origin {origins[0][:80]!r} may not use the live view; allowed: "
            f"{', '.join(allowed_origins) or 'none'} (add one with --live-origin)",
        )
    return Verdict(0)


def _http_answer(status: int, reason: str) -> bytes:
    title = {400: "Bad Request", 403: "Forbidden", 431: "Request Header Fields Too Large", 503: "Service Unavailable"}
    body = (reason + "\n").encode()
    return (
        f"HTTP/1.1 {status} {title.get(status, 'Error')}\r\nContent-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\nConnection: close\r\n\r\n"
    ).encode() + body


class LiveGate:
    """Listen on ``(host, port)`` and relay admitted connections to ``backend``.

    Parameters
    ----------
    host, port : str, int
        The live view's public address (port 0: any free one, see :attr:`port`).
    backend : (str, int)
        The SDK server's private address.
    allowed_origins : iterable of str
        Browser origins let in (default: Foxglove's app and local pages).
    max_clients : int
        Connections at once; a new one beyond is answered 503.
    handshake_timeout_s : float
        Time a connection has to send its whole upgrade request.
    """

    def __init__(
        self,
        host: str,
        port: int,
        backend: tuple[str, int],
        allowed_origins: Iterable[str] = DEFAULT_ALLOWED_ORIGINS,
        max_clients: int = MAX_CLIENTS,
        handshake_timeout_s: float = HANDSHAKE_TIMEOUT_S,
    ) -> None:
        self.backend = backend
        self.allowed_origins = tuple(allowed_origins)
        self.max_clients = max_clients
        self.handshake_timeout_s = handshake_timeout_s
        self.names = machine_names()
        self.refused: dict[int, int] = {}  # HTTP status -> how many
        self.accept_failures = 0
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.listen(128)
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self._listening = True
        self._resume_at = 0.0
        self._conns: set[_Conn] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="trms-live-gate", daemon=True)
        self._thread.start()

    @property
    def connections(self) -> int:
        """Connections open now (handshaking or relayed)."""
        return len(self._conns)

    def close(self) -> None:
        """Stop listening and close every connection."""
        self._stop.set()
        self._thread.join(2.0)
        for c in list(self._conns):
            self._close(c)
        self._sel.close()
        self.sock.close()

    # ------------------------------------------------------------------ the thread

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                self._once(0.1)
            except Exception:  # one connection's bug must not end the live view (and its estop service)
                log.exception("live gate: unexpected error; the gate goes on")

    def _once(self, timeout_s: float) -> None:
        if not self._listening and time.monotonic() >= self._resume_at:
            self._sel.register(self.sock, selectors.EVENT_READ, None)
            self._listening = True
        for key, events in self._sel.select(timeout_s):
            if key.data is None:
                self._accept()
                continue
            conn, side = key.data
            if conn not in self._conns:
                continue  # closed earlier in this round
            if events & selectors.EVENT_READ:
                self._read(conn, side)
            if conn in self._conns and events & selectors.EVENT_WRITE:
                self._write(conn, side)
        now = time.monotonic()
        for c in [c for c in self._conns if c.state is not _State.RELAY and c.deadline < now]:
            self._close(c)

    def _accept(self) -> None:
        for _ in range(64):  # a burst at a time: relays get their turn between bursts
            try:
                sock, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._accept_failed(exc)
                return
            sock.setblocking(False)
            conn = _Conn(sock, time.monotonic() + self.handshake_timeout_s)
            self._conns.add(conn)
            self._sel.register(sock, selectors.EVENT_READ, (conn, "client"))
            if len(self._conns) > self.max_clients:
                self._refuse(conn, 503, f"the live view serves at most {self.max_clients} connections; try later")

    def _accept_failed(self, exc: OSError) -> None:
        """Out of file descriptors (or another accept error): pause the listener, never end it."""
        self.accept_failures += 1
        if self.accept_failures in (1, 10, 100) or self.accept_failures % 1000 == 0:
            log.warning("live gate: accept failed (%d times so far): %s", self.accept_failures, exc)
        if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
            handshaking = [c for c in self._conns if c.state is _State.HANDSHAKE]
            if handshaking:  # free a descriptor from a connection that has not asked for anything yet
                self._close(min(handshaking, key=lambda c: c.deadline))
        self._sel.unregister(self.sock)
        self._listening = False
        self._resume_at = time.monotonic() + _ACCEPT_PAUSE_S

    def _read(self, conn: _Conn, side: str) -> None:
        sock = conn.client if side == "client" else conn.server
        assert sock is not None
        try:
            data = sock.recv(_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(conn)
            return
        if side == "client" and conn.state is _State.HANDSHAKE:
            self._handshake_bytes(conn, data)
        elif side == "client":
            if not data:
                conn.client_eof = True
            conn.to_server += data
        else:
            if not data:
                conn.server_eof = True
            conn.to_client += data
        if conn in self._conns:
            self._update(conn)

    def _handshake_bytes(self, conn: _Conn, data: bytes) -> None:
        if not data:
            self._close(conn)
            return
        conn.head += data
        end = conn.head.find(b"\r\n\r\n")
        if end < 0:
            if len(conn.head) > MAX_HEADER_BYTES:
                self._refuse(conn, 431, f"the upgrade request is over {MAX_HEADER_BYTES} bytes")
            return
        verdict = judge_handshake(bytes(conn.head[:end]), self.allowed_origins, self.names)
        if verdict.status:
            self._refuse(conn, verdict.status, verdict.reason)
            return
        try:
            server = socket.create_connection(self.backend, timeout=1.0)
        except OSError as exc:
            self._refuse(conn, 503, f"the live view's server is not answering ({exc.strerror or exc})")
            return
        server.setblocking(False)
        conn.server, conn.state = server, _State.RELAY
        conn.to_server += conn.head
        conn.head = bytearray()
        self._sel.register(server, selectors.EVENT_READ, (conn, "server"))

    def _refuse(self, conn: _Conn, status: int, reason: str) -> None:
        self.refused[status] = self.refused.get(status, 0) + 1
        if sum(self.refused.values()) in (1, 10, 100) or sum(self.refused.values()) % 1000 == 0:
            log.warning("live gate: refused a connection (%d): %s", status, reason[:200])
        conn.state = _State.CLOSING
        conn.head = bytearray()
        conn.to_client = bytearray(_http_answer(status, reason))
        conn.deadline = time.monotonic() + 1.0
        self._update(conn)

    def _write(self, conn: _Conn, side: str) -> None:
        sock, buf = (conn.client, conn.to_client) if side == "client" else (conn.server, conn.to_server)
        if sock is None or not buf:
            return
        try:
            sent = sock.send(buf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(conn)
            return
        del buf[:sent]
        self._update(conn)

    def _update(self, conn: _Conn) -> None:
        """Set what each side waits for; close a connection whose work is done."""
        if conn.state is _State.CLOSING:
            if not conn.to_client:
                self._close(conn)
                return
            self._sel.modify(conn.client, selectors.EVENT_WRITE, (conn, "client"))
            return
        if conn.state is _State.HANDSHAKE:
            return
        if (conn.client_eof and not conn.to_server) or (conn.server_eof and not conn.to_client):
            self._close(conn)
            return
        assert conn.server is not None
        client_events = (
            0 if conn.client_eof or len(conn.to_server) >= RELAY_BUFFER_BYTES else selectors.EVENT_READ
        ) | (selectors.EVENT_WRITE if conn.to_client else 0)
        server_events = (
            0 if conn.server_eof or len(conn.to_client) >= RELAY_BUFFER_BYTES else selectors.EVENT_READ
        ) | (selectors.EVENT_WRITE if conn.to_server else 0)
        self._set(conn.client, client_events, (conn, "client"))
        self._set(conn.server, server_events, (conn, "server"))

    def _set(self, sock: socket.socket, events: int, data: tuple[_Conn, str]) -> None:
        registered = True
        try:
            self._sel.get_key(sock)
        except KeyError:
            registered = False
        if events and registered:
            self._sel.modify(sock, events, data)
        elif events:
            self._sel.register(sock, events, data)
        elif registered:
            self._sel.unregister(sock)

    def _close(self, conn: _Conn) -> None:
        self._conns.discard(conn)
        for sock in (conn.client, conn.server):
            if sock is None:
                continue
            try:
                self._sel.unregister(sock)
            except (KeyError, ValueError):
                pass
            sock.close()
