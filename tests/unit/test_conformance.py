"""The conformance judge against a simulated node: a conforming one passes every clause, and
each way a node can break the protocol fails the clause that names it."""

from __future__ import annotations

import dataclasses

import pytest

from trms_rt.protocol.codec import Arm, Nmt, NodeFlag, NodeState
from trms_rt.protocol.conformance import (
    BROKEN_KINDS,
    CLAUSES,
    CheckTrace,
    CmdKind,
    CycleRecord,
    Heartbeat,
    Phase,
    RxFrame,
    Verdict,
    check_plan,
    judge,
)

TS = 0.01


@dataclasses.dataclass
class Quirks:
    """Ways a node can misbehave (all False: a conforming node)."""

    accepts_broken: bool = False
    no_timeout: bool = False
    rearms_without_disarm: bool = False
    ignores_estop: bool = False
    outputs_dead: bool = False
    answer_s: float = 0.001
    counter_15: bool = False
    stuck_flag: bool = False
    reboot_at: int | None = None
    hb_period_s: float = 0.1
    early_timeout: bool = False  # its command timeout one cycle short
    no_boot_latch: bool = False  # arms on Armed CMDs after its boot without a Disarmed one
    counter_lax: bool = False  # accepts a CMD whose counter jumped past 1 + CMD_MAX_LOST


def simulate(q: Quirks = Quirks(), test_voltage: float = 0.5, timeout_cycles: int = 3) -> CheckTrace:
    """A node following (or, per ``q``, breaking) docs/protocol.md, answering the check's plan."""
    plan = check_plan(test_voltage)
    state, flags, since_cmd, need_disarm, seen_disarm = NodeState.READY, 0, 0, True, False
    omega = [0.0, 0.0]
    counter = 0
    cycles, boot = [], 0
    for k, p in enumerate(plan):
        if q.reboot_at == k:
            boot += 1
            state, flags, need_disarm, seen_disarm = NodeState.READY, 0, True, False
        # the SYNC: the timeout is judged on the node's clock, then it samples
        since_cmd += 1
        if state == NodeState.ARMED and since_cmd > timeout_cycles - q.early_timeout and not q.no_timeout:
            state, flags = NodeState.TIMEOUT_ZEROED, flags | NodeFlag.TIMEOUT_ZEROED
        volts = test_voltage if state == NodeState.ARMED and not q.outputs_dead else 0.0
        omega = [w + (volts * 200 - w) * 0.05 for w in omega]
        c = 15 if q.counter_15 and k == 200 else counter
        rec = CycleRecord(k, p, k * TS)
        rec.frames.append(
            RxFrame(
                "MEAS_ANGLES",
                q.answer_s,
                c,
                True,
                True,
                {"NodeState": int(state), "Yaw": 0.4, "Pitch": -0.5, "CRC": 0, "Counter": c},
            )
        )
        rec.frames.append(
            RxFrame(
                "MEAS_ROTOR",
                q.answer_s,
                c,
                True,
                True,
                {"Flags": int(flags), "Cycle": k, "OmegaTail": omega[0], "OmegaMain": omega[1], "CRC": 0, "Counter": c},
            )
        )
        counter = (counter + 1) % 15
        cycles.append(rec)
        if p.kind is CmdKind.NONE:
            continue
        rec.cmd_t_s, rec.cmd_counter = k * TS + (TS / 2 if p.kind is CmdKind.VALID_LATE else 0.002), 0
        lax = q.counter_lax and p.kind is CmdKind.COUNTER_JUMP
        if p.kind in BROKEN_KINDS and not (q.accepts_broken or lax):
            flags |= NodeFlag.COMMAND_REJECTED
            continue
        if not q.stuck_flag:
            flags &= ~NodeFlag.COMMAND_REJECTED
        since_cmd = 0
        if p.arm is Arm.DISARMED:
            seen_disarm = True
            if state == NodeState.ARMED:
                state = NodeState.READY
        elif p.arm is Arm.ESTOP:
            if not q.ignores_estop and state == NodeState.ARMED:
                state = NodeState.READY
        elif state != NodeState.ARMED:
            blocked = (state == NodeState.TIMEOUT_ZEROED or (need_disarm and not q.no_boot_latch)) and not seen_disarm
            if not blocked or q.rearms_without_disarm:
                state, flags, need_disarm, seen_disarm = NodeState.ARMED, flags & ~NodeFlag.TIMEOUT_ZEROED, False, False
    n_hb = int(len(plan) * TS / q.hb_period_s)
    hbs = [
        Heartbeat(
            i * q.hb_period_s,
            i % 15,
            True,
            int(Nmt.PREOPERATIONAL),
            boot if q.reboot_at is not None and i * q.hb_period_s > q.reboot_at * TS else 0,
        )
        for i in range(n_hb)
    ]
    return CheckTrace(
        cycles, hbs, TS, 0.1, timeout_cycles, 0.008, 2, test_voltage, test_voltage, (2.0, 1.2), initial_nmt=127
    )


