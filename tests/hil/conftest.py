"""HIL fixtures: real processes (hub, emulator, controller) sharing only a python-can bus.

Transports: ``remote`` (python-can-remote hub on 127.0.0.1) always; ``socketcan`` on
vcan0 where the kernel has it, skipped with the reason elsewhere.
"""

from __future__ import annotations

import copy
import dataclasses
import socket
import subprocess
from pathlib import Path

import pytest
import yaml

from hil.harness import SLOW
from hil.stall import StallReruns
from trms_rt.config import EmulatorConfig
from trms_rt.emulator.hub import LOOPBACK, free_port
from trms_rt.emulator.launcher import start_emulator, start_hub, stop

ROOT = Path(__file__).resolve().parents[2]


def vcan_unavailable_reason() -> str | None:
    """None if vcan0 can be opened, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python/kernel has no AF_CAN (SocketCAN); run on a Linux host with vcan (hil/setup-vcan.sh)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel refuses AF_CAN sockets ({exc.strerror}): no SocketCAN here; use hil/setup-vcan.sh on a lab PC"
    try:
        s.bind(("vcan0",))
    except OSError as exc:
        return f"vcan0 is not available ({exc.strerror}); create it with hil/setup-vcan.sh"
    finally:
        s.close()
    return None


def pytest_configure(config):
    """A HIL test is rerun only when it failed while the machine was seen stalled (hil/stall.py)."""
    config.pluginmanager.register(StallReruns(Path(__file__).parent), "trms-rt-stall-reruns")


@pytest.fixture(params=["remote", "socketcan"])
def transport(request):
    """(interface, channel, hub process or None) for each transport."""
    if request.param == "socketcan":
        reason = vcan_unavailable_reason()
        if reason:
            pytest.skip(reason)
        yield "socketcan", "vcan0"
        return
    port = free_port()
    # as `trms-rt hil` runs it in real time: SCHED_FIFO beside the emulator, so that the test's own
    # processes cannot stall the bus past the node's 30 ms command timeout
    hub = start_hub(port, sched_priority=EmulatorConfig().sched_priority)
    try:
        yield "remote", f"ws://{LOOPBACK}:{port}/"
    finally:
        stop(hub)


@pytest.fixture
def hil_config(tmp_path):
    """Write a config (shipped one + overrides) next to a copy of the DBC; returns a builder."""
    base = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    # the HIL tests run short trials from rest, which are mostly the rotors' spin-up with the
    # tail saturated (80-90 % of a 2-5 s trial): learning from them is what those tests check
    base["ilc"]["max_saturation_share"] = 1.0
    if SLOW > 1:  # under software emulation a Python process needs ~10 s to start: wait for the node longer
        base["bus"].update(node_wait_s=60.0, node_heartbeat_timeout_s=5.0)
    (tmp_path / "trms.dbc").write_text((ROOT / "config" / "trms.dbc").read_text())

    def build(overrides: dict | None = None, name: str = "hil.yaml") -> Path:
        def merge(a, b):
            for k, v in (b or {}).items():
                a[k] = merge(a.get(k, {}), v) if isinstance(v, dict) else v
            return a

        data = merge(copy.deepcopy(base), overrides or {})
        p = tmp_path / name
        p.write_text(yaml.safe_dump(data))
        return p

    return build


@pytest.fixture
def emulator():
    """Start emulator processes; all are stopped at the end of the test."""
    procs: list[subprocess.Popen] = []

    def start(config_path, interface, channel, mode=None, faults=()):
        p = start_emulator(config_path, channel, mode, list(faults), interface=interface)
        procs.append(p)
        return p

    yield start
    for p in procs:
        stop(p)


def with_bus(cfg, interface: str, channel: str):
    """``cfg`` pointed at a transport."""
    return dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, interface=interface, channel=channel))
