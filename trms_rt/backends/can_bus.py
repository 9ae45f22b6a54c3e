"""``can`` backend: the TRMS I/O node over any python-can bus, protocol from the DBC.

Per cycle (the controller is the time master, CANopen SYNC style): ``read`` sends SYNC and
collects the two measurement frames that answer it; ``write`` sends CMD. Every received
frame is E2E-checked; only usable, in-range, fresh data reaches the control law, otherwise
the last valid measurement is held and the sample is marked not fresh.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
import typing
from collections import Counter as Tally
from dataclasses import dataclass, field

from trms_rt.backends.base import IoBackend
from trms_rt.config import Config
from trms_rt.errors import TrmsError
from trms_rt.protocol.codec import (
    ARM_ARMED,
    ARM_DISARMED,
    CONTROLLER_FRAMES,
    NMT_OPERATIONAL,
    NMT_STOPPED,
    Arm,
    Decoded,
    Protocol,
    frame_rejection,
    heartbeat_slot,
    node_conformance,
)
from trms_rt.protocol.e2e import (
    COUNTER_MODULO,
    E2EState,
    E2EStatus,
    E2EWindow,
    WindowState,
    e2e_check,
    e2e_window,
    next_counter,
)
from trms_rt.signals import Sample
from trms_rt.sim.plant import Measurement

log = logging.getLogger(__name__)


class BusError(TrmsError, ConnectionError):
    """The bus cannot be opened, or the I/O node is not heard on it."""


def open_bus(cfg: Config):
    """A python-can Bus from ``cfg.bus`` (``ignore_config=True``: stray can.conf files change nothing)."""
    import can

    try:
        return can.Bus(
            interface=cfg.bus.interface, channel=cfg.bus.channel, ignore_config=True, **cfg.bus.interface_options
        )
    except Exception as exc:  # python-can raises CanError, OSError, ImportError... depending on interface
        hint = (
            "for the loopback hub start `trms-rt hub` first (it and this interface need pip install 'trms-rt[hub]')"
            if cfg.bus.interface == "remote"
            else "for vcan0 run hil/setup-vcan.sh; for the rig check the cable and `ip link show`"
        )
        raise BusError(
            f"bus.interface {cfg.bus.interface!r} channel {cfg.bus.channel!r} cannot be opened: {exc}; {hint}"
        ) from None


def heard_but_unusable(stats: Tally[str], name: str) -> str:
    """What was heard of frame ``name`` that could not be used (bad CRC, wrong length), for a message; or ''."""
    crc, length = stats[f"{name}:wrong_crc_waiting"], stats["rx:wrong_length"]
    if crc:
        return (
            f"{crc} {name} frame(s) of the right ID were heard, every one with a bad CRC (none valid): the node's E2E "
            "differs from docs/protocol.md (the data ID's byte order, low byte first; CRC-8 SAE J1850 with start "
            "value 0x00 and no final XOR; the counter in byte 1's low nibble), or it uses another data ID"
        )
    if length:
        return (
            f"{length} frame(s) of a known ID were heard with the wrong length: the node's DBC differs from "
            "trms.dbc (check the frames' DLC)"
        )
    return ""


RESYNC_CYCLES = 3  # cycles agreeing on a new angles/rotor counter difference before it is taken


class TrialReset(typing.Protocol):
    """Something a node does at each trial's start beyond the Disarmed CMD (the emulator's EMU_RESET)."""

    def begin_trial(self, backend: CanBackend, pose_rad: tuple[float, float] | None, trial: int) -> None: ...


@dataclass(slots=True)  # one a cycle, on the 100 Hz path
class _CycleWindow:
    """What one SYNC's receive window has gathered so far."""

    tag: int  # the SYNC's cycle (16 bits)
    t_sync: float  # perf_counter at the SYNC, s
    candidates: list[Decoded] = field(default_factory=list)  # usable MEAS_ANGLES frames
    rotor: Decoded | None = None  # the usable MEAS_ROTOR frame carrying this SYNC's cycle
    status: str = "ok"  # the first reason this cycle is not usable
    answered: set[str] = field(default_factory=set)  # kinds of which a frame arrived, usable or not

    def worse(self, reason: str) -> None:
        """Record ``reason`` unless an earlier one was already recorded."""
        if self.status == "ok":
            self.status = reason


