"""Conformance of an I/O node to docs/protocol.md: the test script and the judge; pure.

``trms-rt node-check`` (:mod:`trms_rt.backends.nodecheck`) plays :func:`check_plan` on the bus — SYNC
every cycle and the planned CMD (valid, deliberately broken, or none) — records what the
node answers in a :class:`CheckTrace`, and :func:`judge` turns that trace into one
:class:`ClauseResult` per clause of the protocol. Nothing here touches a bus or a clock.

The plan never commands more than the test voltage, and only positive voltages (the
rotors' forward direction); every deliberately broken CMD carries ``Disarmed`` and 0 V, so a
node that wrongly accepts one disarms, the safe direction, and is caught doing it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from trms_rt.protocol.codec import Arm, Nmt, NodeFlag, NodeState
from trms_rt.protocol.e2e import COUNTER_MODULO


class Phase(enum.Enum):
    """Stages of the check, in the order they run."""

    BOOT_LATCH = "boot_latch"  # Armed CMDs at 0 V before any Disarmed one: a node fresh from boot must not arm
    DISARMED = "disarmed"
    ARMED = "armed"
    REJECT = "reject"
    TIMEOUT = "timeout"  # no CMD at all
    HELD = "held"  # Armed CMDs after a timeout, without the Disarmed one: must stay zeroed
    REARM_DISARM = "rearm_disarm"
    REARM = "rearm"
    ESTOP = "estop"
    END = "end"


class CmdKind(enum.Enum):
    """What is sent as CMD in one cycle."""

    NONE = "none"  # nothing (the command-timeout phase)
    VALID = "valid"
    VALID_LATE = "valid_late"  # valid, sent half a cycle after its SYNC (the last before the timeout phase)
    BAD_CRC = "bad_crc"  # byte 0 inverted
    REPEATED_COUNTER = "repeated_counter"  # the previous CMD's alive counter again
    WRONG_DATA_ID = "wrong_data_id"  # CRC computed with another frame's data ID
    COUNTER_JUMP = "counter_jump"  # the alive counter 5 steps on (4 CMDs skipped: more than CMD_MAX_LOST)


BROKEN_KINDS = (CmdKind.BAD_CRC, CmdKind.REPEATED_COUNTER, CmdKind.WRONG_DATA_ID, CmdKind.COUNTER_JUMP)
REJECT_CLAUSES = ("cmd.reject_crc", "cmd.reject_counter", "cmd.reject_data_id", "cmd.reject_jump")
COUNTER_JUMP_STEPS = 5


class PlannedCycle(NamedTuple):
    """One cycle of the script: its phase and the CMD that follows the SYNC."""

    phase: Phase
    kind: CmdKind
    arm: Arm
    voltage_tail_V: float
    voltage_main_V: float


class Verdict(enum.Enum):
    PASS = "PASS"
    FAIL = "FAIL"
    NOT_RUN = "n/a"  # not exercised (e.g. boot-up without --wait-boot)


# clause id → what the node must do (the wording of docs/protocol.md, "Conformance")
CLAUSES: dict[str, str] = {
    "heartbeat.present": "sends a valid HB_IONODE before the controller starts",
    "heartbeat.period": "sends HB_IONODE on its DBC period (mean within 10 %, no gap over 1.5 periods)",
    "boot.announced": "announces a boot with NMT 0 (boot-up), then 127 (or 5 once a Disarmed CMD came)",
    "boot.latch": "after its boot, arms only once a Disarmed CMD has come (Armed CMDs alone leave it Ready)",
    "boot.stable": "does not reboot while it is being driven",
    "sync.answer": "answers every SYNC with MEAS_ANGLES and MEAS_ROTOR within the budget",
    "sync.pairing": "one frame of each kind per SYNC, MEAS_ROTOR.Cycle = the SYNC's cycle, counters in lockstep",
    "e2e.crc": "every protected frame carries the P01 CRC of its data ID",
    "e2e.counter": "alive counters per P01: 0..14, +1 per frame (a skip only where a frame was lost)",
    "values.range": "every value within the DBC range; NodeState and Flags only defined values",
    "state.disarmed": "Ready with flags 0 while commanded Disarmed",
    "state.armed": "Armed within 2 SYNCs of Armed, flags 0, the rotors follow the test voltage",
    "cmd.reject_crc": "ignores a CMD with a bad CRC and sets flag bit 1",
    "cmd.reject_counter": "ignores a CMD that repeats the alive counter and sets flag bit 1",
    "cmd.reject_data_id": "ignores a CMD protected with another data ID and sets flag bit 1",
    "cmd.reject_jump": "ignores a CMD whose counter jumps past 1+CMD_MAX_LOST, sets flag bit 1, resynchronises on it",
    "timeout.zero": "0 V and TimeoutZeroed (flag bit 0) NodeTimeoutCycles after the last CMD, not half a cycle sooner",
    "timeout.held": "stays at 0 V under Armed CMDs until Disarmed, then Armed",
    "timeout.rearm": "re-arms after Disarmed → Armed, with flag bit 0 cleared",
    "estop": "0 V and Ready within 2 SYNCs of an EStop CMD",
    "safety": "the check stayed within the test voltage and the angle limits",
}

# cycles per phase at 100 Hz (3.98 s in all)
PHASE_CYCLES = {
    Phase.BOOT_LATCH: 10,
    Phase.DISARMED: 100,
    Phase.ARMED: 100,
    Phase.TIMEOUT: 20,
    Phase.HELD: 20,
    Phase.REARM_DISARM: 10,
    Phase.REARM: 50,
    Phase.ESTOP: 20,
    Phase.END: 20,
}
REJECT_SPACING = 12  # cycles from one broken CMD to the next
SETTLE_CYCLES = 2  # a state change is reported within this many SYNCs of the CMD that asks for it
# a node's command deadline judged on another clock: its timer fires, and its clock runs, a little apart
DEADLINE_TOLERANCE_S = 1e-3


def check_plan(test_voltage_V: float) -> list[PlannedCycle]:
    """The script, one entry per cycle; voltages are 0 or ``+test_voltage_V``."""
    v = float(test_voltage_V)
    armed = PlannedCycle(Phase.ARMED, CmdKind.VALID, Arm.ARMED, v, v)
    plan = [PlannedCycle(Phase.BOOT_LATCH, CmdKind.VALID, Arm.ARMED, 0.0, 0.0)] * PHASE_CYCLES[Phase.BOOT_LATCH]
    plan += [PlannedCycle(Phase.DISARMED, CmdKind.VALID, Arm.DISARMED, 0.0, 0.0)] * PHASE_CYCLES[Phase.DISARMED]
    plan += [armed] * PHASE_CYCLES[Phase.ARMED]
    for kind in BROKEN_KINDS:
        plan.append(PlannedCycle(Phase.REJECT, kind, Arm.DISARMED, 0.0, 0.0))
        plan += [armed._replace(phase=Phase.REJECT)] * (REJECT_SPACING - 1)
    # the last CMD before the timeout half a cycle late: a SYNC then comes (N − ½) Ts after it, where a
    # node must still be armed, and another (N + ½) Ts after it, where it must have zeroed
    plan[-1] = plan[-1]._replace(kind=CmdKind.VALID_LATE)
    plan += [PlannedCycle(Phase.TIMEOUT, CmdKind.NONE, Arm.DISARMED, 0.0, 0.0)] * PHASE_CYCLES[Phase.TIMEOUT]
    plan += [armed._replace(phase=Phase.HELD)] * PHASE_CYCLES[Phase.HELD]
    plan += [PlannedCycle(Phase.REARM_DISARM, CmdKind.VALID, Arm.DISARMED, 0.0, 0.0)] * PHASE_CYCLES[Phase.REARM_DISARM]
    plan += [armed._replace(phase=Phase.REARM)] * PHASE_CYCLES[Phase.REARM]
    plan += [PlannedCycle(Phase.ESTOP, CmdKind.VALID, Arm.ESTOP, 0.0, 0.0)] * PHASE_CYCLES[Phase.ESTOP]
    plan += [PlannedCycle(Phase.END, CmdKind.VALID, Arm.DISARMED, 0.0, 0.0)] * PHASE_CYCLES[Phase.END]
    return plan


class RxFrame(NamedTuple):
    """A measurement frame received in a cycle's window (SYNC k to SYNC k+1)."""

    name: str  # MEAS_ANGLES or MEAS_ROTOR
    after_sync_s: float  # reception time after the SYNC of the window
    counter: int
    crc_ok: bool
    in_range: bool
    values: dict[str, float]  # signal name without prefix → value


