"""A python-can bus shared by processes over loopback: python-can-remote's server on 127.0.0.1.

Every client connection gets a ``virtual`` bus inside this process on one channel, and
virtual buses of one process see each other's frames: a multi-process CAN bus without
kernel vcan. It binds 127.0.0.1 only (never 0.0.0.0) and sends no multicast.

    python -m hil.hub [--port 54701]
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import threading

LOOPBACK = "127.0.0.1"


def make_hub(port: int, channel: str = "trms-hub"):
    """A not-yet-serving hub bound to 127.0.0.1:``port`` (0 = any free port)."""
    from can_remote.server import RemoteServer

    logging.getLogger("can_remote").setLevel(logging.WARNING)
    return RemoteServer(host=LOOPBACK, port=port, interface="virtual", channel=channel, ignore_config=True,
                        receive_own_messages=False)


def start_hub_thread(port: int = 0):
    """Serve a hub from a daemon thread of this process; returns (server, ws:// channel)."""
    server = make_hub(port)
    threading.Thread(target=server.serve_forever, daemon=True, name="can-hub").start()
    return server, f"ws://{LOOPBACK}:{server.server_port}/"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.hub", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=54701, help="TCP port on 127.0.0.1 (default 54701)")
    args = ap.parse_args(argv)
    try:
        server = make_hub(args.port)
    except OSError as exc:
        print(f"hil.hub: cannot listen on {LOOPBACK}:{args.port}: {exc.strerror}; "
              f"is another hub running? choose another --port", file=sys.stderr)
        return 2
    print(f"hub: ws://{LOOPBACK}:{server.server_port}/", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