class CanBackend(IoBackend):
    """Controller side of the fieldbus."""

    def __init__(
        self,
        cfg: Config,
        lockstep: bool | None = None,
        bus=None,
        protocol: Protocol | None = None,
        trial_reset: TrialReset | None = None,
    ):
        import can

        self._can = can
        self.cfg = cfg
        self.proto = protocol or Protocol.for_config(cfg)
        self.lockstep = cfg.emulator.mode == "lockstep" if lockstep is None else lockstep
        self.timeout = cfg.bus.lockstep_timeout_s if self.lockstep else cfg.bus.receive_timeout_s
        # lockstep time is simulated: a frame's wall-clock age says nothing about its data
        ages = (math.inf, math.inf) if self.lockstep else cfg.bus.frame_age_limit_s
        self.age_limit_s = {"MEAS_ANGLES": ages[0], "MEAS_ROTOR": ages[1]}
        self.ts = cfg.control.sample_time_s
        self.v_lim = cfg.control.actuator.voltage_limit_V
        self.bus = bus or open_bus(cfg)
        self.ids = {name: f.frame_id for name, f in self.proto.frames.items()}
        self.e2e = {"MEAS_ANGLES": E2EState(), "MEAS_ROTOR": E2EState(), "HB_IONODE": E2EState()}
        self.window = {"MEAS_ANGLES": E2EWindow(), "MEAS_ROTOR": E2EWindow()}  # per-cycle valid/invalid state
        self.tx_counter: Tally[str] = Tally()
        self._stats: Tally[str] = Tally()  # E2E statuses, send failures, stale frames, ...
        # SYNC sent → both measurement frames received, s; bounded (≈ 17 min at 100 Hz): a service runs for weeks
        self.round_trip_s: collections.deque[float] = collections.deque(maxlen=100_000)
        self.node_state: int | None = None
        self.node_boot_count: int | None = None
        self.last_valid: Measurement | None = None
        self._fault: str | None = None
        self._last_node_hb = time.monotonic()
        self._pair_offset: int | None = None
        self.hb_period_s = cfg.bus.heartbeat_period_s or self.proto.frames["HB_CONTROLLER"].cycle_s
        # HB_CONTROLLER on its own thread: on schedule whatever the loop does (plans, homes, starts up,
        # waits for a log); a node that supervises it faulted on 1-2 s gaps during planning
        self._hb_state: int = NMT_OPERATIONAL
        self._send_lock = threading.Lock()  # the heartbeat thread and the loop share the bus and counters
        self._hb_stop = threading.Event()
        self._hb_thread = threading.Thread(target=self._heartbeats, name="trms-rt-heartbeat", daemon=True)
        self._pair_vote: tuple[int, int] = (-1, 0)
        self._sync_tag = 0  # the cycle of the last SYNC sent: what every CMD carries (docs/protocol.md)  # (new angles/rotor counter difference, cycles agreeing)
        self._sent_arm: collections.deque[Arm] = collections.deque(maxlen=2)  # the last CMDs' Arm values
        self._boot_candidate: tuple[int, int] | None = None  # (boot count, counter) of an unconfirmed reboot
        # what else a trial's start does on this node (the emulator's EMU_RESET: backends/emulated.py)
        self.trial_reset = trial_reset
        self._hb_thread.start()
        try:
            self.wait_for_node(cfg.bus.node_wait_s)
        except BaseException:
            self._stop_heartbeats()
            if bus is None:  # ours to close
                self.bus.shutdown()
            raise

    # ------------------------------------------------------------------ helpers

    def _send(self, name: str, values: dict) -> bool:
        f = self.proto.frames[name]
        with self._send_lock:
            try:
                data = self.proto.encode(name, values, self.tx_counter[name])
            except ValueError:
                self._stats["not_sent_out_of_range"] += 1
                return False
            self.tx_counter[name] = next_counter(self.tx_counter[name])
            if name == "CMD":
                self._sent_arm.append(values["Arm"])  # an Arm member: no conversion on the cycle path
            msg = self._can.Message(arbitration_id=f.frame_id, data=data, is_extended_id=False)
            try:
                self.bus.send(msg, timeout=self.cfg.bus.send_timeout_s)
            except self._can.CanError:
                self._stats["send_failed"] += 1
                return False
        return True

    def _heartbeat(self, state: int, force: bool = False) -> None:  # an Nmt member or its value
        """The state the heartbeat thread sends; ``force``: stop the thread and send this one now (the last)."""
        self._hb_state = state
        if force:
            self._stop_heartbeats()
            self._send("HB_CONTROLLER", {"State": state})

    def _heartbeats(self) -> None:
        """HB_CONTROLLER every ``hb_period_s`` on a fixed schedule until stopped (its own thread)."""
        slot = time.monotonic()
        while not self._hb_stop.is_set():
            self._send("HB_CONTROLLER", {"State": self._hb_state})
            slot = heartbeat_slot(slot, time.monotonic(), self.hb_period_s)
            self._hb_stop.wait(max(0.0, slot - time.monotonic()))

    def _stop_heartbeats(self) -> None:
        self._hb_stop.set()
        if self._hb_thread.is_alive() and self._hb_thread is not threading.current_thread():
            self._hb_thread.join(timeout=1.0)

    def _handle_heartbeat(self, d) -> None:
        self.e2e["HB_IONODE"], status, _ = e2e_check(
            self.e2e["HB_IONODE"], d.counter, d.crc_ok, self.cfg.bus.max_lost_frames
        )
        self._judge_boot_count(d, status)
        if status.usable or status is E2EStatus.REPEATED:
            self._last_node_hb = time.monotonic()
            self.node_state = int(d.values["State"])
            if self.node_boot_count is None:  # later changes only through _judge_boot_count's confirmation
                self.node_boot_count = int(d.values["BootCount"])
        else:
            self._stats[f"HB_IONODE:{status.value}"] += 1

    def _judge_boot_count(self, d, status: E2EStatus) -> None:
        """A reboot is two heartbeats in a row, CRC valid, counters consecutive, with the new boot count.

        A rebooted node restarts its alive counter, so the E2E sequence check fails on exactly the
        frame that announces the reboot: the boot count cannot wait for a usable status. But one
        frame is not enough: the 8-bit CRC passes one corrupt or forged frame in 256, and an idle
        ``serve`` once faulted on a single heartbeat that said boot count 1 while the node's said 0.
        The second heartbeat, 1 heartbeat period later, confirms it; the node stays disarmed
        meanwhile either way (a rebooted node arms only after a Disarmed CMD).
        """
        if not d.crc_ok or self.node_boot_count is None:
            return
        boot = int(d.values["BootCount"])
        if boot == self.node_boot_count:
            if status.usable:
                self._boot_candidate = None
            return
        candidate, self._boot_candidate = self._boot_candidate, (boot, d.counter)
        if candidate is None or candidate[0] != boot or next_counter(candidate[1]) != d.counter:
            self._stats["node_boot_count_unconfirmed"] += 1
            return
        self._stats["node_reboot"] += 1
        self._fault = self._fault or (
            f"I/O node rebooted (boot count {self.node_boot_count} → {boot}): not re-enabled until re-armed"
        )
        self.node_boot_count = boot
        self._boot_candidate = None

    def _reboot_hint(self) -> str:
        """Why a node may not be doing what it was told: a reboot its heartbeat announced once (unconfirmed)."""
        if self._boot_candidate is None:
            return ""
        return (
            f" (its heartbeat announced boot count {self._boot_candidate[0]} after {self.node_boot_count}: "
            "the node rebooted, once heard)"
        )

    def _receive(self, msg):
        """Decode a received message, or None (counted) for anything that is not the node's frame.

        Extended, remote, error and FD frames and wrong lengths are never decoded; a frame that
        only a controller sends (SYNC, CMD, HB_CONTROLLER, EMU_RESET) means another controller
        or a forger is on the bus: an alarm and a fault.
        """
        why = frame_rejection(msg)
        if why is not None:
            self._stats[f"rx:{why}"] += 1
            return None
        d = self.proto.decode(msg.arbitration_id, msg.data)
        if d is None:
            if msg.arbitration_id in self.proto.by_id:
                self._stats["rx:wrong_length"] += 1
            return None
        if d.name in CONTROLLER_FRAMES:
            self._stats[f"foreign:{d.name}"] += 1
            if self._fault is None:
                self._fault = (
                    f"another sender of {d.name} (0x{msg.arbitration_id:X}) on the bus: a second "
                    "controller or a forged frame; this controller stops and stays disarmed"
                )
            return None
        return d

    def _commanded(self) -> Arm | None:
        """What the node was told by the last two commands, or None in a transition."""
        if len(self._sent_arm) == 2 and self._sent_arm[0] == self._sent_arm[1]:
            return self._sent_arm[0]
        return None

    def wait_for_node(self, timeout_s: float) -> None:
        """Block until the I/O node's heartbeat is heard.

        Raises
        ------
        BusError
            Nothing heard within ``timeout_s``.
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            d = self.receive_other(0.05)
            if self._fault is not None:
                raise BusError(
                    f"{self._fault} (heard while waiting for the I/O node on "
                    f"{self.cfg.bus.interface}:{self.cfg.bus.channel}); is another trms-rt running?"
                )
            if d is not None and d.name == "HB_IONODE":
                if d.crc_ok:
                    log.info(
                        "I/O node heard on %s:%s (boot count %s); protocol %s of %s",
                        self.cfg.bus.interface,
                        self.cfg.bus.channel,
                        self.node_boot_count,
                        self.proto.version,
                        self.proto.source,
                    )
                    return
                self._stats["HB_IONODE:wrong_crc_waiting"] += 1
        raise BusError(
            f"no I/O node heartbeat (HB_IONODE, 0x{self.ids['HB_IONODE']:X}) on "
            f"{self.cfg.bus.interface}:{self.cfg.bus.channel} within {timeout_s:g} s; "
            + (
                heard_but_unusable(self._stats, "HB_IONODE")
                or "is the node (or `trms-rt emulate`) running on that bus?"
            )
        )

    # ------------------------------------------------------------------ IoBackend

    def begin_trial(self, pose_rad: tuple[float, float] | None, trial: int) -> None:
        # disarmed first: the node never carries an armed state into a new trial
        self._send("CMD", {"Arm": ARM_DISARMED, "Cycle": self._sync_tag, "VoltageTail": 0.0, "VoltageMain": 0.0})
        self._sent_arm.clear()
        self._pair_offset = None
        if self.trial_reset is not None:
            self.trial_reset.begin_trial(self, pose_rad, trial)

    def send_frame(self, name: str, values: dict) -> bool:
        """Send one frame of the DBC (counter and CRC added); False if it could not be sent (counted)."""
        return self._send(name, values)

    def receive_other(self, timeout_s: float) -> Decoded | None:
        """One frame between cycles: heartbeats supervised and foreign frames judged as always; the frame, or None."""
        self._heartbeat(NMT_OPERATIONAL)
        msg = self.bus.recv(timeout_s)
        d = self._receive(msg) if msg is not None else None
        if d is not None and d.name == "HB_IONODE":
            self._handle_heartbeat(d)
        return d

    def count(self, key: str) -> None:
        """Add one to the bus statistic ``key`` (``bus_stats``)."""
        self._stats[key] += 1

    @property
    def realtime(self) -> bool:
        return not self.lockstep

    @property
    def fault(self) -> str | None:
        # wall clock in lockstep too: the node sends its heartbeat on its own clock whatever the SYNC pace
        if self._fault is None:
            silent = time.monotonic() - self._last_node_hb
            if silent > self.cfg.bus.node_heartbeat_timeout_s:
                self._fault = (
                    f"no valid I/O node heartbeat for {silent * 1e3:.0f} ms "
                    f"(bus.node_heartbeat_timeout_s {self.cfg.bus.node_heartbeat_timeout_s:g})"
                )
        return self._fault

    def clear_fault(self) -> None:
        self._fault = None
        self._last_node_hb = time.monotonic()
        self.window = {name: E2EWindow() for name in self.window}  # re-armed: the link is judged afresh

    def read(self, cycle: int) -> Sample:
        """Send SYNC for ``cycle`` and collect its measurement frames (the caller paces real time)."""
        self._heartbeat(NMT_OPERATIONAL)
        tag = self._sync_tag = cycle & 0xFFFF
        commanded = self._commanded()
        sync = self._can.Message(
            arbitration_id=self.ids["SYNC"], data=self.proto.encode("SYNC", {"Cycle": tag}), is_extended_id=False
        )
        col = _CycleWindow(tag, time.perf_counter())
        sync_ns = time.monotonic_ns()
        with self._send_lock:
            self.bus.send(sync)
        angles = self._collect(col)
        rotor = col.rotor
        if col.status == "out_of_range":
            angles = None
        self._window("MEAS_ANGLES", angles is not None)
        self._window("MEAS_ROTOR", rotor is not None)
        if angles is not None and rotor is not None:
            self.round_trip_s.append(time.perf_counter() - col.t_sync)
            problem = node_conformance(int(angles.values["NodeState"]), int(rotor.values["Flags"]), commanded)
            if problem is not None:
                self._stats["node:nonconforming"] += 1
                if self._fault is None:
                    self._fault = problem + self._reboot_hint()
            m = Measurement(
                angles.values["Yaw"], angles.values["Pitch"], rotor.values["OmegaTail"], rotor.values["OmegaMain"]
            )
            self.last_valid = m
            return Sample(m, True, "ok", time.monotonic_ns(), sync_ns)
        held = self.last_valid or Measurement(*self.cfg.trial.initial_angles_rad, 0.0, 0.0)
        return Sample(held, False, col.status)

    def _collect(self, col: _CycleWindow) -> Decoded | None:
        """Receive until this SYNC's angles and rotor frames pair up, or its window ends; the angles."""
        end = col.t_sync + self.timeout
        while True:
            if col.rotor is not None and col.candidates:
                angles = self._pair(col.candidates, col.rotor)
                if angles is not None:
                    return angles
            if self.lockstep and len(col.answered) == 2:  # both answered, not usably: waiting brings nothing
                col.worse("stale")
                self._stats[f"cycle:{col.status}"] += 1
                return None
            left = end - time.perf_counter()
            if left <= 0:
                col.worse("stale" if col.candidates else E2EStatus.NO_NEW_DATA.value)
                self._stats[f"cycle:{col.status}"] += 1
                return None
            msg = self.bus.recv(left)
            if msg is None:
                continue
            t_recv = time.perf_counter()
            d = self._receive(msg)
            if d is None:
                continue
            if d.name == "HB_IONODE":
                self._handle_heartbeat(d)
            elif d.name not in self.window:  # a late or forged EMU_RESET_ACK: not a measurement
                self._stats[f"rx:{d.name}"] += 1
            else:
                self._take(col, d, t_recv)

    def _take(self, col: _CycleWindow, d: Decoded, t_recv: float) -> None:
        """Judge one measurement frame of this cycle's window (E2E, range, age, cycle tag) and keep it if usable."""
        self.e2e[d.name], st, lost = e2e_check(self.e2e[d.name], d.counter, d.crc_ok, self.cfg.bus.max_lost_frames)
        self._stats[f"{d.name}:{st.value}"] += 1
        if lost:
            self._stats[f"{d.name}:lost_frames"] += lost
        col.answered.add(d.name)
        if not st.usable:
            col.worse(st.value)
        elif not d.in_range:  # NaN or outside the DBC range: never used, and it wins over other reasons
            self._stats[f"{d.name}:out_of_range"] += 1
            col.status = "out_of_range"
        elif t_recv - col.t_sync > self.age_limit_s[d.name]:  # valid but too old to describe this cycle
            self._stats[f"{d.name}:too_old"] += 1
            col.worse("too_old")
        elif d.name == "MEAS_ROTOR":
            if d.values["Cycle"] != col.tag:  # answers an older SYNC: stale, not this one's answer
                self._stats["MEAS_ROTOR:stale_cycle"] += 1
                if col.rotor is None:
                    col.answered.discard(d.name)
            else:
                col.rotor = d
        else:
            col.candidates.append(d)

    def _window(self, name: str, usable: bool) -> None:
        b = self.cfg.bus
        w = self.window[name] = e2e_window(
            self.window[name], usable, b.e2e_window_cycles, b.e2e_max_errors, b.e2e_min_ok
        )
        if w.state is WindowState.INVALID and self._fault is None:
            self._stats[f"{name}:window_invalid"] += 1
            self._fault = (
                f"{name} invalid: {w.history.bit_count()} of the last {w.cycles} cycles without a "
                f"usable frame (bus.e2e_max_errors {b.e2e_max_errors} in bus.e2e_window_cycles "
                f"{b.e2e_window_cycles}): the link is degraded"
            )

    @property
    def stats(self) -> Tally[str]:
        """E2E statuses per frame kind, send failures, stale and foreign frames, reboots, ... (counts)."""
        return self._stats

    @property
    def e2e_states(self) -> dict[str, str]:
        return {name: w.state for name, w in self.window.items()}

    @property
    def measurements_valid(self) -> bool:
        """Both measurement kinds' E2E windows are valid (the arming condition)."""
        return all(w.state is WindowState.VALID for w in self.window.values())

    def _pair(self, candidates: list[Decoded], rotor: Decoded) -> Decoded | None:
        """The angles frame sampled at the same SYNC as ``rotor`` (which carries the cycle tag).

        Each frame kind's alive counter advances once per frame of that kind sent, and the node
        sends both once per SYNC, so their difference is constant; an angles frame with another
        difference was sampled at another SYNC (delayed, reordered): stale, never used. The
        difference is learned from the first pair of a trial and re-learned when
        :data:`RESYNC_CYCLES` cycles in a row each had one angles frame with the same new
        difference (a node that skipped a frame of one kind; docs/protocol.md, "Counters").
        """
        if self._pair_offset is None:
            self._pair_offset = (candidates[-1].counter - rotor.counter) % COUNTER_MODULO
        for c in candidates:
            if (c.counter - rotor.counter) % COUNTER_MODULO == self._pair_offset:
                stale = len(candidates) - 1
                if stale:
                    self._stats["MEAS_ANGLES:stale"] += stale
                self._pair_vote = (-1, 0)
                return c
        if len(candidates) != 1:
            return None
        offset = (candidates[0].counter - rotor.counter) % COUNTER_MODULO
        votes = self._pair_vote[1] + 1 if self._pair_vote[0] == offset else 1
        self._pair_vote = (offset, votes)
        if votes < RESYNC_CYCLES:
            return None
        self._stats["MEAS_ANGLES:resynchronised"] += 1
        self._pair_offset, self._pair_vote = offset, (-1, 0)
        return candidates[0]

    def write(self, cycle: int, command: tuple[float, float]) -> None:
        """CMD armed with ``command``; its Cycle is the last SYNC's (the one it answers), whatever ``cycle`` says."""
        u_t, u_m = command
        if not (math.isfinite(u_t) and math.isfinite(u_m)):
            self._stats["non_finite_command"] += 1
            u_t = u_m = 0.0
        lim = self.v_lim
        self._send(
            "CMD",
            {
                "Arm": ARM_ARMED,
                "Cycle": self._sync_tag,
                "VoltageTail": min(lim, max(-lim, u_t)),
                "VoltageMain": min(lim, max(-lim, u_m)),
            },
        )

    def idle(self, cycle: int) -> None:
        self._heartbeat(NMT_OPERATIONAL)
        self._send("CMD", {"Arm": ARM_DISARMED, "Cycle": self._sync_tag, "VoltageTail": 0.0, "VoltageMain": 0.0})

    def close(self) -> None:
        try:
            self._send("CMD", {"Arm": ARM_DISARMED, "Cycle": self._sync_tag, "VoltageTail": 0.0, "VoltageMain": 0.0})
            self._heartbeat(NMT_STOPPED, force=True)
        finally:
            self._stop_heartbeats()
            self.bus.shutdown()