def failed(trace: CheckTrace) -> set[str]:
    return {r.clause for r in judge(trace) if r.verdict is Verdict.FAIL}


def test_a_conforming_node_passes_every_clause():
    results = judge(simulate())
    assert [r.clause for r in results] == list(CLAUSES)
    assert {r.clause for r in results if r.verdict is not Verdict.PASS} == {"boot.announced"}  # not asked for
    assert all(r.figure for r in results)


@pytest.mark.parametrize(
    "quirk, clauses",
    [
        (
            Quirks(accepts_broken=True),
            {"cmd.reject_crc", "cmd.reject_counter", "cmd.reject_data_id", "cmd.reject_jump"},
        ),
        (Quirks(early_timeout=True), {"timeout.zero"}),
        (Quirks(no_boot_latch=True), {"boot.latch"}),
        (Quirks(counter_lax=True), {"cmd.reject_jump"}),
        (Quirks(no_timeout=True), {"timeout.zero"}),
        (Quirks(rearms_without_disarm=True), {"timeout.held"}),
        (Quirks(ignores_estop=True), {"estop"}),
        (Quirks(outputs_dead=True), {"state.armed", "timeout.zero", "estop"}),
        (Quirks(answer_s=0.009), {"sync.answer"}),
        (Quirks(counter_15=True), {"e2e.counter"}),
        (Quirks(stuck_flag=True), {"cmd.reject_crc", "cmd.reject_counter", "cmd.reject_data_id", "timeout.rearm"}),
        (Quirks(hb_period_s=0.2), {"heartbeat.period"}),
    ],
)
def test_each_misbehaviour_fails_its_clause(quirk, clauses):
    got = failed(simulate(quirk))
    assert clauses <= got, got
    assert "safety" not in got


def test_the_boot_latch_is_judged_only_on_a_node_fresh_from_its_boot():
    # armed by Armed CMDs alone: a failure if the node was pre-operational (or its boot was seen),
    # not judged if it was operational already (an earlier controller may have released the latch)
    trace = simulate(Quirks(no_boot_latch=True))
    assert failed(trace) == {"boot.latch"}
    earlier = dataclasses.replace(trace, initial_nmt=int(Nmt.OPERATIONAL))
    verdict = next(r for r in judge(earlier) if r.clause == "boot.latch")
    assert verdict.verdict is Verdict.NOT_RUN and "--wait-boot" in verdict.figure
    booted = dataclasses.replace(earlier, waited_for_boot=True)
    assert "boot.latch" in failed(booted)
    just_up = dataclasses.replace(earlier, initial_nmt=int(Nmt.BOOTUP))  # checked before its second heartbeat
    assert "boot.latch" in failed(just_up)


