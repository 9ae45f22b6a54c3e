"""`trms-rt ctl estop` latency of a real `serve` while hostile clients are connected.

Starts the loopback hub, the emulated node (real time) and `trms-rt serve`, then alternates
blocks of `estop` requests with nothing else connected and with 64 idle connections plus one
client dripping a byte every 0.5 s (the case that took 11.7 s before the socket was multiplexed).
Prints p50/p99/max of the request round trip for both, in the same run.

    python bench/bench_ctl.py [--tries 100] [--idle 64]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml
from _tree import ROOT

from hil.harness import event_queue, wait_event
from trms_rt.control_socket import ctl_request
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tries", type=int, default=100)
    ap.add_argument("--idle", type=int, default=64)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_ctl"))
    port = free_port()
    channel = f"ws://{LOOPBACK}:{port}/"
    data = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    data["bus"].update(channel=channel, interface="remote", dbc_file=str(ROOT / "config" / "trms.dbc"))
    data["service"] = {
        "state_dir": str(tmp / "state"),
        "log_dir": str(tmp / "logs"),
        "control_socket": str(tmp / "control.sock"),
    }
    cfg = tmp / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    hub = start_hub(port)
    emu = start_emulator(cfg, channel, "realtime")
    srv = None
    try:
        wait_event(event_queue(emu), "boot")
        srv = subprocess.Popen(
            [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=child_env(),
        )
        sock = tmp / "control.sock"
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                if ctl_request(sock, {"cmd": "status"}, 1.0)["status"].get("state") == "idle":
                    break
            except Exception:
                pass
            time.sleep(0.2)
        quiet, hostile = [], []
        stop_drip = threading.Event()
        for block in range(10):
            clients: list[socket.socket] = []
            noisy = block % 2 == 1
            if noisy:
                for _ in range(args.idle):
                    c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                    c.connect(str(sock))
                    clients.append(c)
                drip = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                drip.connect(str(sock))
                clients.append(drip)

                def dripping(s=drip):
                    for b in b'{"cmd": "status"':
                        if stop_drip.wait(0.5):
                            return
                        try:
                            s.send(bytes([b]))
                        except OSError:
                            return

                stop_drip.clear()
                t = threading.Thread(target=dripping, daemon=True)
                t.start()
                time.sleep(0.6)  # the drip is under way
            for _ in range(args.tries // 5):
                t0 = time.perf_counter()
                reply = ctl_request(sock, {"cmd": "estop"}, 5.0)
                dt = (time.perf_counter() - t0) * 1e3
                assert reply.get("ok"), reply
                (hostile if noisy else quiet).append(dt)
                time.sleep(0.01)
            stop_drip.set()
            for c in clients:
                c.close()
        for name, v in (("nothing else connected", quiet), (f"{args.idle} idle + 1 dripping client", hostile)):
            a = np.array(v)
            print(
                f"estop round trip, {name}: n {len(a)}, p50 {np.percentile(a, 50):.2f} ms, "
                f"p99 {np.percentile(a, 99):.2f} ms, max {a.max():.2f} ms"
            )
    finally:
        if srv is not None:
            srv.terminate()
            srv.wait(15)
        stop(emu)
        stop(hub)


if __name__ == "__main__":
    main()
