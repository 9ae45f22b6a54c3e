"""Rules the controller keeps itself (docs/protocol.md): heartbeat schedule, an unusable answer is an
answer, resynchronisation on a new counter difference, and a bad CRC named as such."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from trms_rt.backends.can_bus import RESYNC_CYCLES, BusError
from trms_rt.backends.emulated import can_node_backend
from trms_rt.emulator.node import IoNode
from trms_rt.protocol.codec import Decoded, Nmt, Protocol

DBC = str(Path(__file__).resolve().parents[2] / "config" / "trms.dbc")


def bus_cfg(make_config, **over):
    return make_config(
        {
            "bus": {
                "interface": "virtual",
                "channel": f"rules-{uuid.uuid4().hex}",
                "dbc_file": DBC,
                **over.pop("bus", {}),
            },
            **over,
        }
    )


@pytest.fixture
def node(make_config):
    """start(cfg) → an emulated node on a private virtual bus, on a thread."""
    started = []

    def start(cfg):
        bus = can.Bus(interface="virtual", channel=cfg.bus.channel)
        n = IoNode(cfg, bus, Protocol.for_config(cfg), events=open("/dev/null", "w"))
        t = threading.Thread(target=n.run, daemon=True)
        t.start()
        started.append((n, t, bus))
        return n

    yield start
    for n, t, bus in started:
        n.running = False
        t.join(5)
        bus.shutdown()


def test_the_controller_heartbeat_keeps_its_period_while_the_loop_is_busy(make_config, node):
    cfg = bus_cfg(make_config)
    node(cfg)
    listen = can.Bus(interface="virtual", channel=cfg.bus.channel)
    hb_id = Protocol.for_config(cfg).frames["HB_CONTROLLER"].frame_id
    b = can_node_backend(cfg)
    try:
        t_end = time.monotonic() + 1.6
        stamps = []
        b.read(0)  # one cycle, then the loop is away (planning between trials took 0.96-2.35 s)
        while time.monotonic() < t_end:
            msg = listen.recv(0.05)
            if msg is not None and msg.arbitration_id == hb_id:
                stamps.append(time.monotonic())
        gaps = [b2 - a for a, b2 in zip(stamps, stamps[1:])]
        assert len(stamps) >= 12 and max(gaps) <= 0.15, gaps
    finally:
        b.close()
        listen.shutdown()


def test_an_unusable_answer_in_lockstep_is_an_answer_not_a_2_s_wait(make_config, node):
    fault = {"kind": "corrupt_crc", "frame": "angles", "at_cycle": 3, "count": 1, "every": 5}
    cfg = bus_cfg(make_config, emulator={"mode": "lockstep", "faults": [fault]})
    node(cfg)
    b = can_node_backend(cfg)
    try:
        b.begin_trial((0.0, 0.0), 1)
        slowest, bad = 0.0, 0
        for k in range(30):
            t0 = time.perf_counter()
            s = b.read(k)
            slowest = max(slowest, time.perf_counter() - t0)
            bad += not s.fresh
            b.write(k, (0.0, 0.0))
        assert bad >= 5 and b.stats["MEAS_ANGLES:wrong_crc"] >= 5
        assert slowest < 0.5, f"a cycle with a bad-CRC answer took {slowest:.2f} s (bus.lockstep_timeout_s 2 s)"
    finally:
        b.close()


def test_a_new_counter_difference_is_taken_after_it_holds_for_three_cycles(make_config, node):
    cfg = bus_cfg(make_config)
    node(cfg)
    b = can_node_backend(cfg)
    try:

        def frame(name: str, counter: int) -> Decoded:
            return Decoded(name, {"Cycle": 0}, counter, True, True)

        assert b._pair([frame("MEAS_ANGLES", 5)], frame("MEAS_ROTOR", 2)).counter == 5  # learned: +3
        assert b._pair([frame("MEAS_ANGLES", 6)], frame("MEAS_ROTOR", 3)).counter == 6
        # the node skipped one angles frame without advancing its counter: the difference is now +2
        got = [b._pair([frame("MEAS_ANGLES", 6 + k)], frame("MEAS_ROTOR", 4 + k)) for k in range(RESYNC_CYCLES)]
        assert got[:-1] == [None] * (RESYNC_CYCLES - 1) and got[-1] is not None
        assert b.stats["MEAS_ANGLES:resynchronised"] == 1
        assert b._pair([frame("MEAS_ANGLES", 9)], frame("MEAS_ROTOR", 7)).counter == 9  # paired from here on
        # one odd frame does not move it
        assert b._pair([frame("MEAS_ANGLES", 14)], frame("MEAS_ROTOR", 8)) is None
        assert b._pair([frame("MEAS_ANGLES", 11)], frame("MEAS_ROTOR", 9)).counter == 11
    finally:
        b.close()


def test_a_node_whose_heartbeats_fail_the_crc_is_named_so(make_config):
    cfg = bus_cfg(make_config, bus={"node_wait_s": 0.6})
    proto = Protocol.for_config(cfg)
    bus = can.Bus(interface="virtual", channel=cfg.bus.channel)
    stop = threading.Event()
    hb = proto.frames["HB_IONODE"]

    def wrong_crc_node():
        k = 0
        while not stop.is_set():
            data = bytearray(proto.encode("HB_IONODE", {"State": int(Nmt.OPERATIONAL), "BootCount": 0}, k % 15))
            data[0] ^= 0x5A  # an old CRC, or the data ID's bytes the other way round
            bus.send(can.Message(arbitration_id=hb.frame_id, data=bytes(data), is_extended_id=False))
            k += 1
            stop.wait(0.1)

    t = threading.Thread(target=wrong_crc_node, daemon=True)
    t.start()
    try:
        with pytest.raises(BusError, match="every one with a bad CRC") as exc:
            can_node_backend(cfg)
        assert "is the node (or `trms-rt emulate`) running" not in str(exc.value)
    finally:
        stop.set()
        t.join(2)
        bus.shutdown()


def test_every_cmd_carries_the_sync_it_answers_homing_included(make_config, node):
    from trms_rt.planning.planner import planner_for  # noqa: F401  (the runtime's own import path)
    from trms_rt.runtime.trials import TrialRun, iterate_trials

    cfg = bus_cfg(
        make_config,
        emulator={"mode": "lockstep"},
        home={"max_s": 3.0},
        trial={"duration_s": 2.0, "step_bounds": []},
        reference={"period_s": 2.0},
    )
    node(cfg)
    proto = Protocol.for_config(cfg)
    listen = can.Bus(interface="virtual", channel=cfg.bus.channel)
    sync_id, cmd_id = proto.frames["SYNC"].frame_id, proto.frames["CMD"].frame_id
    b = can_node_backend(cfg)
    try:
        results = list(iterate_trials(cfg, 2, TrialRun(backend=b)))
        assert len(results) == 2
    finally:
        b.close()
    last_sync, syncs, bad, cmds = None, [], [], 0
    while (msg := listen.recv(0)) is not None:  # what the run left queued (then only heartbeats come)
        if msg.arbitration_id == sync_id:
            last_sync = proto.decode(sync_id, msg.data).values["Cycle"]
            syncs.append(last_sync)
        elif msg.arbitration_id == cmd_id and last_sync is not None:
            cmds += 1
            cycle = proto.decode(cmd_id, msg.data).values["Cycle"]
            if cycle != last_sync:
                bad.append((last_sync, cycle))
    listen.shutdown()
    assert cmds > 400 and not bad, bad[:10]
    steps = [b2 - a for a, b2 in zip(syncs, syncs[1:])]
    assert 2 not in steps  # no SYNC number skipped (homing's first SYNC is the arming SYNC + 1)


def test_the_node_backend_alone_sends_no_emulator_frame(make_config, node):
    # a rig's node gets only the protocol: EMU_RESET comes from the emulator capability, when added
    from trms_rt.backends.can_bus import CanBackend
    from trms_rt.backends.emulated import EmulatorReset

    cfg = bus_cfg(make_config)
    node(cfg)
    listen = can.Bus(interface="virtual", channel=cfg.bus.channel)
    reset_id = Protocol.for_config(cfg).frames["EMU_RESET"].frame_id
    seen = []
    # one controller at a time: a tuple of both would build the second while the first beats
    for make in (CanBackend, can_node_backend):
        backend = make(cfg)
        try:
            backend.begin_trial((0.1, -0.2), 1)
            end = time.monotonic() + 0.3
            n = 0
            while time.monotonic() < end:
                msg = listen.recv(0.05)
                n += msg is not None and msg.arbitration_id == reset_id
            seen.append(n)
        finally:
            backend.close()
    listen.shutdown()
    assert seen == [0, 1], seen
    probe = can_node_backend(cfg)
    probe.close()
    assert isinstance(probe.trial_reset, EmulatorReset) and probe.trial_reset.acked is None
