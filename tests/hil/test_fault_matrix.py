"""The fault matrix (docs/safety.md): each row a multi-process HIL test.

The controller (`trms-rt simulate --backend can`, lockstep: deterministic cycle numbers) and
the emulated node run as separate processes on the bus; the node injects the fault at a
known SYNC cycle. Each test asserts detection (what the controller classified, from its log),
the log entry, and the reaction (cycles from the fault to 0 V). Rows that need wall-clock
time (SIGKILL/SIGSTOP, overruns, SIGTERM) run in real time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.harness import SLOW, Broken, armed_rig, drain, event_queue, simulate_over_can, until_premise, wait_event
from trms_rt.config import load_config
from trms_rt.emulator.launcher import child_env
from trms_rt.logs.logread import read_log

FAULT_AT = 100  # SYNC cycle of the injected fault
TRIAL = {"duration_s": 3.0, "step_bounds": []}


class Run:
    """One controller process run to completion, with its outputs decoded."""

    def __init__(self, proc: subprocess.CompletedProcess, log: Path, node_events: list[dict]):
        self.code = proc.returncode
        self.stderr = proc.stderr
        self.rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
        self.log = read_log(log) if log.exists() else None
        self.node = node_events

    @property
    def cycles(self) -> list[dict]:
        return self.log.messages.get("/trms/cycle", [])

    def events(self, name: str) -> list[dict]:
        return [e for e in self.log.messages.get("/trms/event", []) if e["event"] == name]

    @property
    def bus_counts(self) -> dict:
        ev = self.events("bus_stats")
        return ev[-1]["detail"]["counts"] if ev else {}


@pytest.fixture
def run_with_fault(transport, hil_config, emulator, tmp_path):
    interface, channel = transport[:2]

    def run(fault: str | None, overrides: dict | None = None, trials: int = 1) -> Run:
        over = {"trial": TRIAL, "bus": {"interface": interface, "channel": channel, "lockstep_timeout_s": 0.2}}
        for k, v in (overrides or {}).items():
            over[k] = {**over.get(k, {}), **v}
        cfg = hil_config(over, name=f"cfg{len(list(tmp_path.glob('cfg*.yaml')))}.yaml")
        events = event_queue(emulator(cfg, interface, channel, mode="lockstep", faults=[fault] if fault else []))
        wait_event(events, "boot")
        log = tmp_path / f"run{time.monotonic_ns()}.mcap"
        proc = subprocess.run(
            simulate_over_can(cfg, "--trials", str(trials), "--json", "--log", str(log)),
            capture_output=True,
            text=True,
            timeout=120 * SLOW,
            env=child_env(),
        )
        time.sleep(0.3)
        return Run(proc, log, drain(events))

    return run


def zero_command_cycle(r: Run) -> int:
    """The cycle whose command was the 0 V fault output: the logged stop cycle, with its reason in flags.fault."""
    stops = [c for c in r.cycles if c["flags"]["fault"]]
    assert len(stops) == 1 and stops[0] is r.cycles[-1], "exactly one stop cycle, the last one logged"
    assert stops[0]["command"] == {"tail": 0.0, "main": 0.0}
    assert stops[0]["flags"]["fault"] == r.rows[0]["aborted"]
    return stops[0]["sample"]


def test_one_lost_measurement_frame_is_held_and_flagged_not_a_fault(run_with_fault):
    r = run_with_fault(f"drop:angles:{FAULT_AT}:1")
    assert r.code == 0 and r.rows[0]["aborted"] is None, r.stderr
    stale = [c for c in r.cycles if not c["flags"]["fresh"]]
    assert [c["sample"] for c in stale] == [FAULT_AT]
    assert stale[0]["flags"]["frame_status"] == "no_new_data"
    before = next(c for c in r.cycles if c["sample"] == FAULT_AT - 1)
    assert stale[0]["angles_rad"] == before["angles_rad"]  # the last valid value, held
    assert r.bus_counts.get("MEAS_ANGLES:ok_some_lost", 0) == 1  # the next frame shows the gap


def test_three_lost_measurement_frames_in_a_row_are_a_fault_at_zero_volts(run_with_fault):
    r = run_with_fault(f"drop:angles:{FAULT_AT}:3")
    assert r.code == 1
    why = r.rows[0]["aborted"]
    assert why.startswith("fault") and "3 cycles in a row without a valid measurement" in why
    assert zero_command_cycle(r) - FAULT_AT == 2  # held twice, 0 V on the third lost cycle
    assert r.rows[0]["update"] == "rejected"
    assert [e["detail"]["reason"] for e in r.events("trial_aborted")] == [why]
    assert any(e["event"] == "outputs_zeroed" for e in r.node)


def test_delayed_frames_beyond_the_age_limit_are_never_used(run_with_fault):
    # every angles frame from cycle 100 on arrives one cycle late: sustained → fault
    r = run_with_fault(f"delay:angles:{FAULT_AT}:1000")
    assert r.code == 1 and r.rows[0]["aborted"].startswith("fault"), r.stderr
    late = [c for c in r.cycles if c["sample"] >= FAULT_AT]
    assert late and not any(c["flags"]["fresh"] for c in late)  # no late frame was taken for a newer cycle
    assert zero_command_cycle(r) - FAULT_AT == 2


def test_intermittent_corruption_never_three_in_a_row_makes_the_kind_invalid(run_with_fault):
    # every 3rd angles frame corrupted from cycle 100: each is a 1-cycle hold, never 3 in a row,
    # but the E2E window (20 cycles, at most 5 without a usable frame) sees a degraded link
    r = run_with_fault(f"corrupt_crc:angles:{FAULT_AT}:1:3")
    assert r.code == 1, r.stderr
    why = r.rows[0]["aborted"]
    assert "MEAS_ANGLES invalid: 6 of the last 20 cycles" in why and "bus.e2e_max_errors 5" in why
    held = [c["sample"] for c in r.cycles if not c["flags"]["fresh"] and not c["flags"]["fault"]]
    assert held == list(range(FAULT_AT, FAULT_AT + 15, 3))  # the 5 tolerated ones were held, one cycle each
    assert zero_command_cycle(r) == FAULT_AT + 15  # 0 V in the cycle of the 6th error
    assert r.bus_counts.get("MEAS_ANGLES:window_invalid") == 1
    assert r.events("bus_stats")[-1]["detail"]["e2e"] == {"MEAS_ANGLES": "invalid", "MEAS_ROTOR": "valid"}
    assert any(e["event"] == "outputs_zeroed" for e in r.node)


def test_frames_older_than_their_kinds_age_limit_are_never_used_in_real_time(transport, hil_config, emulator, tmp_path):
    # real time: from cycle 100 on the node sends every angles frame 5 ms late; the angles age
    # limit is 3 ms while the rotor frames may take the whole 8 ms receive window, so each late
    # angles frame arrives inside the window, CRC and counter valid, and is still refused for its age.
    # The E2E window tolerates 15 lost cycles of 20 here: the age rule, not the window's, is under test
    # (over the remote transport, 2-4 of the 20 cycles before the fault were lost to age in CI)
    interface, channel = transport[:2]
    late = {"kind": "delay", "frame": "angles", "at_cycle": FAULT_AT, "count": 10_000, "delay_s": 0.005}
    cfg = hil_config(
        {
            "trial": TRIAL,
            "emulator": {"faults": [late]},
            "bus": {
                "interface": interface,
                "channel": channel,
                "frame_age_limit_s": [0.003, 0.008],
                "e2e_max_errors": 15,
            },
        }
    )
    bus = load_config(cfg).bus
    age_fault_cycles = bus.measurement_hold_cycles + 1  # lost in a row before the age rule ends the trial

    def attempt(i: int) -> Run | Broken:
        node = emulator(cfg, interface, channel, mode="realtime")
        events = event_queue(node)
        wait_event(events, "boot")
        log = tmp_path / f"late{i}.mcap"
        proc = subprocess.run(
            simulate_over_can(cfg, "--mode", "realtime", "--trials", "1", "--json", "--log", str(log)),
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )
        time.sleep(0.3)
        r = Run(proc, log, drain(events))
        node.kill()
        node.wait(10)
        # the premise: so few of the bus.e2e_window_cycles cycles before the late frames were lost
        # that the window's limit cannot end the trial before the age rule does
        window = [c for c in r.cycles if FAULT_AT - bus.e2e_window_cycles <= c["sample"] < FAULT_AT]
        lost = [c["sample"] for c in window if not c["flags"]["fresh"]]
        if r.cycles and r.cycles[-1]["sample"] >= FAULT_AT and len(lost) + age_fault_cycles <= bus.e2e_max_errors:
            return r
        last = r.cycles[-1]["sample"] if r.cycles else None
        return Broken(
            f"last cycle {last}, unusable in the window {lost}: "
            + (r.rows[0]["aborted"] if r.rows else r.stderr[-200:])
        )

    r = until_premise(
        attempt,
        f"a trial past cycle {FAULT_AT} with at most {bus.e2e_max_errors - age_fault_cycles} of the "
        f"{bus.e2e_window_cycles} before it lost",
    )
    assert r.code == 1 and "without a valid measurement" in r.rows[0]["aborted"], r.stderr
    after = [c for c in r.cycles if c["sample"] >= FAULT_AT]
    assert after and not any(c["flags"]["fresh"] for c in after)
    assert "too_old" in {c["flags"]["frame_status"] for c in after}
    assert r.bus_counts.get("MEAS_ANGLES:too_old", 0) >= 1
    assert r.bus_counts.get("MEAS_ROTOR:too_old", 0) == 0  # the other kind's limit is its own
    assert zero_command_cycle(r) - FAULT_AT == 2  # held twice, 0 V on the third


@pytest.mark.parametrize(
    "kind, status_key",
    [
        ("duplicate", "MEAS_ANGLES:repeated"),
        ("stale_counter", "MEAS_ANGLES:repeated"),
        # reordered on the wire: it comes after the next one, with an older counter
        ("reorder", "MEAS_ANGLES:wrong_sequence"),
    ],
)
def test_repeated_reordered_and_stale_frames_are_classified_and_not_used(run_with_fault, kind, status_key):
    r = run_with_fault(f"{kind}:angles:{FAULT_AT}:1")
    assert r.code == 0 and r.rows[0]["aborted"] is None, r.stderr + str(r.rows)
    assert r.bus_counts.get(status_key, 0) >= 1, sorted(r.bus_counts.items())
    held = [c for c in r.cycles if not c["flags"]["fresh"]]
    assert len(held) <= 2  # at most the affected cycles were held; never a fault


def test_crc_corruption_is_dropped_and_counted(run_with_fault):
    r = run_with_fault(f"corrupt_crc:angles:{FAULT_AT}:1")
    assert r.code == 0 and r.rows[0]["aborted"] is None
    assert r.bus_counts.get("MEAS_ANGLES:wrong_crc") == 1
    assert [c["sample"] for c in r.cycles if not c["flags"]["fresh"]] == [FAULT_AT]


@pytest.mark.parametrize("kind", ["nan_value", "bad_value"])
def test_nan_or_out_of_range_angle_is_rejected_with_a_safe_stop(run_with_fault, kind):
    r = run_with_fault(f"{kind}:angles:{FAULT_AT}:1")
    assert r.code == 1
    why = r.rows[0]["aborted"]
    assert why.startswith("fault") and "rejected (out of range or NaN)" in why
    assert zero_command_cycle(r) == FAULT_AT  # 0 V in the same cycle; the value never reached the law
    assert all(abs(c["angles_rad"]["pitch"]) < 2 for c in r.cycles)
    assert r.bus_counts.get("MEAS_ANGLES:out_of_range") == 1


def test_node_reboot_is_detected_and_never_silently_re_enabled(run_with_fault):
    r = run_with_fault(f"reboot:heartbeat:{FAULT_AT}:1")
    assert r.code == 1
    why = r.rows[0]["aborted"]
    assert why.startswith("fault") and "rebooted" in why
    names = [e["event"] for e in r.node]
    assert "reboot" in names
    assert "armed" not in names[names.index("reboot") :]  # the controller never armed the rebooted node
    assert zero_command_cycle(r) - FAULT_AT <= 1


def test_ilc_divergence_is_caught_and_the_best_feedforward_kept(run_with_fault):
    r = run_with_fault(None, {"ilc": {"law": "p_type", "learning_gain": [400.0, 400.0]}}, trials=3)
    bad = [row for row in r.rows if row["aborted"] or row["update"] == "rejected"]
    assert bad, r.rows  # an inflated gain is noticed: trial aborted or update rejected
    ffs = r.log.messages["/trms/ilc_feedforward"]
    # an aborted trial's RMS covers only its start, so it cannot be the best one
    best = min(
        (row for row in r.rows if row["aborted"] is None),
        key=lambda row: row["rms_rad"]["yaw"] + row["rms_rad"]["pitch"],
    )
    # after a rejection the next trial runs the best trial's feedforward again
    for i, row in enumerate(r.rows[:-1]):
        if row["update"] == "rejected" and best["trial"] <= row["trial"]:
            assert ffs[i + 1]["mu_yaw"] == ffs[best["trial"] - 1]["mu_yaw"]


def test_bad_config_bad_dbc_and_missing_file_refuse_to_start(transport, hil_config, emulator, tmp_path):
    interface, channel = transport[:2]
    good = hil_config({"trial": TRIAL, "bus": {"interface": interface, "channel": channel}})
    events = event_queue(emulator(good, interface, channel, mode="lockstep"))
    wait_event(events, "boot")

    def controller(cfg: Path) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "trms_rt", "run", "-c", str(cfg), "--no-progress"],
            capture_output=True,
            text=True,
            timeout=60,
            env=child_env(),
        )

    bad = hil_config(
        {"trial": TRIAL, "bus": {"interface": interface, "channel": channel}, "control": {"sample_time_s": -0.01}},
        name="bad.yaml",
    )
    r = controller(bad)
    assert r.returncode == 2 and "control.sample_time_s" in r.stderr and "-0.01" in r.stderr
    dbc = tmp_path / "broken.dbc"
    dbc.write_text((tmp_path / "trms.dbc").read_text().replace("BO_ 385 MEAS_ANGLES", "BO_ 385 MEAS_ANGLEZ"))
    r = controller(
        hil_config(
            {"trial": TRIAL, "bus": {"interface": interface, "channel": channel, "dbc_file": "broken.dbc"}},
            name="baddbc.yaml",
        )
    )
    assert r.returncode == 2 and "MEAS_ANGLES" in r.stderr and "broken.dbc" in r.stderr, r.stderr
    r = controller(tmp_path / "missing.yaml")
    assert r.returncode == 2 and "missing.yaml" in r.stderr
    time.sleep(0.3)
    assert "armed" not in [e["event"] for e in drain(events)]  # nothing was ever armed


def test_sigstop_of_the_controller_zeroes_the_node_within_30ms(transport, hil_config, emulator):
    interface, channel = transport[:2]
    cfg = hil_config(
        {"trial": {"duration_s": 20.0, "step_bounds": []}, "bus": {"interface": interface, "channel": channel}}
    )
    run_argv = [sys.executable, "-m", "trms_rt", "run", "-c", str(cfg), "--no-progress"]
    node, events, ctrl = armed_rig(
        lambda: emulator(cfg, interface, channel, mode="realtime"),
        lambda: subprocess.Popen(run_argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=child_env()),
        "SIGSTOP",
    )
    try:
        os.kill(ctrl.pid, signal.SIGSTOP)  # hung, not dead
        zeroed = wait_event(events, "outputs_zeroed", timeout_s=5.0, why="timeout")
        print(f"SIGSTOP: node zeroed {zeroed['since_last_command_ms']:.1f} ms after the last command")
        assert zeroed["since_last_command_ms"] <= 30.0 + 10.0  # 3 cycles; one cycle of detection grain
        os.kill(ctrl.pid, signal.SIGCONT)
        time.sleep(0.5)
        assert "armed" not in [e["event"] for e in drain(events)]  # the node stays at 0 V: no silent re-enable
    finally:
        ctrl.kill()
        ctrl.wait(10)


def test_sustained_overruns_stop_the_trial_and_it_is_not_learned_from(transport, hil_config, emulator, tmp_path):
    interface, channel = transport[:2]
    # 2 kHz: a cycle (SYNC → measurement over the bus → control law → command) takes longer than 0.5 ms
    cfg = hil_config(
        {
            "trial": {"duration_s": 5.0, "step_bounds": []},
            "control": {"sample_time_s": 0.0005},
            "plant": {"integration_rate_hz": 2000.0, "sensing": {"actuation_delay_s": 0.0}},
            "loop": {"overrun_limit": 20, "overrun_window_s": 0.5, "grace_s": 0.2, "spin_us": 0},
            # late answers at 2 kHz must not end the trial as a measurement fault first
            "bus": {"interface": interface, "channel": channel, "measurement_hold_cycles": 100},
        }
    )
    events = event_queue(emulator(cfg, interface, channel, mode="lockstep"))
    wait_event(events, "boot")
    log = tmp_path / "overrun.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "trms_rt",
            "run",
            "-c",
            str(cfg),
            "--no-progress",
            "--json",
            "--trials",
            "2",
            "--log",
            str(log),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=child_env(),
    )
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert proc.returncode == 1 and len(rows) == 1, proc.stderr
    why = rows[0]["aborted"]
    assert why.startswith("safe stop") and "deadline overruns" in why and "loop.overrun_limit" in why
    assert rows[0]["overruns"] >= 20 and rows[0]["update"] == "rejected"
    rec = read_log(log)
    assert any(c["flags"]["overrun"] for c in rec.messages["/trms/cycle"])
    assert "trial_aborted" in [e["event"] for e in rec.messages["/trms/event"]]


def test_disk_full_while_logging_in_real_time(transport, hil_config, emulator):
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            "trial": {"duration_s": 2.0, "step_bounds": []},
            "log": {"on_error": "continue"},
            "bus": {"interface": interface, "channel": channel},
        }
    )
    events = event_queue(emulator(cfg, interface, channel, mode="realtime"))
    wait_event(events, "boot")
    proc = subprocess.run(
        [sys.executable, "-m", "trms_rt", "run", "-c", str(cfg), "--no-progress", "--json", "--log", "/dev/full"],
        capture_output=True,
        text=True,
        timeout=60,
        env=child_env(),
    )
    assert proc.returncode == 1, proc.stderr  # the loop survived (no traceback, exit 2); the log is incomplete
    assert json.loads(proc.stdout)["aborted"] is None
    assert "No space left on device" in proc.stderr and "policy continue" in proc.stderr