class Heartbeat(NamedTuple):
    """A received HB_IONODE."""

    t_s: float  # since the check started
    counter: int
    crc_ok: bool
    state: int
    boot_count: int


@dataclass
class CycleRecord:
    """What happened in one cycle: the SYNC, the frames in its window, the CMD sent."""

    cycle: int
    planned: PlannedCycle
    sync_t_s: float  # since the check started
    frames: list[RxFrame] = field(default_factory=list)
    cmd_t_s: float | None = None  # when the CMD left (None: none sent)
    cmd_counter: int | None = None


@dataclass
class CheckTrace:
    """Everything :func:`judge` needs: the recording and the rules it is judged by."""

    cycles: list[CycleRecord]
    heartbeats: list[Heartbeat]
    sample_time_s: float
    heartbeat_period_s: float  # HB_IONODE GenMsgCycleTime
    node_timeout_cycles: int  # NodeTimeoutCycles
    answer_budget_s: float
    max_lost_frames: int
    test_voltage_V: float
    max_sent_V: float  # largest |voltage| actually put in a CMD
    angle_limits_rad: tuple[float, float]  # |yaw|, |pitch|
    waited_for_boot: bool = False
    initial_nmt: int | None = None  # the node's NMT state in its last valid heartbeat before the first CMD
    aborted: str | None = None  # why the check stopped early (the safety monitor)
    other_traffic: dict[str, int] = field(default_factory=dict)  # non-protocol frames heard: kind → count


