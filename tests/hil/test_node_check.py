"""``trms-rt node-check`` as a separate process against the emulated node on a real bus: all
clauses pass against a healthy node, each injected fault fails the clause that names it, no
node is exit 2, and the check never commands more than its test voltage."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from hil.harness import SLOW
from hil.node_faults import NODE_CHECK_FAULTS
from trms_rt.emulator.launcher import child_env

FAULT_ROWS = list(NODE_CHECK_FAULTS.items())  # fault → the clause it must fail
TIME_SCALE = str(2.5 * SLOW) if SLOW > 1 else "1"  # emulated kernels: stretch the cycle (lockstep node)
# the boot-up row judges the boot clauses; the answer-time clauses are the all-pass row's, and a
# 10 ms cycle of a lockstep node failed them there in full runs while the host stole 5-20 ms
BOOT_TIME_SCALE = str(max(2.5, float(TIME_SCALE)))


def node_check(cfg, *extra: str, timeout_s: float = 120) -> tuple[int, list[dict], str]:
    proc = subprocess.run(
        [sys.executable, "-m", "trms_rt", "node-check", "-c", str(cfg), "--json", "--time-scale", TIME_SCALE, *extra],
        capture_output=True,
        text=True,
        timeout=timeout_s * SLOW,
        env=child_env(),
    )
    rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    return proc.returncode, rows, proc.stderr


def failed(rows: list[dict]) -> set[str]:
    return {r["clause"] for r in rows if r["verdict"] == "FAIL"}


# its subject includes 8 ms answers: a stall of half that, beside an answer's p99 of 2-4 ms, breaks one
@pytest.mark.stall_ms(4.0)
def test_every_clause_passes_against_the_emulated_node(transport, hil_config, emulator):
    interface, channel = transport[:2]
    mode = "lockstep" if SLOW > 1 else "realtime"  # a real node's timing where the machine allows it
    cfg = hil_config({"bus": {"interface": interface, "channel": channel}})
    emulator(cfg, interface, channel, mode=mode)
    code, rows, err = node_check(cfg)
    assert code == 0, (failed(rows), rows, err[-2000:])
    by = {r["clause"]: r for r in rows}
    assert by["boot.announced"]["verdict"] == "n/a"
    assert sum(r["verdict"] == "PASS" for r in rows) == len(rows) - 1
    assert "max |V| sent 0.5 V" in by["safety"]["figure"]
    assert "398/398 SYNCs answered" in by["sync.answer"]["figure"]


@pytest.mark.parametrize("fault, clause", FAULT_ROWS, ids=[f for f, _ in FAULT_ROWS])
def test_an_injected_fault_fails_its_clause(fault, clause, transport, hil_config, emulator):
    interface, channel = transport[:2]
    cfg = hil_config({"bus": {"interface": interface, "channel": channel}})
    emulator(cfg, interface, channel, mode="lockstep", faults=[fault])
    code, rows, err = node_check(cfg)
    assert code == 1, (rows, err[-2000:])
    assert clause in failed(rows), (failed(rows), rows)
    assert "safety" not in failed(rows)
    if fault.startswith(("delay:", "drop:measurements", "silence:")):  # one late or missing answer is one clause
        assert "sync.pairing" not in failed(rows), (failed(rows), rows)
    # the one fault that is a node acting on a broken CMD
    expected = "cmd.reject_jump" if fault.startswith("counter_lax:") else None
    for r in rows:  # no other fault makes a node act on a broken CMD: a reboot or a timeout is named as such
        if r["clause"].startswith("cmd.reject") and r["clause"] != expected:
            assert "acted on the broken CMD" not in r["figure"], r


def test_no_node_is_exit_2_naming_the_bus(transport, hil_config):
    interface, channel = transport[:2]
    cfg = hil_config({"bus": {"interface": interface, "channel": channel, "node_wait_s": 0.5}})
    t0 = time.monotonic()
    code, rows, err = node_check(cfg)
    assert code == 2 and rows == []
    assert "no valid HB_IONODE" in err and channel in err and "bus.node_wait_s" in err
    assert time.monotonic() - t0 < 30 * SLOW


def test_wait_boot_judges_the_boot_up(transport, hil_config, emulator):
    interface, channel = transport[:2]
    cfg = hil_config({"bus": {"interface": interface, "channel": channel, "node_wait_s": 30.0 * SLOW}})
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trms_rt",
            "node-check",
            "-c",
            str(cfg),
            "--json",
            "--wait-boot",
            "--time-scale",
            BOOT_TIME_SCALE,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=child_env(),
    )
    time.sleep(1.0 * SLOW)  # the check is listening before the node powers up
    emulator(cfg, interface, channel, mode="lockstep")
    out, err = proc.communicate(timeout=120 * SLOW)
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    by = {r["clause"]: r for r in rows}
    assert by["boot.announced"]["verdict"] == "PASS", (by.get("boot.announced"), err[-1500:])
    assert by["boot.latch"]["verdict"] == "PASS", by["boot.latch"]
    assert proc.returncode == 0, (failed(rows), err[-1500:])


def test_wait_boot_on_a_node_that_never_announces_a_boot_fails_boot_announced(transport, hil_config, emulator):
    """It was exit 2 ("no node") although the node's valid heartbeats were on the bus."""
    interface, channel = transport[:2]
    cfg = hil_config({"bus": {"interface": interface, "channel": channel, "node_wait_s": 2.0 * SLOW}})
    emulator(cfg, interface, channel, mode="lockstep")
    time.sleep(1.0 * SLOW)  # up already: its boot-up heartbeat is long gone when the check starts
    code, rows, err = node_check(cfg, "--wait-boot")
    by = {r["clause"]: r for r in rows}
    assert code == 1 and by["boot.announced"]["verdict"] == "FAIL", (code, by.get("boot.announced"), err[-1500:])
    assert "no boot-up (NMT 0)" in err and not by["boot.announced"]["figure"].startswith("first heartbeat NMT 0,")


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--test-voltage", "5"], "--test-voltage 5.0 V is outside 0.05..1 V"),
        (["--test-voltage", "nan"], "outside 0.05..1 V"),
        (["--time-scale", "0"], "--time-scale 0.0 is outside 1..100"),
    ],
)
def test_bad_flags_are_refused_before_the_bus_is_touched(args, needle, hil_config):
    cfg = hil_config({"bus": {"interface": "remote", "channel": "ws://127.0.0.1:9/"}})
    proc = subprocess.run(
        [sys.executable, "-m", "trms_rt", "node-check", "-c", str(cfg), *args],
        capture_output=True,
        text=True,
        timeout=60,
        env=child_env(),
    )
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_node_reporting_out_of_range_angles_for_long_is_stopped(transport, hil_config, emulator):
    """Raw extremes with a valid CRC kept the check armed for 203 cycles and passed safety; now they are held as
    the controller holds them (bus.measurement_hold_cycles) and then e-stopped."""
    interface, channel = transport[:2]
    cfg = hil_config({"bus": {"interface": interface, "channel": channel}})
    emulator(cfg, interface, channel, mode="lockstep", faults=["bad_value:angles:150:40"])
    code, rows, err = node_check(cfg)
    by = {r["clause"]: r for r in rows}
    assert code == 1 and "values.range" in failed(rows), (rows, err[-2000:])
    assert "safety" in failed(rows) and "outside the DBC range" in by["safety"]["figure"], by.get("safety")
