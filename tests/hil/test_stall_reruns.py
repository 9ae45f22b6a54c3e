"""The stall rule of the HIL tests: a test is rerun only when it failed while the machine stalled.

An inner pytest session (its own process) stalls itself for real, SIGSTOP until another
process sends SIGCONT 4 × STALL_MS (40 ms) later, as a host taking the VM's CPUs would.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[2]

CONFTEST = """
from pathlib import Path
from hil.stall import StallReruns

def pytest_configure(config):
    config.addinivalue_line("markers", "stall_ms(ms): stalls this long are the test's")
    config.pluginmanager.register(StallReruns(Path(__file__).parent), "trms-rt-stall-reruns")
"""

TESTS = """
import os, signal, subprocess, time
from pathlib import Path
import pytest
from hil.stall import STALL_MS

RUNS = Path(__file__).with_name("runs.txt")

def stall_self(ms):
    subprocess.Popen(["sh", "-c", f"sleep {ms / 1000}; kill -CONT {os.getpid()}"])
    os.kill(os.getpid(), signal.SIGSTOP)
    time.sleep(0.01)  # the witness notes the late wake

def test_fails_once_during_a_stall_then_passes():
    runs = int(RUNS.read_text()) + 1 if RUNS.exists() else 1
    RUNS.write_text(str(runs))
    if runs == 1:
        stall_self(4 * STALL_MS)
        assert False, "a deadline missed while the machine stood still"

def test_fails_every_time_during_a_stall():
    stall_self(4 * STALL_MS)
    assert False, "still failing"

def test_fails_without_a_stall():
    assert False, "a real failure"

@pytest.mark.stall_ms(8 * STALL_MS)
def test_fails_during_a_stall_shorter_than_its_own():
    stall_self(4 * STALL_MS)
    assert False, "a stall too short to be this test's excuse"
"""


@pytest.fixture
def inner(pytester):
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(test_inner=TESTS)
    return pytester


def test_a_failure_during_a_witnessed_stall_is_rerun_and_only_then(inner):
    result = inner.runpytest_subprocess(
        "-p", "rerunfailures", "-q", "-rA", f"--rootdir={inner.path}", "-o", f"pythonpath={ROOT}"
    )
    out = result.stdout.str()
    # rerun once and passed; rerun twice and failed as HostStalled naming the stall; never rerun
    outcomes = result.parseoutcomes()
    assert outcomes.get("passed") == 1 and outcomes.get("failed") == 3, out
    assert outcomes.get("rerun") == 1 + 2, out  # 1 for the first test, STALL_RERUNS for the second
    assert "hil.stall.HostStalled: the machine stalled for" in out, out  # the stall named, the cause kept
    assert "AssertionError: still failing" in out, out
    assert "FAILED test_inner.py::test_fails_every_time_during_a_stall" in out, out
    assert "FAILED test_inner.py::test_fails_without_a_stall - AssertionError: a real fai" in out, out
    # its marker asks for a stall of 8 × STALL_MS: the 4 × STALL_MS one does not make it a rerun
    assert "FAILED test_inner.py::test_fails_during_a_stall_shorter_than_its_own - Assert" in out, out