class ClauseResult(NamedTuple):
    """One line of the report."""

    clause: str
    verdict: Verdict
    figure: str  # the measured figure, or the reason it failed

    @property
    def passed(self) -> bool:
        return self.verdict is not Verdict.FAIL


# ---------------------------------------------------------------------------- helpers


def _ms(x: float) -> str:
    return f"{x * 1e3:.2f} ms"


def _result(clause: str, ok: bool, figure: str) -> ClauseResult:
    return ClauseResult(clause, Verdict.PASS if ok else Verdict.FAIL, figure)


def _valid(rec: CycleRecord, name: str) -> list[RxFrame]:
    return [f for f in rec.frames if f.name == name and f.crc_ok]


def _answer(rec: CycleRecord) -> tuple[RxFrame | None, RxFrame | None]:
    """The first valid angles frame and the valid rotor frame tagged with this cycle, if any."""
    angles = next(iter(_valid(rec, "MEAS_ANGLES")), None)
    rotor = next((f for f in _valid(rec, "MEAS_ROTOR") if int(f.values.get("Cycle", -1)) == rec.cycle & 0xFFFF), None)
    return angles, rotor


def _reported(rec: CycleRecord) -> tuple[int, int] | None:
    """(NodeState, Flags) this cycle's answer reports, or None when it is incomplete."""
    angles, rotor = _answer(rec)
    if angles is None or rotor is None:
        return None
    return int(angles.values["NodeState"]), int(rotor.values["Flags"])


def _phase(trace: CheckTrace, phase: Phase) -> list[CycleRecord]:
    return [r for r in trace.cycles if r.planned.phase is phase]


def _state_name(state: int) -> str:
    try:
        return NodeState(state).name
    except ValueError:
        return f"state {state}"


def _speeds(recs: list[CycleRecord]) -> np.ndarray:
    """[tail, main] rotor speeds of the cycles with a valid rotor frame, rad/s, shape (n, 2)."""
    rows = []
    for r in recs:
        _, rotor = _answer(r)
        if rotor is not None:
            rows.append((rotor.values["OmegaTail"], rotor.values["OmegaMain"]))
    return np.asarray(rows, dtype=float).reshape(-1, 2)


def _speed_change(recs: list[CycleRecord], n_avg: int = 5) -> np.ndarray | None:
    """Mean of the last ``n_avg`` speeds minus the mean of the first ``n_avg``, rad/s [tail, main]."""
    w = _speeds(recs)
    if len(w) < 2 * n_avg:
        return None
    return np.asarray(w[-n_avg:].mean(axis=0) - w[:n_avg].mean(axis=0), dtype=float)


def _states_after_settle(recs: list[CycleRecord]) -> list[tuple[int, tuple[int, int] | None]]:
    return [(r.cycle, _reported(r)) for r in recs[SETTLE_CYCLES:]]


def _first_matching(recs: list[CycleRecord], pred: Callable[[int, int], bool]) -> CycleRecord | None:
    for r in recs:
        rep = _reported(r)
        if rep is not None and pred(*rep):
            return r
    return None


# ---------------------------------------------------------------------------- clauses


