"""The TRMS plant emulator acting as the CAN I/O node; run as its own process.

Modes (``emulator.mode``):

* ``lockstep``: the plant advances exactly one Ts per SYNC, with the same plant, noise
  sequence and actuation delay as the in-process ``sim`` backend, so trials are
  deterministic and run as fast as the bus allows.
* ``realtime``: the plant is integrated on the wall clock at ``plant.integration_rate_hz``
  under a zero-order hold on the last command; SYNC samples the state at its arrival.

The node zeroes both voltages by itself when valid commands stop for NodeTimeoutCycles
(DBC, 3 = 30 ms at 100 Hz), reports it, and stays at zero until re-armed (a Disarmed
command, then Armed, or a new trial). Events go to stdout as JSON lines.
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from typing import TextIO

import numpy as np

from trms_rt.config import Config
from trms_rt.emulator.faults import FaultInjector
from trms_rt.errors import PlantDiverged
from trms_rt.protocol.codec import (
    ARM_ARMED,
    ARM_DISARMED,
    ARM_ESTOP,
    CMD_MAX_LOST,
    FLAG_COMMAND_REJECTED,
    FLAG_TIMEOUT_ZEROED,
    NMT_BOOTUP,
    NMT_OPERATIONAL,
    NMT_PREOPERATIONAL,
    NODE_ARMED,
    NODE_FAULT,
    NODE_READY,
    NODE_TIMEOUT_ZEROED,
    Protocol,
    frame_rejection,
    heartbeat_slot,
)
from trms_rt.protocol.e2e import COUNTER_MODULO, E2EState, e2e_check, next_counter, protect
from trms_rt.signals import Measurement
from trms_rt.sim.rig import SimulatedRig

TIMING_ROWS = 1 << 18  # ≈ 44 min of SYNCs at 100 Hz; older rows are overwritten


class IoNode:
    """Emulated I/O node + rig on one python-can bus.

    ``timing`` holds one row per SYNC, ``(trial, cycle, received_ns, answered_ns)`` on
    CLOCK_MONOTONIC (shared by every process of the machine, so a bench can join it with the
    controller's SYNC times); a ring of :data:`TIMING_ROWS` rows.
    """

    def __init__(self, cfg: Config, bus, protocol: Protocol, mode: str | None = None, events: TextIO | None = None):
        import can

        self._can = can
        self.cfg, self.bus, self.proto = cfg, bus, protocol
        self.mode = mode or cfg.emulator.mode
        self.events = events or sys.stdout
        self.ts = cfg.control.sample_time_s
        self.rig = SimulatedRig(cfg)  # the same plant, noise and delay as the in-process `sim` backend
        self.plant_fault: str | None = None  # why the simulated rig stopped (it diverged); cleared by EMU_RESET
        pose = cfg.trial.initial_angles_rad
        self._last_measurement = Measurement(pose[0], pose[1], 0.0, 0.0)
        self.timeout_cycles = protocol.node_timeout_cycles
        self.faults = FaultInjector(cfg.emulator.faults, seed=cfg.plant.seed)
        self.ids = {f.frame_id: n for n, f in protocol.frames.items()}
        self.boot_count = 0
        self._boot()
        self.stats: dict[str, int] = {}
        self._held: list[tuple[float, str, bytes]] = []  # delayed frames
        self._reordered: list[tuple[int, str, bytes]] = []  # (cycle, kind, frame): sent after that cycle's frame
        self._last_hb = 0.0
        self._silence = range(0)  # SYNC cycles in which the node sends nothing (a silence fault)
        self._deaf = False  # commands are ignored while a "deaf" fault is active (judged at each SYNC)
        self._reject_next = False  # a "reject_next" fault is active: the valid CMD after a rejected one goes too
        self._no_boot_latch = False
        self._cmd_max_lost = CMD_MAX_LOST
        self._swallow = False
        self.running = True
        self.trial = 0
        self.timing = np.zeros((TIMING_ROWS, 4), dtype=np.int64)
        self.timing_rows = 0  # rows written so far (the ring holds the last TIMING_ROWS)
        self._rx_ns = 0
        self._last_sync_wall = time.monotonic()
        self.hold_collections = False  # realtime setup: no garbage collection while a trial runs

    # ------------------------------------------------------------------ state

    def _boot(self) -> None:
        self.tx = dict.fromkeys(self.proto.frames, 0)
        self.cmd_e2e = E2EState()
        self.armed = False
        self.zeroed_by_timeout = False
        self.needs_disarm = True  # a node that (re)booted arms only after a Disarmed command, like after a timeout
        self.seen_disarm = False
        self.node_state = NODE_READY
        self.flags = 0
        self.rig.zero()
        self.last_cmd_wall: float | None = None
        self.syncs_since_cmd = 0
        self.nmt = NMT_BOOTUP

    def event(self, name: str, **fields) -> None:
        self.events.write(json.dumps({"event": name, "wall": time.time(), **fields}) + "\n")
        self.events.flush()

    def _zero(self, why: str, since_s: float | None = None) -> None:
        self.rig.zero()
        if self.armed:
            self.armed = False
            self.zeroed_by_timeout = why == "timeout"
            self.node_state = NODE_TIMEOUT_ZEROED if why == "timeout" else NODE_READY
            self.flags |= FLAG_TIMEOUT_ZEROED if why == "timeout" else 0
            self.event("outputs_zeroed", why=why, since_last_command_ms=None if since_s is None else since_s * 1e3)

    # ------------------------------------------------------------------ sending

    def _send_raw(self, name: str, data: bytes) -> None:
        msg = self._can.Message(arbitration_id=self.proto.frames[name].frame_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.01)
        except self._can.CanError:
            self.stats["send_failed"] = self.stats.get("send_failed", 0) + 1

    def _emit(self, name: str, values: dict, cycle: int) -> None:
        faults = self.faults.active(cycle, name)
        self._report_random(faults, name, cycle)
        kinds = {f.kind for f in faults}
        if cycle in self._silence:
            return
        counter = self.tx[name]
        self.tx[name] = next_counter(counter)
        if "stale_counter" in kinds:
            counter = (counter - 1) % COUNTER_MODULO  # a stuck alive counter: repeats the previous frame's value once
        if "drop" in kinds:
            return  # lost on the wire: the node did send it, so its counter is used up
        try:
            data = bytearray(self.proto.encode(name, values, counter))
        except ValueError:  # the rig left the DBC range: saturated at it, never wrapped (docs/protocol.md 1.1)
            data = bytearray(self.proto.encode(name, self._saturated(name, values), counter))
            self.stats["value_out_of_range"] = self.stats.get("value_out_of_range", 0) + 1
        if name == "MEAS_ANGLES" and kinds & {"bad_value", "nan_value"}:
            raw = 0x7FFFFF if "bad_value" in kinds else 0x800000  # max count / invalid marker
            data[2:5] = raw.to_bytes(3, "little")
            protect(data, self.proto.frames[name].data_id or 0)
        if "corrupt_crc" in kinds:
            data[0] ^= 0x5A
        frame = bytes(data)
        delay = next((f.delay_s for f in faults if f.kind == "delay"), None)
        if delay is not None:
            due = time.perf_counter() + delay if self.mode == "realtime" else cycle + 1
            self._held.append((due, name, frame))
            return
        if "reorder" in kinds:
            self._reordered.append((cycle + 1, name, frame))  # goes out after the next cycle's frame of its kind
            return
        self._send_raw(name, frame)
        if "duplicate" in kinds:
            self._send_raw(name, frame)

    def _saturated(self, name: str, values: dict) -> dict:
        """``values`` held within the frame's DBC ranges (a value that is not a number: 0)."""
        ranges = self.proto.frames[name].ranges
        out = {}
        for k, v in values.items():
            lo, hi = ranges[k]
            out[k] = min(max(float(v), lo), hi) if math.isfinite(float(v)) else 0.0
        return out

    def _flush_reordered(self, cycle: int) -> None:
        """Reordered frames due by ``cycle``: out after this cycle's angles frame, so they arrive out of order."""
        due = [r for r in self._reordered if r[0] <= cycle]
        self._reordered = [r for r in self._reordered if r[0] > cycle]
        for _, name, data in due:
            self._send_raw(name, data)

    def _flush_held(self, now_wall: float, cycle: int) -> None:
        keep = []
        for due, name, data in self._held:
            ready = (now_wall >= due) if self.mode == "realtime" and isinstance(due, float) else cycle >= due
            if ready:
                self._send_raw(name, data)
            else:
                keep.append((due, name, data))
        self._held = keep

    def heartbeat(self, force: bool = False, cycle: int = -1) -> None:
        now = time.monotonic()
        period = self.cfg.emulator.heartbeat_period_s
        if force or now >= self._last_hb + period:
            self._last_hb = heartbeat_slot(self._last_hb, now, period)
            self._emit("HB_IONODE", {"State": self.nmt, "BootCount": self.boot_count & 0xFF}, cycle)
            if self.nmt == NMT_BOOTUP:
                self.nmt = NMT_PREOPERATIONAL

    # ------------------------------------------------------------------ plant

    def _report_random(self, faults: list, frame: str, cycle: int) -> None:
        # random faults (a soak) are announced one by one, so each can be matched with its detection
        for f in faults:
            if f.probability > 0:
                self.event("fault_injected", kind=f.kind, frame=frame, cycle=cycle)

    def on_sync(self, cycle: int) -> None:
        now = time.perf_counter()
        sync_faults = self.faults.active(cycle, "SYNC")
        self._report_random(sync_faults, "SYNC", cycle)
        for f in sync_faults:
            if f.kind == "silence":
                self._silence = range(cycle, cycle + f.count)
            if f.kind == "reboot" and cycle == f.at_cycle:
                self.reboot()
        kinds = {f.kind for f in sync_faults}
        self._deaf = "deaf" in kinds
        self._reject_next = "reject_next" in kinds
        # the faulty nodes of the rules docs/protocol.md 1.1 added (node-check must catch each)
        self.timeout_cycles = self.proto.node_timeout_cycles - ("early_timeout" in kinds)
        self._no_boot_latch = "no_boot_latch" in kinds
        self._cmd_max_lost = COUNTER_MODULO - 2 if "counter_lax" in kinds else CMD_MAX_LOST
        try:
            m = self._measure(now)
        except PlantDiverged as exc:
            m = self._plant_diverged(exc)
        self._flush_held(now, cycle)
        self._emit("MEAS_ANGLES", {"NodeState": self.node_state, "Yaw": m.yaw, "Pitch": m.pitch}, cycle)
        self._flush_reordered(cycle)
        self._emit(
            "MEAS_ROTOR",
            {
                "Flags": self.flags,
                "Cycle": cycle & 0xFFFF,
                "OmegaTail": max(-600.0, min(600.0, m.omega_tail)),
                "OmegaMain": max(-400.0, min(400.0, m.omega_main)),
            },
            cycle,
        )
        row = self.timing[self.timing_rows % TIMING_ROWS]
        row[0], row[1], row[2], row[3] = self.trial, cycle, self._rx_ns, time.monotonic_ns()
        self.timing_rows += 1
        self._last_sync_wall = time.monotonic()

    def _measure(self, now: float) -> Measurement:
        if self.plant_fault is not None:  # the rig's state is not finite: report where it last was
            return self._last_measurement
        if self.mode == "lockstep":
            m = self.rig.step()  # the timeout below zeroes from the next period on, as a real node's would
            self.syncs_since_cmd += 1
            if self.armed and self.syncs_since_cmd > self.timeout_cycles:
                self._zero("timeout", self.syncs_since_cmd * self.ts)
        else:
            self.rig.run_until(now)
            m = self.rig.sample()
        self._last_measurement = m
        return m

    def _plant_diverged(self, exc: PlantDiverged) -> Measurement:
        """The simulated rig left the finite numbers: outputs zeroed and the node in Fault until EMU_RESET."""
        self._zero("fault")
        self.node_state = NODE_FAULT
        self.plant_fault = str(exc)
        self.event("plant_diverged", reason=self.plant_fault)
        # the events may go nowhere (`trms-rt hil`); the launcher shows the node's stderr
        sys.stderr.write(f"trms-rt emulate: {self.plant_fault}; outputs zeroed, node in Fault until EMU_RESET\n")
        return self._last_measurement

    @staticmethod
    def _refused(status, d) -> str | None:
        """Why a CMD is not valid (docs/protocol.md, "The node's CMD check"), or None."""
        if not status.usable:
            return status.value
        v = d.values
        if not (d.in_range and all(math.isfinite(v[k]) for k in ("VoltageTail", "VoltageMain"))):
            return "out_of_range"
        if int(v["Arm"]) not in (ARM_DISARMED, ARM_ARMED, ARM_ESTOP):
            return "reserved_arm"
        return None

    def on_command(self, d) -> None:
        if self._deaf:
            self.stats["cmd_ignored_deaf"] = self.stats.get("cmd_ignored_deaf", 0) + 1
            return
        self.cmd_e2e, status, _ = e2e_check(self.cmd_e2e, d.counter, d.crc_ok, self._cmd_max_lost)
        v = d.values
        why = self._refused(status, d)
        if why is None and self._swallow:  # the faulty node: the valid command after a rejected one goes too
            self._swallow = False
            self.stats["cmd_rejected_after_rejected"] = self.stats.get("cmd_rejected_after_rejected", 0) + 1
            return
        if why is not None:
            self._swallow = self._reject_next
            self.flags |= FLAG_COMMAND_REJECTED
            self.stats[f"cmd_{why}"] = self.stats.get(f"cmd_{why}", 0) + 1
            if why == "reserved_arm":
                self._zero("estop")  # Arm 3 (1.1): rejected, and read the safe way, as an e-stop
            return
        self.flags &= ~FLAG_COMMAND_REJECTED
        if self.mode == "realtime":
            self.rig.run_until(time.perf_counter())
        arm = int(v["Arm"])
        if arm == ARM_DISARMED:
            self.seen_disarm = True
            self.nmt = NMT_OPERATIONAL  # 1.1: operational from the first Disarmed CMD after boot (the latch released)
            self._zero("disarmed")
            self.last_cmd_wall, self.syncs_since_cmd = time.perf_counter(), 0
            return
        if arm != ARM_ARMED:
            self._zero("estop")
            return
        if self.plant_fault is not None:
            self.stats["arm_refused_fault"] = self.stats.get("arm_refused_fault", 0) + 1
            return  # the rig is gone: nothing to drive until EMU_RESET starts it again
        if not self.armed:
            latched = self.zeroed_by_timeout or (self.needs_disarm and not self._no_boot_latch)
            if latched and not self.seen_disarm:
                self.stats["arm_refused_needs_disarm"] = self.stats.get("arm_refused_needs_disarm", 0) + 1
                return  # no silent re-enable after a timeout or a reboot: needs Disarmed, then Armed
            self.armed, self.zeroed_by_timeout, self.seen_disarm, self.needs_disarm = True, False, False, False
            self.node_state, self.nmt = NODE_ARMED, NMT_OPERATIONAL
            self.flags &= ~FLAG_TIMEOUT_ZEROED
            self.event("armed")
        self.rig.apply(
            (float(v["VoltageTail"]), float(v["VoltageMain"])), time.perf_counter() if self.mode == "realtime" else None
        )
        self.last_cmd_wall, self.syncs_since_cmd = time.perf_counter(), 0

    def on_reset(self, d) -> None:
        keep = bool(d.values["KeepState"])
        self.rig.reset(
            None if keep else (d.values["Yaw"], d.values["Pitch"]),
            time.perf_counter() if self.mode == "realtime" else None,
        )
        self.armed = self.zeroed_by_timeout = False
        self.node_state = NODE_READY
        self.flags = 0
        self.last_cmd_wall, self.syncs_since_cmd = None, 0
        self.trial = int(d.values["Trial"])
        if keep and self.plant_fault is not None:
            self.node_state = NODE_FAULT  # kept state is the diverged one: still nothing to drive
        else:
            self.plant_fault = None
        if self.hold_collections:
            gc.collect()  # between trials, where a pause costs nothing
        self.event("trial_reset", trial=int(d.values["Trial"]), keep_state=keep)
        if "EMU_RESET_ACK" in self.proto.frames:  # the reset is applied: the next SYNC measures this pose
            st = self.rig.state
            pose = {"Yaw": max(-3.2, min(3.2, st.yaw)), "Pitch": max(-1.6, min(1.6, st.pitch))}
            self._send_raw(
                "EMU_RESET_ACK",
                self.proto.encode("EMU_RESET_ACK", {**pose, "Trial": int(d.values["Trial"]), "KeepState": int(keep)}),
            )

    def reboot(self) -> None:
        self.boot_count += 1
        self._boot()
        self.heartbeat(force=True)  # the boot-up heartbeat at once, as a CANopen node announces its boot
        self.event("reboot", boot_count=self.boot_count)
        self.heartbeat(force=True)

    # ------------------------------------------------------------------ loop

    def step(self, timeout_s: float) -> None:
        """Handle at most one frame, then the periodic duties (heartbeat, command timeout)."""
        if self.mode == "realtime" and self.armed and self.last_cmd_wall is not None:
            # wake at the command deadline itself, not up to one poll period after it
            due_s = self.last_cmd_wall + self.timeout_cycles * self.ts - time.perf_counter()
            timeout_s = max(0.0, min(timeout_s, due_s))
        msg = self.bus.recv(timeout_s)
        self._rx_ns = time.monotonic_ns()
        if msg is not None and frame_rejection(msg) is not None:  # not a frame of the protocol
            self.stats["rx_ignored"] = self.stats.get("rx_ignored", 0) + 1
            msg = None
        if msg is not None:
            name = self.ids.get(msg.arbitration_id)
            if name in ("SYNC", "CMD", "EMU_RESET"):
                d = self.proto.decode(msg.arbitration_id, msg.data)
                if d is not None:
                    if name == "SYNC":
                        self.on_sync(int(d.values["Cycle"]))
                    elif name == "CMD":
                        self.on_command(d)
                    else:
                        self.on_reset(d)
        if (
            self.hold_collections
            and msg is None
            and time.monotonic() - self._last_sync_wall > 0.5
            and gc.get_count()[0] > 1000
        ):
            gc.collect()  # no SYNC for 0.5 s: the controller is not running a trial
        if self.mode == "realtime":
            now = time.perf_counter()
            # like firmware serving its CAN interrupt first: frames already queued are handled before
            # the timeout is judged, so a stall of this process is not mistaken for a silent controller
            if (
                msg is None
                and self.armed
                and self.last_cmd_wall is not None
                and now - self.last_cmd_wall >= self.timeout_cycles * self.ts
            ):
                self._zero("timeout", now - self.last_cmd_wall)
            self._flush_held(now, -1)
        self.heartbeat(cycle=self.rig.k)

    def run(self, max_seconds: float | None = None) -> None:
        self.heartbeat(force=True)
        self.event("boot", mode=self.mode, boot_count=self.boot_count)
        end = None if max_seconds is None else time.monotonic() + max_seconds
        while self.running and (end is None or time.monotonic() < end):
            self.step(0.001 if self.mode == "realtime" else 0.05)
        self.event("stopped", stats=self.stats, faults_injected=self.faults.injected, timing=self.timing_summary())

    def timing_rows_in_order(self) -> np.ndarray:
        """The recorded ``(trial, cycle, received_ns, answered_ns)`` rows, oldest first, shape (n, 4)."""
        n = self.timing_rows
        if n <= TIMING_ROWS:
            return self.timing[:n].copy()
        k = n % TIMING_ROWS
        return np.concatenate([self.timing[k:], self.timing[:k]])

    def timing_summary(self) -> dict:
        """SYNC received → answered, and SYNC inter-arrival, in ms (p50/p99/max)."""
        rows = self.timing_rows_in_order()
        if len(rows) < 2:
            return {}
        answer = (rows[:, 3] - rows[:, 2]) / 1e6
        gaps = np.diff(rows[:, 2]) / 1e6
        gaps = gaps[np.diff(rows[:, 1]) == 1]  # within a trial
        pct = lambda x: (
            {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}
            if len(x)
            else {}
        )
        return {"syncs": len(rows), "answer_ms": pct(answer), "sync_interval_ms": pct(gaps)}
