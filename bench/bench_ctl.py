"""`trms-rt ctl estop` latency of a real `serve` while hostile clients are connected.

Starts the loopback hub, the emulated node (real time) and `trms-rt serve --live`, then alternates
blocks of `estop` requests with nothing else connected and with everything hostile at once: 64
idle connections, one client dripping a byte every 0.5 s (the case that took 11.7 s before the
socket was multiplexed), a process opening and dropping connections in a loop (which denied 9 of
10 e-stops when the cap evicted the oldest connection), and a live-view client sending
`setParameters` with 200 names as fast as it can. Prints, for both, how many e-stops were
delivered and p50/p99/max of the round trip, in the same run. Goal: 100 of 100, p99 ≤ 50 ms.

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
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import child_env, start_emulator, start_hub, stop
from trms_rt.service.control_socket import ctl_request

CHURN = str(ROOT / "hil" / "churn.py")


def flood_live(port: int, stop_flood: threading.Event) -> None:
    """setParameters with 200 unknown names, as fast as the server takes them."""
    import json

    from websockets.sync.client import connect

    names = [{"name": f"no.such.{k}", "value": 1.0} for k in range(200)]
    msg = json.dumps({"op": "setParameters", "id": "flood", "parameters": names})
    try:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
            while not stop_flood.is_set():
                ws.send(msg)
                time.sleep(0.002)
    except Exception as exc:  # the bench reports it: a flood that stops measures nothing
        print(f"live flood ended: {exc!r}", file=sys.stderr)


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
        live_port = free_port()
        srv = subprocess.Popen(
            [sys.executable, "-m", "trms_rt", "serve", "-c", str(cfg), "--live", f"127.0.0.1:{live_port}"],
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
                churn = subprocess.Popen([sys.executable, CHURN, str(sock), "3600"])
                flood = threading.Thread(target=flood_live, args=(live_port, stop_drip), daemon=True)
                flood.start()
                time.sleep(0.6)  # the drip, the churn and the flood are under way
            for _ in range(args.tries // 5):
                t0 = time.perf_counter()
                try:
                    ok = bool(ctl_request(sock, {"cmd": "estop"}, 5.0).get("ok"))
                except Exception as exc:  # counted: an e-stop that does not get through is the figure
                    print(f"estop not delivered: {exc}", file=sys.stderr)
                    ok = False
                dt = (time.perf_counter() - t0) * 1e3
                (hostile if noisy else quiet).append((dt, ok))
                time.sleep(0.01)
            stop_drip.set()
            if noisy:
                churn.kill()
                churn.wait()
                flood.join(5)
            for c in clients:
                c.close()
        hostile_name = f"{args.idle} idle + dripping + churning + live setParameters flood"
        for name, v in (("nothing else connected", quiet), (hostile_name, hostile)):
            a = np.array([dt for dt, _ in v])
            delivered = sum(ok for _, ok in v)
            print(
                f"estop, {name}: delivered {delivered} of {len(v)}, round trip p50 {np.percentile(a, 50):.2f} ms, "
                f"p99 {np.percentile(a, 99):.2f} ms, max {a.max():.2f} ms"
            )
        if srv.poll() is not None:
            print(f"serve ended during the bench: {srv.stderr.read()[-2000:]}", file=sys.stderr)
    finally:
        if srv is not None:
            srv.terminate()
            srv.wait(15)
        stop(emu)
        stop(hub)


if __name__ == "__main__":
    main()