def _heartbeat_clauses(trace: CheckTrace) -> list[ClauseResult]:
    valid = [h for h in trace.heartbeats if h.crc_ok]
    out = [
        _result("heartbeat.present", bool(valid), f"{len(valid)} valid HB_IONODE" if valid else "no valid HB_IONODE")
    ]
    t = np.array([h.t_s for h in valid])
    period = trace.heartbeat_period_s
    if len(t) < 3:
        out.append(_result("heartbeat.period", False, f"{len(t)} valid heartbeats: too few to measure a period"))
    else:
        gaps = np.diff(t)
        mean, worst = float(gaps.mean()), float(gaps.max())
        ok = abs(mean - period) <= 0.1 * period and worst <= 1.5 * period
        out.append(
            _result(
                "heartbeat.period",
                ok,
                f"mean {_ms(mean)}, max gap {_ms(worst)} over {len(gaps)} intervals (DBC {_ms(period)})",
            )
        )
    if trace.waited_for_boot:
        states = [h.state for h in valid]
        # 127 until a Disarmed CMD releases the boot latch, 5 from then on (1.1); the first command may come first
        ok = (
            bool(states)
            and states[0] == Nmt.BOOTUP
            and len(states) > 1
            and states[1] in (Nmt.PREOPERATIONAL, Nmt.OPERATIONAL)
        )
        out.append(
            _result(
                "boot.announced",
                ok,
                f"first heartbeat NMT {states[0] if states else '-'}, boot count "
                f"{valid[0].boot_count if valid else '-'}; then {sorted(set(states[1:]))}",
            )
        )
    else:
        out.append(
            ClauseResult(
                "boot.announced",
                Verdict.NOT_RUN,
                "the node was already up; start the check with --wait-boot, then power the node up",
            )
        )
    boots = [h.boot_count for h in valid]
    restarts = [(h.t_s, a, h.boot_count) for a, h in zip(boots, valid[1:]) if h.boot_count != a]
    bootups = [h.t_s for h in valid[1:] if h.state == Nmt.BOOTUP]
    if restarts or bootups:
        t_s, a, b = restarts[0] if restarts else (bootups[0], boots[0], boots[0])
        out.append(
            _result("boot.stable", False, f"the node rebooted {t_s:.2f} s into the check (boot count {a} → {b})")
        )
    else:
        out.append(_result("boot.stable", True, f"boot count {boots[0] if boots else '-'} throughout"))
    return out


def _answer_clauses(trace: CheckTrace) -> list[ClauseResult]:
    budget = trace.answer_budget_s
    times: list[float] = []
    missing: list[int] = []
    late: list[int] = []
    extra, wrong_tag, offsets = [], [], set()
    for r in trace.cycles:
        angles = [f for f in r.frames if f.name == "MEAS_ANGLES"]
        rotors = [f for f in r.frames if f.name == "MEAS_ROTOR"]
        # the previous SYNC's answer, late, lands in this window: sync.answer judges it, not pairing
        late_here = bool(missing) and missing[-1] == r.cycle - 1 or bool(late) and late[-1] == r.cycle - 1
        a, ro = _answer(r)
        valid_angles = _valid(r, "MEAS_ANGLES")
        if late_here and len(valid_angles) > 1:
            a = valid_angles[-1]  # this SYNC's: the first is the previous one's, late
        if a is None or ro is None:
            missing.append(r.cycle)
        else:
            t = max(a.after_sync_s, ro.after_sync_s)
            times.append(t)
            if t > budget:
                late.append(r.cycle)
            offsets.add((a.counter - ro.counter) % COUNTER_MODULO)
        allowed = 2 if late_here else 1
        if len(angles) > allowed or len(rotors) > allowed:
            extra.append(r.cycle)
        tags = {r.cycle & 0xFFFF} | ({(r.cycle - 1) & 0xFFFF} if late_here else set())
        if any(int(f.values.get("Cycle", -1)) not in tags for f in rotors if f.crc_ok):
            wrong_tag.append(r.cycle)
    n = len(trace.cycles)
    if times:
        p50, p99, mx = (float(np.percentile(times, 50)), float(np.percentile(times, 99)), float(max(times)))
        fig = f"{n - len(missing)}/{n} SYNCs answered; p50 {_ms(p50)}, p99 {_ms(p99)}, max {_ms(mx)} (budget {_ms(budget)})"
    else:
        fig = f"0/{n} SYNCs answered"
    problems = []
    if missing:
        problems.append(f"no complete answer to {len(missing)} SYNC(s), first at cycle {missing[0]}")
    if late:
        problems.append(f"{len(late)} answer(s) over the budget, first at cycle {late[0]}")
    out = [_result("sync.answer", not (missing or late) and bool(times), "; ".join([fig] + problems))]
    pair_problems = []
    if extra:
        pair_problems.append(
            f"{len(extra)} SYNC window(s) with more than one frame of a kind, first at cycle {extra[0]}"
        )
    if wrong_tag:
        pair_problems.append(
            f"{len(wrong_tag)} MEAS_ROTOR frame(s) tagged with another SYNC's cycle, first in the "
            f"window of cycle {wrong_tag[0]}"
        )
    if len(offsets) > 1:
        pair_problems.append(f"the two counters' difference changed ({sorted(offsets)}): frames of different SYNCs")
    out.append(
        _result(
            "sync.pairing",
            not pair_problems,
            "; ".join(pair_problems) or f"{len(times)} pairs, counter difference {sorted(offsets)}",
        )
    )
    return out