def test_the_timeout_has_a_lower_bound_a_quarter_cycle_under_its_deadline():
    # a node one cycle early zeroes at the SYNC (N - 1/2) Ts after the half-cycle-late last CMD
    res = next(r for r in judge(simulate(Quirks(early_timeout=True))) if r.clause == "timeout.zero")
    assert res.verdict is Verdict.FAIL and "zeroed before NodeTimeoutCycles" in res.figure
    ok = next(r for r in judge(simulate()) if r.clause == "timeout.zero")
    assert ok.verdict is Verdict.PASS and "still armed at 3 SYNC(s) before" in ok.figure


def test_a_reboot_fails_boot_stable():
    assert "boot.stable" in failed(simulate(Quirks(reboot_at=150)))


def test_voltage_over_the_test_voltage_fails_safety():
    trace = dataclasses.replace(simulate(), max_sent_V=0.7)
    assert failed(trace) == {"safety"}


def test_boot_up_is_judged_when_waited_for():
    trace = simulate()
    hbs = [trace.heartbeats[0]._replace(state=int(Nmt.BOOTUP))] + trace.heartbeats[1:]
    ok = dataclasses.replace(trace, heartbeats=hbs, waited_for_boot=True)
    assert next(r for r in judge(ok) if r.clause == "boot.announced").verdict is Verdict.PASS
    missing = dataclasses.replace(trace, waited_for_boot=True)  # no NMT 0 seen
    assert "boot.announced" in failed(missing)


def test_plan_never_exceeds_the_test_voltage_and_broken_commands_disarm():
    plan = check_plan(0.3)
    assert max(max(abs(p.voltage_tail_V), abs(p.voltage_main_V)) for p in plan) == 0.3
    assert all(min(p.voltage_tail_V, p.voltage_main_V) >= 0 for p in plan)
    broken = [p for p in plan if p.kind in BROKEN_KINDS]
    assert len(broken) == 4 and all(p.arm is Arm.DISARMED and p.voltage_main_V == 0 for p in broken)
    assert plan[-1].phase is Phase.END and plan[-1].arm is Arm.DISARMED


def test_missing_answers_fail_sync_answer_only():
    trace = simulate()
    for r in trace.cycles[120:123]:
        r.frames.clear()
    assert failed(trace) == {"sync.answer"}


def test_an_early_stop_fails_the_phases_not_run():
    trace = simulate()
    cut = next(i for i, r in enumerate(trace.cycles) if r.planned.phase is Phase.TIMEOUT)
    short = dataclasses.replace(trace, cycles=trace.cycles[:cut], aborted="|pitch| 1.30 rad beyond the limit")
    got = failed(short)
    assert {"timeout.zero", "timeout.held", "timeout.rearm", "estop", "safety"} <= got


def test_angles_outside_the_dbc_range_fail_safety_and_the_frame_clause():
    """A node reporting raw extremes (valid CRC) was armed for 203 cycles and passed safety at |yaw| 12 868 rad."""
    from trms_rt.backends.nodecheck import _outside

    trace = simulate()
    for r in trace.cycles[100:]:
        angles = r.frames[0]
        r.frames[0] = angles._replace(in_range=False, values={**angles.values, "Yaw": 12868.0})
    assert "values.range" in failed(trace) and "safety" not in failed(trace)  # judged, but never a reading
    assert _outside(trace.cycles[100], (2.0, 1.2), 6, 5) is not None  # past measurement_hold_cycles: e-stop
    assert _outside(trace.cycles[100], (2.0, 1.2), 5, 5) is None  # held as the controller holds it
    aborted = dataclasses.replace(trace, aborted=_outside(trace.cycles[100], (2.0, 1.2), 6, 5))
    assert "safety" in failed(aborted)
    beyond = simulate()
    for r in beyond.cycles[100:]:  # in range, beyond the limits, and the check did not stop: safety fails
        r.frames[0] = r.frames[0]._replace(values={**r.frames[0].values, "Yaw": 2.5})
    assert "safety" in failed(beyond)
