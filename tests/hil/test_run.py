"""`trms-rt run` in real time against the emulated node: trials, the table, the log, Ctrl-C = safe stop."""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import time

from hil.harness import Broken, armed_rig, event_queue, until_premise, wait_event
from hil.stall import SLOW
from trms_rt.emulator.launcher import child_env, stop
from trms_rt.logs.logread import read_log


def start_run(cfg, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "trms_rt", "run", "-c", str(cfg), "--no-progress", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )


def test_run_two_trials_in_real_time_with_log(transport, hil_config, emulator, tmp_path):
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            "trial": {"duration_s": 2.0, "step_bounds": []},
            "loop": {"pause_s": 0.5},
            "bus": {"interface": interface, "channel": channel},
        }
    )
    events = event_queue(emulator(cfg, interface, channel, mode="realtime"))
    wait_event(events, "boot")
    log = tmp_path / "run.mcap"
    t0 = time.monotonic()
    proc = start_run(cfg, "--trials", "2", "--json", "--log", str(log))
    out, err = proc.communicate(timeout=60)
    wall = time.monotonic() - t0
    assert proc.returncode == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["trial"] for r in rows] == [1, 2] and all(r["aborted"] is None for r in rows)
    assert wall >= 2 * 2.0 + 0.5  # paced by the wall clock: two 2 s trials and the pause
    assert "real-time setup:" in err and "loop 100 Hz" in err
    # the node never timed out: between trials it was told it is disarmed
    seen = []
    while not events.empty():
        seen.append(events.get())
    assert not [e for e in seen if e["event"] == "outputs_zeroed" and e.get("why") == "timeout"], seen
    rec = read_log(log)
    assert rec.indexed and len(rec.messages["/trms/cycle"]) == 2 * 200
    timing = [e for e in rec.messages["/trms/event"] if e["event"] == "loop_timing"]
    assert len(timing) == 2 and timing[-1]["detail"]["wake_latency_us"]["n"] > 0


def test_settle_planning_keeps_the_node_alive_between_trials(transport, hil_config, emulator, tmp_path):
    """The plan runs in worker processes while the loop sends disarmed cycles: no node timeout."""
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            "trial": {"duration_s": 2.0, "step_bounds": [{"t_s": 1.0, "axis": "yaw", "bound_s": 2.2}]},
            "reference": {"period_s": 2.0},
            "settle_plan": {"after_trial": 1, "before_s": 0.4, "after_s": 0.4, "piece_s": 0.4, "settle_s": 0.2},
            "loop": {"pause_s": 0.2},
            "bus": {"interface": interface, "channel": channel},
        }
    )
    events = event_queue(emulator(cfg, interface, channel, mode="realtime"))
    wait_event(events, "boot")
    log = tmp_path / "run.mcap"
    proc = start_run(cfg, "--trials", "2", "--json", "--log", str(log))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["trial"] for r in rows] == [1, 2] and all(r["aborted"] is None for r in rows)
    seen = []
    while not events.empty():
        seen.append(events.get())
    assert not [e for e in seen if e["event"] == "outputs_zeroed" and e.get("why") == "timeout"], seen
    plans = [e for e in read_log(log).messages["/trms/event"] if e["event"] == "settle_plan"]
    # after every trial learned from (one with overruns is not), the last one too: a service's next
    # batch starts from the saved feedforward
    learned = [r["trial"] for r in rows if r["update"] == "accepted"]
    assert learned and [p["detail"]["trial"] for p in plans] == learned, (plans, rows)
    assert all(p["detail"]["simulations"] >= 2 and not p["detail"]["reason"].startswith("failed") for p in plans)
    # a trial with an overrun on a loaded machine is not planned after: the ones learned from are
    assert all(f"planning the yaw steps for trial {k + 1}" in err for k in learned), (learned, err)


def test_ctrl_c_while_planning_stops_at_once(transport, hil_config, emulator):
    """A stop request during a plan cancels it: the run ends disarmed without waiting for the simulations."""
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            "trial": {"duration_s": 12.0, "step_bounds": [{"t_s": 6.0, "axis": "yaw", "bound_s": 2.2}]},
            "reference": {"period_s": 12.0},
            "settle_plan": {"after_trial": 1, "before_s": 5.9, "after_s": 5.9, "piece_s": 0.1, "settle_s": 1.0},
            "bus": {"interface": interface, "channel": channel},
        }
    )

    def attempt(_: int) -> tuple[subprocess.Popen, queue.Queue[dict], subprocess.Popen, list[str], re.Match] | Broken:
        node = emulator(cfg, interface, channel, mode="realtime")
        events = event_queue(node)
        wait_event(events, "boot")
        proc = start_run(cfg, "--trials", "3")
        assert proc.stderr is not None
        lines = []
        for line in proc.stderr:  # 118 pieces: 239 simulations of a 12 s trial, 10+ s on two CPUs
            lines.append(line)
            # the first plan: after trial 1, or later if a trial had overruns (not learned from, not planned)
            if planning := re.search(r"planning the yaw steps for trial (\d+)", line):
                return node, events, proc, lines, planning
        # the run ended before any plan: a host stall faulted a trial (a node timeout) before
        # the event under test; a run that ends so every time fails
        proc.wait()
        stop(node)
        return Broken(lines[-1] if lines else f"exit {proc.returncode}, nothing on stderr")

    node, events, proc, lines, planning = until_premise(attempt, "a run that reached its first plan")
    time.sleep(0.3)  # the workers are simulating
    t_int = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, rest = proc.communicate(timeout=30)
    took_s = time.monotonic() - t_int
    err = "".join(lines) + rest
    assert f"stopped by SIGINT after {int(planning[1]) - 1} trial(s)" in err, err
    assert "planned in" not in err, err  # the plan was dropped, not finished
    print(f"exited {took_s:.2f} s after SIGINT")
    assert took_s < 2.5 * SLOW, (took_s, err)  # measured 0.85 s; 5+ s without the cancel
    seen = []
    while not events.empty():
        seen.append(events.get())
    assert not [e for e in seen if e["event"] == "outputs_zeroed" and e.get("why") == "timeout"], seen


def test_ctrl_c_is_a_safe_stop(transport, hil_config, emulator):
    interface, channel = transport[:2]
    cfg = hil_config(
        {
            "trial": {"duration_s": 10.0, "step_bounds": []},
            "loop": {"safe_stop_ramp_s": 0.3},
            "bus": {"interface": interface, "channel": channel},
        }
    )
    # a host stall past the node's command timeout before Ctrl-C zeroes the node and faults the run,
    # rightly, but that is not what this test is about: armed_rig starts again then
    node, events, proc = armed_rig(
        lambda: emulator(cfg, interface, channel, mode="realtime"), lambda: start_run(cfg, "--trials", "3"), "Ctrl-C"
    )
    t_int = time.time()
    proc.send_signal(signal.SIGINT)
    zeroed = wait_event(events, "outputs_zeroed", timeout_s=5)
    out, err = proc.communicate(timeout=20)
    # 0 V by the controller's ramp and disarm; on this shared VM the loopback hub sometimes stalls for
    # 30+ ms during the ramp, and then the node's own timeout gets there first: both are 0 V in time
    assert zeroed["why"] in ("disarmed", "timeout") and 0 <= zeroed["wall"] - t_int < 0.3 + 0.2, zeroed
    assert proc.returncode == 1, err  # a trial ended by a safe stop
    assert "stopped by SIGINT after 1 trial(s)" in err, err
    assert "safe stop" in out and "SIGINT" in out