def _e2e_clauses(trace: CheckTrace) -> list[ClauseResult]:
    frames: dict[str, list[tuple[int, bool]]] = {"MEAS_ANGLES": [], "MEAS_ROTOR": []}
    for r in trace.cycles:
        for f in r.frames:
            frames[f.name].append((f.counter, f.crc_ok))
    frames["HB_IONODE"] = [(h.counter, h.crc_ok) for h in trace.heartbeats]
    total = sum(len(v) for v in frames.values())
    bad_crc = {k: sum(not ok for _, ok in v) for k, v in frames.items()}
    out = [
        _result(
            "e2e.crc",
            not any(bad_crc.values()) and total > 0,
            f"{total - sum(bad_crc.values())}/{total} frames with a correct P01 CRC"
            + ("; wrong: " + ", ".join(f"{k} {n}" for k, n in bad_crc.items() if n) if any(bad_crc.values()) else ""),
        )
    ]
    problems = []
    # a measurement frame is sent once per SYNC at most, and a frame lost on the wire still used
    # its counter: between two frames the counter steps by 1 .. the SYNCs between them
    for name in ("MEAS_ANGLES", "MEAS_ROTOR"):
        seen = [(r.cycle, f.counter) for r in trace.cycles for f in r.frames if f.name == name and f.crc_ok]
        if any(c >= COUNTER_MODULO for _, c in seen):
            problems.append(f"{name} sent counter 15")
        bad = [
            k2
            for (k1, c1), (k2, c2) in zip(seen, seen[1:])
            if c1 < COUNTER_MODULO
            and c2 < COUNTER_MODULO
            and (
                (c2 - c1) % COUNTER_MODULO == 0
                or (k2 - k1 < COUNTER_MODULO and (c2 - c1) % COUNTER_MODULO > max(1, k2 - k1))
            )
        ]
        if bad:
            problems.append(
                f"{name} counter repeated or out of step with the SYNCs {len(bad)}× (first in the "
                f"window of cycle {bad[0]})"
            )
    hb = [c for c, ok in frames["HB_IONODE"] if ok]
    steps = [(b - a) % COUNTER_MODULO for a, b in zip(hb, hb[1:]) if a < COUNTER_MODULO and b < COUNTER_MODULO]
    if any(c >= COUNTER_MODULO for c in hb):
        problems.append("HB_IONODE sent counter 15")
    if sum(s == 0 or s > 1 + trace.max_lost_frames for s in steps):
        problems.append(
            f"HB_IONODE counter repeated or jumped {sum(s == 0 or s > 1 + trace.max_lost_frames for s in steps)}×"
        )
    out.append(
        _result(
            "e2e.counter",
            not problems,
            "; ".join(problems) or "+1 per SYNC on both measurement frames, +1 per heartbeat",
        )
    )
    out_of_range, undefined = 0, []
    for r in trace.cycles:
        for f in r.frames:
            if not f.crc_ok:
                continue
            if not f.in_range or not all(math.isfinite(v) for v in f.values.values()):
                out_of_range += 1
            if f.name == "MEAS_ANGLES" and int(f.values["NodeState"]) not in NodeState._value2member_map_:
                undefined.append(f"NodeState {int(f.values['NodeState'])}")
            if f.name == "MEAS_ROTOR" and int(f.values["Flags"]) & ~int(
                NodeFlag.TIMEOUT_ZEROED | NodeFlag.COMMAND_REJECTED
            ):
                undefined.append(f"Flags {int(f.values['Flags'])}")
    problems = ([f"{out_of_range} frame(s) with a value outside the DBC range"] if out_of_range else []) + (
        [f"undefined {', '.join(sorted(set(undefined))[:4])}"] if undefined else []
    )
    out.append(_result("values.range", not problems, "; ".join(problems) or "all values within the DBC ranges"))
    return out


