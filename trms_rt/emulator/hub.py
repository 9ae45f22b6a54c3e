"""A python-can bus shared by processes over loopback: python-can-remote's server on 127.0.0.1.

Every client connection gets a ``virtual`` bus inside this process on one channel, and
virtual buses of one process see each other's frames: a multi-process CAN bus without
kernel vcan. It binds 127.0.0.1 only (never 0.0.0.0) and sends no multicast.

    python -m trms_rt.emulator.hub [--port 54701]
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import sys
import time
from pathlib import Path

from trms_rt.emulator.hub_timing import HubTiming
from trms_rt.logs.live_gate import authority_host

LOOPBACK = "127.0.0.1"


_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
log = logging.getLogger(__name__)


def loopback_authority(value: str) -> bool:
    """Whether a Host header (``host[:port]``) or an Origin (``scheme://host[:port]``) is loopback."""
    return authority_host(value) in _LOOPBACK_HOSTS


def _quiet_error(request, client_address) -> None:
    """A client that breaks the websocket protocol ends its own connection: one log line, no traceback."""
    exc = sys.exc_info()[1]
    log.warning("hub: dropped client %s: %s: %s", client_address, type(exc).__name__, str(exc)[:120])


def _handler_class(timing: HubTiming | None = None):
    from can_remote.server import ClientRequestHandler, RemoteServerProtocol, get_accept_key
    from can_remote.websocket import WebSocket

    class TimedProtocol(RemoteServerProtocol):
        """python-can-remote's server side of one connection, timing each frame it forwards."""

        def send_msg(self, msg) -> None:
            start = time.monotonic_ns()
            super().send_msg(msg)
            if timing is not None:
                timing.record(msg.arbitration_id, msg.data, msg.timestamp, start, time.monotonic_ns())

    class HubRequestHandler(ClientRequestHandler):
        """The hub's websocket endpoint only: no files, and no browser page from another origin.

        python-can-remote's own handler serves its package directory over HTTP (with path
        traversal) and accepts a websocket from any Origin, so any web page open on the lab PC
        could put frames on the bus. Here a request is refused unless it is a websocket upgrade
        of ``/`` whose Host and (if a browser sent one) Origin are loopback.
        """

        def do_GET(self) -> None:
            if self.headers.get("Upgrade", "").lower() != "websocket" or self.path != "/":
                self.send_error(404, "this hub serves only its websocket endpoint at /")
                return
            origin = self.headers.get("Origin")
            if not loopback_authority(self.headers.get("Host", "")) or (
                origin is not None and not loopback_authority(origin)
            ):
                self.send_error(403, "only loopback clients may use this hub")
                return
            if not self.headers.get("Sec-WebSocket-Key"):
                self.send_error(400, "missing Sec-WebSocket-Key")
                return
            self.start_websocket()

        def start_websocket(self) -> None:
            # python-can-remote's own, with the timed protocol in place of its RemoteServerProtocol
            self.send_response(101)
            self.send_header("Upgrade", "WebSocket")
            self.send_header("Connection", "Upgrade")
            self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
            offered = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "can.json.v1").split(",")]
            subprotocol = "can.binary+json.v1" if "can.binary+json.v1" in offered else "can.json.v1"
            self.send_header("Sec-WebSocket-Protocol", subprotocol)
            self.end_headers()
            protocol = TimedProtocol(self.server.config, WebSocket(None, subprotocol, sock=self.request))
            self.server.clients.append(protocol)
            try:
                protocol.run()
            finally:
                self.server.clients.remove(protocol)

    return HubRequestHandler


def make_hub(port: int, channel: str = "trms-hub", timing: HubTiming | None = None):
    """A not-yet-serving hub bound to 127.0.0.1:``port`` (0 = any free port), websocket endpoint only.

    ``timing``: where each forwarded frame's time in the hub is recorded (None: not recorded).
    """
    from can_remote.server import RemoteServer

    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = RemoteServer(
        host=LOOPBACK, port=port, interface="virtual", channel=channel, ignore_config=True, receive_own_messages=False
    )
    server.RequestHandlerClass = _handler_class(timing)
    server.handle_error = _quiet_error
    return server


def realtime_care(priority: int) -> None:
    """Real-time setup of the hub process, before its threads start (they inherit it).

    Each frame crosses two of the hub's threads; with CPython's default 5 ms GIL switch
    interval one thread running can hold the frame's next thread for up to 5 ms, so the
    interval is cut to 0.5 ms, the threads get SCHED_FIFO and memory is locked. The hub's
    objects live for the whole run: frozen out of the collector's view, later collections
    are short. Each step is optional and reported when refused.
    """
    import ctypes
    import gc
    import os

    sys.setswitchinterval(0.0005)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        log.warning("hub: SCHED_FIFO %d refused (%s); running SCHED_OTHER", priority, exc)
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    if libc.mlockall(3) != 0:
        log.warning("hub: mlockall refused (%s)", os.strerror(ctypes.get_errno()))
    gc.collect()
    gc.freeze()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m trms_rt.emulator.hub", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--port", type=int, default=54701, help="TCP port on 127.0.0.1 (default 54701)")
    ap.add_argument(
        "--sched-priority",
        type=int,
        default=0,
        choices=range(0, 100),
        metavar="0..99",
        help="SCHED_FIFO priority for the hub's threads (0 = leave SCHED_OTHER; real-time HIL)",
    )
    args = ap.parse_args(argv)
    return serve(args.port, args.sched_priority)


def serve(port: int, sched_priority: int = 0, timing_file: Path | None = None) -> int:
    """Serve the hub until SIGTERM or Ctrl-C; exit status 2 when the port is taken.

    ``timing_file``: a new ``.npy`` file written at exit with the hub's :class:`HubTiming` rows.
    Exit status 2 also when python-can-remote is not installed (the message names the extra).
    """
    from trms_rt.errors import MissingExtra, require_extra

    try:
        require_extra("can_remote", "hub", "the loopback CAN hub")
    except MissingExtra as exc:
        print(f"trms-rt hub: {exc}", file=sys.stderr)
        return 2
    timing = HubTiming() if timing_file is not None else None
    if sched_priority:
        realtime_care(sched_priority)
    try:
        server = make_hub(port, timing=timing)
    except OSError as exc:
        print(
            f"trms_rt.emulator.hub: cannot listen on {LOOPBACK}:{port}: {exc.strerror}; "
            f"is another hub running? choose another --port",
            file=sys.stderr,
        )
        return 2
    print(f"hub: ws://{LOOPBACK}:{server.server_port}/", flush=True)

    def _stop(*_) -> None:
        raise KeyboardInterrupt  # SIGTERM ends the hub like Ctrl-C: the timing file is still written

    signal.signal(signal.SIGTERM, _stop)
    status = 0
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        if timing is not None and timing_file is not None:
            from trms_rt.newfile import save_timing

            status = save_timing("trms-rt hub", timing_file, timing.in_order())
    return status


if __name__ == "__main__":
    sys.exit(main())
