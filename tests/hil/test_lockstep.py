"""Multi-process HIL: the controller in this process, the emulated node and the hub in others."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from hil.harness import SLOW
from tests.hil.conftest import ROOT, with_bus
from trms_rt.backends.can_bus import BusError
from trms_rt.backends.emulated import can_node_backend
from trms_rt.config import load_config
from trms_rt.protocol.codec import Protocol
from trms_rt.protocol.e2e import E2EState, e2e_check
from trms_rt.runtime.trials import TrialRun, iterate_trials


def test_ten_lockstep_trials_match_offline(transport, hil_config, emulator):
    interface, channel = transport[:2]
    path = hil_config()
    emulator(path, interface, channel, mode="lockstep")
    cfg = with_bus(load_config(path), interface, channel)
    offline = list(iterate_trials(cfg, 10))
    backend = can_node_backend(cfg, lockstep=True)
    try:
        online = list(iterate_trials(cfg, 10, TrialRun(backend=backend)))
    finally:
        backend.close()
    for a, b in zip(offline, online):
        for axis in range(2):
            assert b.rms_rad[axis] == pytest.approx(a.rms_rad[axis], rel=0.05), (a.trial, axis)
    problems = {k: v for k, v in backend.stats.items() if not k.endswith((":ok", ":initial"))}
    assert problems == {}, problems
    assert len(backend.round_trip_s) == 10 * 3001


def test_no_node_is_a_clear_error(transport, hil_config):
    interface, channel = transport[:2]
    cfg = load_config(hil_config({"bus": {"node_wait_s": 0.5}}))
    with pytest.raises(BusError, match="no I/O node heartbeat"):
        can_node_backend(with_bus(cfg, interface, channel), lockstep=True)


def test_bus_capture_decodes_with_cantools(transport, hil_config, emulator, tmp_path):
    """python-can's own logger on the same bus; the capture decodes with `cantools decode`,
    and every protected frame has a valid CRC and an unbroken alive counter."""
    interface, channel = transport[:2]
    path = hil_config({"trial": {"duration_s": 2.0, "step_bounds": []}})
    emulator(path, interface, channel, mode="lockstep")
    log = tmp_path / "capture.log"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", interface, "-c", channel, "-f", str(log)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        time.sleep(1.5 * SLOW)  # logger connected
        cfg = with_bus(load_config(path), interface, channel)
        backend = can_node_backend(cfg, lockstep=True)
        try:
            list(iterate_trials(cfg, 1, TrialRun(backend=backend)))
        finally:
            backend.close()
        time.sleep(0.5)
    finally:
        logger.send_signal(signal.SIGINT)  # the logger flushes and closes its file on SIGINT
        logger.wait(10 * SLOW)
    text = log.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) > 3 * 200
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(ROOT / "config" / "trms.dbc")],
        input=text,
        capture_output=True,
        text=True,
        timeout=60 * SLOW,
    )
    assert decoded.returncode == 0, decoded.stderr
    for name in ("SYNC(", "CMD(", "MEAS_ANGLES(", "MEAS_ROTOR(", "HB_IONODE(", "HB_CONTROLLER("):
        assert name in decoded.stdout, name
    assert "Unknown frame" not in decoded.stdout
    proto = Protocol.load(ROOT / "config" / "trms.dbc")
    states: dict[str, E2EState] = {}
    checked = 0
    for ln in lines:
        frame = ln.split()[2]  # "(timestamp) channel ID#DATA [R]" (candump log format)
        can_id, _, data = frame.partition("#")
        # a remote ("ID#R") or FD ("ID##…") frame is nobody's here: another process writes on this bus
        assert all(c in "0123456789ABCDEFabcdef" for c in data), f"a frame no part of this run sends: {ln}"
        d = proto.decode(int(can_id, 16), bytes.fromhex(data))
        if d is None or d.name in ("SYNC", "EMU_RESET"):
            continue
        assert d.crc_ok, ln
        states[d.name], status, _ = e2e_check(states.get(d.name, E2EState()), d.counter, True, 0)
        assert status.usable, (ln, status)
        checked += 1
    assert checked > 3 * 200


def test_faults_are_classified_and_never_used(transport, hil_config, emulator):
    interface, channel = transport[:2]
    path = hil_config({"trial": {"duration_s": 3.0, "step_bounds": []}})
    # faults the loop rides through (one cycle held each); NaN/out-of-range are faults: test_fault_matrix
    faults = ["corrupt_crc:angles:50", "stale_counter:rotor:80", "drop:measurements:120", "duplicate:angles:200"]
    emulator(path, interface, channel, mode="lockstep", faults=faults)
    cfg = with_bus(load_config(path), interface, channel)
    backend = can_node_backend(cfg, lockstep=True)
    fresh = []
    try:
        real_read = backend.read

        def spy(cycle):
            s = real_read(cycle)
            fresh.append((cycle, s.fresh, s.status))
            return s

        backend.read = spy
        list(iterate_trials(cfg, 1, TrialRun(backend=backend)))
    finally:
        backend.close()
    st = backend.stats
    assert st["MEAS_ANGLES:wrong_crc"] == 1
    assert st["MEAS_ROTOR:repeated"] == 1
    assert st["MEAS_ANGLES:repeated"] >= 1  # the duplicate
    not_fresh = {c for c, f, _ in fresh if not f}
    assert {50, 80, 120} <= not_fresh
    assert 200 not in not_fresh  # the first copy of a duplicate is good data