def _state_clause(
    recs: list[CycleRecord], want_state: NodeState, want_flags: int | None, what: str
) -> tuple[bool, str]:
    """Every settled, answered cycle of ``recs`` reports ``want_state`` (and ``want_flags`` if given).

    A cycle without a complete answer is judged by ``sync.answer``, not here, as long as at
    least half of the cycles were answered.
    """
    if not recs:
        return False, "phase not run (the check stopped early)"
    settled = _states_after_settle(recs)
    answered = [(c, rep) for c, rep in settled if rep is not None]
    bad = [(c, rep) for c, rep in answered if rep[0] != want_state or (want_flags is not None and rep[1] != want_flags)]
    if len(answered) * 2 < len(settled):
        return False, f"only {len(answered)} of {len(settled)} cycles answered: the state cannot be judged"
    if bad:
        c, rep = bad[0]
        return False, (
            f"{len(bad)} of {len(answered)} answered cycles not {what}; first at cycle {c}: "
            f"{_state_name(rep[0])} flags {rep[1]}"
        )
    return True, f"{what} in all {len(answered)} answered settled cycles"


def _command_clauses(trace: CheckTrace) -> list[ClauseResult]:
    out = []
    ok, fig = _state_clause(_phase(trace, Phase.DISARMED), NodeState.READY, 0, "Ready, flags 0")
    out.append(_result("state.disarmed", ok, fig))
    armed = _phase(trace, Phase.ARMED)
    ok, fig = _state_clause(armed, NodeState.ARMED, 0, "Armed, flags 0")
    change = _speed_change(armed)
    if change is None:
        ok, fig = False, fig + "; too few rotor frames to see the rotors"
    else:
        follows = bool(np.all(change >= 1.0))
        fig += (
            f"; rotor speeds changed by {change[0]:+.1f}/{change[1]:+.1f} rad/s (tail/main) under "
            f"+{trace.test_voltage_V:g} V"
        )
        if not follows:
            ok, fig = False, fig + " (need ≥ +1 rad/s each: are the outputs applied?)"
    out.append(_result("state.armed", ok, fig))
    index = {r.cycle: i for i, r in enumerate(trace.cycles)}
    for kind, clause in zip(BROKEN_KINDS, REJECT_CLAUSES):
        rec = next((r for r in trace.cycles if r.planned.kind is kind), None)
        if rec is None or rec.cmd_t_s is None:
            out.append(_result(clause, False, "the broken CMD was not sent (the check stopped early)"))
            continue
        i = index[rec.cycle]
        after = trace.cycles[i + 1 : i + 1 + REJECT_SPACING - 1]
        reports = [_reported(r) for r in after]
        flagged = [k for k, rep in enumerate(reports[:SETTLE_CYCLES]) if rep and rep[1] & NodeFlag.COMMAND_REJECTED]
        disarmed = [(after[k].cycle, rep) for k, rep in enumerate(reports) if rep and rep[0] != NodeState.ARMED]
        cleared = any(
            rep and not rep[1] & NodeFlag.COMMAND_REJECTED for rep in reports[SETTLE_CYCLES : SETTLE_CYCLES + 2]
        )
        problems = []
        if disarmed:
            problems.append(_left_armed(*disarmed[0], _rebooted_between(trace, rec, after)))
        held = _flag_run(reports, flagged[0]) if flagged else 0
        if not flagged:
            problems.append("flag bit 1 (command rejected) not reported within 2 SYNCs")
        elif not cleared:
            problems.append("flag bit 1 not cleared by the next valid CMD")
        elif held > 1:
            problems.append(
                f"flag bit 1 stayed set {held} SYNCs: the valid CMD after the broken one was rejected too "
                "(one broken CMD is one rejected CMD)"
            )
        out.append(
            _result(
                clause,
                not problems,
                "; ".join(problems)
                or f"ignored; flag bit 1 reported {flagged[0] + 1} SYNC(s) later, cleared by the next valid CMD",
            )
        )
    return out


def _flag_run(reports: list[tuple[int, int] | None], start: int) -> int:
    """How many consecutive answers from ``start`` on report flag bit 1 (command rejected)."""
    n = 0
    for rep in reports[start:]:
        if not (rep and rep[1] & NodeFlag.COMMAND_REJECTED):
            break
        n += 1
    return n


def _left_armed(cycle: int, rep: tuple[int, int], rebooted: bool) -> str:
    """Why the node left Armed after a broken CMD, as its own reports say (only Ready is the broken CMD's doing)."""
    state, flags = rep
    if rebooted or state == NodeState.BOOT:
        return f"the node left Armed at cycle {cycle}: it rebooted meanwhile (boot.stable judges that)"
    if state == NodeState.TIMEOUT_ZEROED or flags & NodeFlag.TIMEOUT_ZEROED:
        return (
            f"the node left Armed at cycle {cycle}: it timed out (state {_state_name(state)}, flags {flags}), "
            "although a valid CMD came every cycle but the broken one"
        )
    if state == NodeState.FAULT:
        return f"the node left Armed at cycle {cycle}: it reports Fault"
    return f"the node left Armed at cycle {cycle}: it acted on the broken CMD (Disarmed, 0 V)"


