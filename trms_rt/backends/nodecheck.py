"""``trms-rt node-check``: drive whatever I/O node is on the bus through the conformance plan.

The plan and its judgement are pure (:mod:`trms_rt.protocol.conformance`); this module owns the bus
and the clock: it waits for the node, plays one :class:`~trms_rt.protocol.conformance.PlannedCycle`
per control period (SYNC, collect the answers, send the planned CMD), records everything
in a :class:`~trms_rt.protocol.conformance.CheckTrace`, and always leaves the node disarmed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from trms_rt.backends.can_bus import BusError
from trms_rt.config import Config
from trms_rt.errors import TrmsError
from trms_rt.protocol.codec import CONTROLLER_FRAMES, Arm, Nmt, Protocol, frame_rejection, heartbeat_slot
from trms_rt.protocol.conformance import (
    COUNTER_JUMP_STEPS,
    CheckTrace,
    CmdKind,
    CycleRecord,
    Heartbeat,
    Phase,
    PlannedCycle,
    RxFrame,
    check_plan,
)
from trms_rt.protocol.e2e import COUNTER_MODULO, next_counter, protect

log = logging.getLogger(__name__)

MAX_TEST_VOLTAGE_V = 1.0  # node-check never commands more, whatever the config says


class NoNode(TrmsError, ConnectionError):
    """No I/O node answered on the bus (exit status 2)."""


class NodeChecker:
    """Plays the check on one python-can bus; :meth:`run` returns the trace to judge.

    Parameters
    ----------
    cfg : Config
        ``bus`` (interface, channel, budgets, ``node_wait_s``), ``control.sample_time_s`` and the
        trial's angle limits are used.
    bus : python-can bus
    protocol : Protocol
    test_voltage_V : float
        The only non-zero voltage ever sent, ≤ :data:`MAX_TEST_VOLTAGE_V`.
    time_scale : float
        ≥ 1 stretches the cycle period and the answer budget (a slow, emulated machine; only
        meaningful against an emulated node in lockstep mode, whose timeout counts SYNCs).
    """

    def __init__(
        self,
        cfg: Config,
        bus,
        protocol: Protocol,
        test_voltage_V: float,
        time_scale: float = 1.0,
        wait_boot: bool = False,
        progress: Callable[[str], None] | None = None,
    ):
        import can

        if not 0 < test_voltage_V <= min(MAX_TEST_VOLTAGE_V, cfg.control.actuator.voltage_limit_V):
            raise ValueError(f"test voltage {test_voltage_V!r} V outside (0, {MAX_TEST_VOLTAGE_V:g}] V")
        self._can = can
        self.cfg, self.bus, self.proto = cfg, bus, protocol
        self.test_voltage_V = test_voltage_V
        self.scale = time_scale
        self.period_s = cfg.control.sample_time_s * time_scale
        self.budget_s = cfg.bus.receive_timeout_s * time_scale
        self.wait_boot = wait_boot
        self.progress = progress or (lambda _msg: None)
        self.names = {f.frame_id: n for n, f in protocol.frames.items()}
        self.tx = dict.fromkeys(protocol.frames, 0)
        self.heartbeats: list[Heartbeat] = []
        self.other: dict[str, int] = {}
        self.max_sent_V = 0.0
        self._hb_last = 0.0
        self._t0 = time.perf_counter()

    # ------------------------------------------------------------------ bus

    def _now(self) -> float:
        return time.perf_counter() - self._t0

    def _send(self, name: str, data: bytes) -> None:
        msg = self._can.Message(arbitration_id=self.proto.frames[name].frame_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=max(0.001, self.cfg.bus.send_timeout_s))
        except (self._can.CanError, OSError) as exc:
            raise BusError(f"sending {name} on {self.cfg.bus.interface}:{self.cfg.bus.channel} failed: {exc}") from None

    def _encode(self, name: str, values: dict, counter: int) -> bytearray:
        return bytearray(self.proto.encode(name, values, counter))

    def _heartbeat(self, state: Nmt, force: bool = False) -> None:
        now = time.monotonic()
        period = self.cfg.bus.heartbeat_period_s or self.proto.frames["HB_CONTROLLER"].cycle_s
        if force or now >= self._hb_last + period:
            self._hb_last = heartbeat_slot(self._hb_last, now, period)
            self._send(
                "HB_CONTROLLER", bytes(self._encode("HB_CONTROLLER", {"State": state}, self.tx["HB_CONTROLLER"]))
            )
            self.tx["HB_CONTROLLER"] = next_counter(self.tx["HB_CONTROLLER"])

    def _command(self, cycle: int, p: PlannedCycle) -> int | None:
        """Send the planned CMD (broken as planned); its alive counter, or None when none is sent."""
        if p.kind is CmdKind.NONE:
            return None
        for v in (p.voltage_tail_V, p.voltage_main_V):  # the one guard every CMD passes
            if not abs(v) <= self.test_voltage_V:
                raise AssertionError(f"node-check refused to send {v!r} V (test voltage {self.test_voltage_V} V)")
        if p.kind is CmdKind.REPEATED_COUNTER:
            counter = (self.tx["CMD"] - 1) % COUNTER_MODULO  # the previous CMD's counter, not consumed again
        elif p.kind is CmdKind.COUNTER_JUMP:  # as after CMDs lost on the wire: the sequence goes on from here
            counter = (self.tx["CMD"] - 1 + COUNTER_JUMP_STEPS) % COUNTER_MODULO
            self.tx["CMD"] = next_counter(counter)
        else:
            counter = self.tx["CMD"]
            self.tx["CMD"] = next_counter(counter)
        data = self._encode(
            "CMD",
            {"Arm": p.arm, "Cycle": cycle & 0xFFFF, "VoltageTail": p.voltage_tail_V, "VoltageMain": p.voltage_main_V},
            counter,
        )
        if p.kind is CmdKind.BAD_CRC:
            data[0] ^= 0xFF
        elif p.kind is CmdKind.WRONG_DATA_ID:
            protect(data, self.proto.frames["MEAS_ANGLES"].data_id or 0)  # a valid ID, but another frame's
        self._send("CMD", bytes(data))
        self.max_sent_V = max(self.max_sent_V, abs(p.voltage_tail_V), abs(p.voltage_main_V))
        return counter

    def _poll(self, timeout_s: float, rec: CycleRecord | None, sync_t: float) -> None:
        """Receive one frame (or none within ``timeout_s``) and file it."""
        try:
            msg = self.bus.recv(max(0.0, timeout_s))
        except (self._can.CanError, OSError) as exc:
            raise BusError(
                f"receiving on {self.cfg.bus.interface}:{self.cfg.bus.channel} failed: {exc}; "
                "is the interface still up?"
            ) from None
        if msg is None:
            return
        t = self._now()
        why = frame_rejection(msg)
        if why is not None:
            self.other[why] = self.other.get(why, 0) + 1
            return
        d = self.proto.decode(msg.arbitration_id, msg.data)
        if d is None:
            self.other["unknown_or_wrong_length"] = self.other.get("unknown_or_wrong_length", 0) + 1
            return
        if d.name in CONTROLLER_FRAMES:
            raise BusError(
                f"another sender of {d.name} (0x{msg.arbitration_id:X}) on the bus: node-check needs the "
                "node to itself; stop the controller (trms-rt serve/run) first"
            )
        if d.name == "HB_IONODE":
            self.heartbeats.append(
                Heartbeat(t, d.counter, d.crc_ok, int(d.values["State"]), int(d.values["BootCount"]))
            )
        elif rec is not None:
            rec.frames.append(RxFrame(d.name, t - sync_t, d.counter, d.crc_ok, d.in_range, d.values))

    # ------------------------------------------------------------------ the check

    def _poll_until(self, until: float, rec: CycleRecord | None, answered: bool = False) -> None:
        """File every frame that arrives until perf_counter ``until`` into ``rec`` (``answered``: or until it is complete)."""
        while not (answered and rec is not None and _complete(rec)) and (left := until - time.perf_counter()) > 0:
            self._poll(left, rec, rec.sync_t_s if rec is not None else 0.0)

    def wait_for_node(self) -> None:
        """Block until a valid HB_IONODE (a boot-up one with ``wait_boot``) is heard.

        Raises
        ------
        NoNode
            No valid heartbeat within ``bus.node_wait_s`` (with ``wait_boot``, valid heartbeats without a
            boot-up are a node to check: ``boot.announced`` fails on them).
        """
        wait = self.cfg.bus.node_wait_s
        end = time.monotonic() + wait
        what = "a boot-up heartbeat (NMT 0)" if self.wait_boot else "a valid heartbeat"
        self.progress(
            f"waiting up to {wait:g} s for {what} of the I/O node on {self.cfg.bus.interface}:{self.cfg.bus.channel}"
        )
        while time.monotonic() < end:
            self._heartbeat(Nmt.PREOPERATIONAL)
            self._poll(0.02, None, 0.0)
            valid = [h for h in self.heartbeats if h.crc_ok]
            if valid and (not self.wait_boot or any(h.state == Nmt.BOOTUP for h in valid)):
                if self.wait_boot:  # judge from the boot-up on
                    first = next(i for i, h in enumerate(self.heartbeats) if h.crc_ok and h.state == Nmt.BOOTUP)
                    self.heartbeats = self.heartbeats[first:]
                return
        if self.wait_boot and any(h.crc_ok for h in self.heartbeats):
            # a node that never announces its boot is there: boot.announced fails on what it sent (not "no node")
            self.progress(
                f"valid heartbeats, but no boot-up (NMT 0) within {wait:g} s: checking the node as it is; "
                "boot.announced judges what it sent"
            )
            return
        bad = sum(not h.crc_ok for h in self.heartbeats)
        why = (
            f"{bad} HB_IONODE frame(s) of the right ID were heard, every one with a bad CRC: the node's E2E differs "
            "from docs/protocol.md (the data ID's byte order, low byte first; CRC-8 SAE J1850 with start value 0x00 "
            "and no final XOR), or it uses another data ID"
            if bad and not any(h.crc_ok for h in self.heartbeats)
            else "is the node powered and on this bus, at the DBC's bit rate?"
        )
        raise NoNode(
            f"no {'boot-up' if self.wait_boot else 'valid'} HB_IONODE (0x"
            f"{self.proto.frames['HB_IONODE'].frame_id:X}) on {self.cfg.bus.interface}:{self.cfg.bus.channel} "
            f"within {wait:g} s (bus.node_wait_s); {why}"
        )

    def run(self) -> CheckTrace:
        """Wait for the node, play the plan, and return the trace (the node is left disarmed)."""
        self.wait_for_node()
        valid = [h for h in self.heartbeats if h.crc_ok]
        initial_nmt = valid[-1].state if valid else None  # before any CMD: was its boot latch released already?
        plan = check_plan(self.test_voltage_V)
        self.progress(
            f"node heard; running {len(plan)} cycles ({len(plan) * self.period_s:.1f} s) at "
            f"+{self.test_voltage_V:g} V at most, judged by protocol {self.proto.version} ({self.proto.source})"
        )
        cycles: list[CycleRecord] = []
        aborted = None
        limits = (self.cfg.trial.yaw_limit_rad, self.cfg.trial.pitch_limit_rad)
        start = time.perf_counter()
        invalid_run = 0  # cycles in a row whose angles were outside the DBC range
        try:
            for k, planned in enumerate(plan):
                if aborted and planned.phase not in (Phase.ESTOP, Phase.END):
                    planned = PlannedCycle(Phase.END, CmdKind.VALID, Arm.ESTOP, 0.0, 0.0)
                tick = start + k * self.period_s
                self._poll_until(tick, cycles[-1] if cycles else None)  # frames between cycles are still filed
                self._heartbeat(Nmt.OPERATIONAL)
                rec = CycleRecord(k, planned, self._now())
                cycles.append(rec)
                self._send("SYNC", self.proto.encode("SYNC", {"Cycle": k & 0xFFFF}))
                rec_start = time.perf_counter()
                deadline = rec_start + self.budget_s
                self._poll_until(deadline, rec, answered=True)
                if planned.kind is CmdKind.VALID_LATE:  # half a cycle after the SYNC (the timeout's bounds)
                    self._poll_until(rec_start + self.period_s / 2, rec)
                invalid_run = invalid_run + 1 if _out_of_range(rec) else 0
                aborted = aborted or _outside(rec, limits, invalid_run, self.cfg.bus.measurement_hold_cycles)
                if aborted and planned.arm is Arm.ARMED:
                    planned = rec.planned = PlannedCycle(Phase.END, CmdKind.VALID, Arm.ESTOP, 0.0, 0.0)
                rec.cmd_counter = self._command(k, planned)
                rec.cmd_t_s = self._now() if rec.cmd_counter is not None else None
            self._poll_until(time.perf_counter() + self.period_s, cycles[-1])
        finally:
            self._leave_disarmed(len(cycles))
        b = self.cfg.bus
        return CheckTrace(
            cycles,
            self.heartbeats,
            self.period_s,
            self.proto.frames["HB_IONODE"].cycle_s,
            self.proto.node_timeout_cycles,
            self.budget_s,
            b.max_lost_frames,
            self.test_voltage_V,
            self.max_sent_V,
            limits,
            self.wait_boot,
            initial_nmt,
            aborted,
            dict(self.other),
        )

    def _leave_disarmed(self, cycle: int) -> None:
        try:
            self._command(cycle, PlannedCycle(Phase.END, CmdKind.VALID, Arm.DISARMED, 0.0, 0.0))
            self._heartbeat(Nmt.STOPPED, force=True)
        except TrmsError as exc:
            log.warning("could not send the final Disarmed CMD: %s", exc)


def _complete(rec: CycleRecord) -> bool:
    names = {f.name for f in rec.frames if f.crc_ok}
    return "MEAS_ANGLES" in names and any(
        f.name == "MEAS_ROTOR" and f.crc_ok and int(f.values.get("Cycle", -1)) == rec.cycle & 0xFFFF for f in rec.frames
    )


def _out_of_range(rec: CycleRecord) -> bool:
    """This cycle's angles came with a valid CRC and a value outside the DBC's range (a node reporting nonsense)."""
    return any(f.name == "MEAS_ANGLES" and f.crc_ok and not f.in_range for f in rec.frames)


def _outside(rec: CycleRecord, limits: tuple[float, float], invalid_run: int, hold: int) -> str | None:
    """Why to e-stop after this cycle's angles, or None: beyond the limits, or out of range for too long.

    An angle outside the DBC's range is no reading, as in the controller: it is held for up to
    ``bus.measurement_hold_cycles`` cycles in a row, and more is a fault (a node reporting raw
    extremes was armed for 203 cycles when such frames were simply skipped).
    """
    if invalid_run > hold:
        return (
            f"MEAS_ANGLES outside the DBC range for {invalid_run} cycles in a row at cycle {rec.cycle} "
            f"(bus.measurement_hold_cycles {hold}): a node fault, e-stop"
        )
    for f in rec.frames:
        if f.name == "MEAS_ANGLES" and f.crc_ok and f.in_range:
            yaw, pitch = abs(f.values["Yaw"]), abs(f.values["Pitch"])
            if yaw > limits[0] or pitch > limits[1]:
                return (
                    f"|yaw| {yaw:.2f} / |pitch| {pitch:.2f} rad beyond trial.yaw_limit_rad / pitch_limit_rad "
                    f"at cycle {rec.cycle}: e-stop"
                )
    return None