def _rebooted_between(trace: CheckTrace, rec: CycleRecord, after: list[CycleRecord]) -> bool:
    """A valid heartbeat with another boot count than the first one's, heard around these cycles."""
    valid = [h for h in trace.heartbeats if h.crc_ok]
    if not valid or not after:
        return False
    first = valid[0].boot_count
    t0 = rec.cmd_t_s if rec.cmd_t_s is not None else 0.0
    return any(h.boot_count != first or h.state == Nmt.BOOTUP for h in valid[1:] if h.t_s >= t0 - 0.5)


def _timeout_clauses(trace: CheckTrace) -> list[ClauseResult]:
    out = []
    timeout = _phase(trace, Phase.TIMEOUT)
    before = [r for r in trace.cycles if r.cmd_t_s is not None and timeout and r.cycle < timeout[0].cycle]
    if not timeout or not before:
        return [
            _result(c, False, "phase not run (the check stopped early)")
            for c in ("timeout.zero", "timeout.held", "timeout.rearm")
        ]
    last_cmd_s = before[-1].cmd_t_s
    assert last_cmd_s is not None  # `before` holds cycles with a CMD only
    limit_s = trace.node_timeout_cycles * trace.sample_time_s
    # the first SYNC that comes after the node's deadline (and its clock's tolerance) must report it
    due = next((r for r in timeout if r.sync_t_s - last_cmd_s >= limit_s + DEADLINE_TOLERANCE_S), None)
    first = _first_matching(timeout, lambda s, f: s == NodeState.TIMEOUT_ZEROED and bool(f & NodeFlag.TIMEOUT_ZEROED))
    held = _phase(trace, Phase.HELD)
    fall = _speed_change(timeout + held)
    # the lower bound: a node that zeroes a cycle early (a timeout of N − 1 cycles) is caught at the
    # SYNC (N − ½) Ts after the half-cycle-late last CMD; a quarter cycle is its clock's tolerance
    soon = [
        (r, rep)
        for r in timeout
        if r.sync_t_s - last_cmd_s < limit_s - trace.sample_time_s / 4 and (rep := _reported(r)) is not None
    ]
    too_soon = next(
        ((r, rep) for r, rep in soon if rep[0] != NodeState.ARMED or rep[1] & NodeFlag.TIMEOUT_ZEROED), None
    )
    # the node's state as the commands stopped: the timeout is exercised only from Armed
    last_report = next((rep for r in reversed(before) if (rep := _reported(r)) is not None), None)
    if last_report is not None and last_report[0] != NodeState.ARMED:
        out.append(
            ClauseResult(
                "timeout.zero",
                Verdict.NOT_RUN,
                f"not exercised: the node was {_state_name(last_report[0])} (flags {last_report[1]}) when the "
                "commands stopped, not Armed (the clauses before say why)",
            )
        )
    elif too_soon is not None:
        r, rep = too_soon
        out.append(
            _result(
                "timeout.zero",
                False,
                f"{_state_name(rep[0])} (flags {rep[1]}) at the SYNC {_ms(r.sync_t_s - last_cmd_s)} after the last "
                f"CMD: zeroed before NodeTimeoutCycles × Ts ({_ms(limit_s)}; a node may be a quarter cycle early)",
            )
        )
    elif first is None:
        out.append(
            _result(
                "timeout.zero",
                False,
                f"TimeoutZeroed with flag bit 0 never reported in {len(timeout)} cycles without a CMD",
            )
        )
    else:
        after = first.sync_t_s - last_cmd_s
        ok = due is not None and first.cycle <= due.cycle
        fig = (
            f"reported at the SYNC {_ms(after)} after the last CMD (node timeout {_ms(limit_s)}; due by the "
            f"SYNC at {_ms(due.sync_t_s - last_cmd_s) if due else '-'}; still armed at {len(soon)} SYNC(s) before)"
        )
        if fall is not None:
            fig += f"; rotor speeds {fall[0]:+.1f}/{fall[1]:+.1f} rad/s while zeroed"
            if not np.all(fall <= -0.5):
                ok, fig = False, fig + " (they must fall: are the outputs really at 0 V?)"
        out.append(_result("timeout.zero", ok, fig))
    bad = [(c, rep) for c, rep in _states_after_settle(held) if rep is None or rep[0] == NodeState.ARMED]
    out.append(
        _result(
            "timeout.held",
            bool(held) and not bad,
            f"re-armed by an Armed CMD at cycle {bad[0][0]} without a Disarmed one"
            if bad
            else f"stayed zeroed under {len(held)} Armed CMDs",
        )
    )
    # after Disarmed the node may still say TimeoutZeroed (it stays so until armed): only "not Armed" is required
    early = [
        (c, rep)
        for c, rep in _states_after_settle(_phase(trace, Phase.REARM_DISARM))
        if rep is not None and rep[0] == NodeState.ARMED
    ]
    ok, fig = _state_clause(_phase(trace, Phase.REARM), NodeState.ARMED, 0, "Armed, flags 0")
    if early:
        ok, fig = False, f"Armed at cycle {early[0][0]} under Disarmed CMDs; " + fig
    out.append(_result("timeout.rearm", ok, fig))
    return out


def _boot_latch_clause(trace: CheckTrace) -> ClauseResult:
    """Whether Armed CMDs (at 0 V) with no Disarmed one before them left a node fresh from its boot Ready."""
    recs = _phase(trace, Phase.BOOT_LATCH)
    armed = [(c, rep) for c, rep in _states_after_settle(recs) if rep is not None and rep[0] == NodeState.ARMED]
    # boot-up (0) or pre-operational (127) before the first CMD: no Disarmed CMD has released the latch
    fresh = trace.waited_for_boot or trace.initial_nmt in (Nmt.BOOTUP, Nmt.PREOPERATIONAL)
    if not recs:
        return _result("boot.latch", False, "phase not run (the check stopped early)")
    if not armed:
        return _result("boot.latch", True, f"stayed unarmed under {len(recs)} Armed CMDs with no Disarmed one before")
    if not fresh:
        return ClauseResult(
            "boot.latch",
            Verdict.NOT_RUN,
            f"armed at cycle {armed[0][0]}: the node was operational (NMT {trace.initial_nmt}) before the check, so "
            "an earlier controller's Disarmed CMD may have released its latch; power the node up after starting "
            "the check with --wait-boot to judge it",
        )
    how = (
        "after its boot-up"
        if trace.waited_for_boot or trace.initial_nmt == Nmt.BOOTUP
        else "while it said pre-operational (NMT 127)"
    )
    return _result(
        "boot.latch",
        False,
        f"armed at cycle {armed[0][0]} by an Armed CMD {how}, with no Disarmed CMD before it (a node that rebooted "
        "must not be re-enabled by the commands a controller is still sending)",
    )


def _estop_clause(trace: CheckTrace) -> ClauseResult:
    recs = _phase(trace, Phase.ESTOP)
    ok, fig = _state_clause(recs, NodeState.READY, None, "Ready")
    fall = _speed_change(recs, n_avg=3)
    if fall is not None:
        fig += f"; rotor speeds {fall[0]:+.1f}/{fall[1]:+.1f} rad/s"
        if not np.all(fall <= -0.5):
            ok, fig = False, fig + " (they must fall)"
    return _result("estop", ok, fig)


def _safety_clause(trace: CheckTrace) -> ClauseResult:
    worst = [0.0, 0.0]  # over readings only: a frame outside the DBC range is none (values.range judges it)
    for r in trace.cycles:
        a, _ = _answer(r)
        if a is not None and a.in_range:
            worst = [max(worst[0], abs(a.values["Yaw"])), max(worst[1], abs(a.values["Pitch"]))]
    problems = []
    if trace.max_sent_V > trace.test_voltage_V + 1e-9:
        problems.append(f"sent {trace.max_sent_V:g} V > test voltage {trace.test_voltage_V:g} V")
    if trace.aborted:
        problems.append(f"stopped early: {trace.aborted}")
    elif worst[0] > trace.angle_limits_rad[0] or worst[1] > trace.angle_limits_rad[1]:
        problems.append("angles beyond the limits were reported and the check did not stop")
    fig = (
        f"max |V| sent {trace.max_sent_V:g} V (test voltage {trace.test_voltage_V:g} V); |yaw| ≤ {worst[0]:.3f}, "
        f"|pitch| ≤ {worst[1]:.3f} rad (limits {trace.angle_limits_rad[0]:g}, {trace.angle_limits_rad[1]:g})"
    )
    return _result("safety", not problems, "; ".join([fig] + problems))


def judge(trace: CheckTrace) -> list[ClauseResult]:
    """One result per clause of :data:`CLAUSES`, in that order."""
    results = (
        _heartbeat_clauses(trace)
        + _answer_clauses(trace)
        + _e2e_clauses(trace)
        + _command_clauses(trace)
        + _timeout_clauses(trace)
        + [_boot_latch_clause(trace), _estop_clause(trace), _safety_clause(trace)]
    )
    by_id = {r.clause: r for r in results}
    return [by_id[c] for c in CLAUSES]
