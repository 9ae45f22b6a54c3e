"""The loop's real-time setup: pinning the control thread (``loop.cpu``), in a child process so
this test run keeps its own CPUs; and ``step_aside`` for threads the control thread starts later."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from trms_rt.runtime.rtsetup import step_aside

SCRIPT = r"""
import json, os, sys, threading, time
from trms_rt.config import LoopConfig
from trms_rt.runtime.rtsetup import prepare_realtime

ready, done = threading.Event(), threading.Event()
ids = {}
def helper():
    ids["helper"] = threading.get_native_id()
    ready.set()
    done.wait(10)
t = threading.Thread(target=helper, daemon=True)
t.start()
ready.wait(5)
rep = prepare_realtime(LoopConfig(cpu=int(sys.argv[1]), sched_priority=0, lock_memory=False, timer_slack_ns=0))
later = threading.Thread(target=lambda: ids.setdefault("later", sorted(os.sched_getaffinity(0))))
later.start(); later.join()
print(json.dumps({
    "steps": rep.as_dict(),
    "control": sorted(os.sched_getaffinity(0)),
    "helper": sorted(os.sched_getaffinity(ids["helper"])),
    "later": ids["later"],
}))
done.set()
"""


def _run(cpu: int) -> dict:
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(cpu)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs at least 2 CPUs to pin one thread apart")
def test_control_thread_alone_on_its_cpu_and_helpers_off_it():
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1]
    out = _run(cpu)
    assert out["steps"]["cpu_affinity"]["ok"], out["steps"]
    assert out["control"] == [cpu]
    assert out["helper"] == [c for c in allowed if c != cpu]
    assert out["later"] == [cpu]  # a thread the control thread starts later shares its CPU


def test_a_cpu_the_process_may_not_use_is_reported_and_nothing_moves():
    allowed = sorted(os.sched_getaffinity(0))
    out = _run(1023)
    step = out["steps"]["cpu_affinity"]
    assert not step["ok"] and "loop.cpu 1023" in step["detail"] and "-1" in step["detail"]
    assert out["control"] == allowed and out["helper"] == allowed


def test_off_by_default():
    out = _run(-1)
    assert "cpu_affinity" not in out["steps"]


# --- step_aside: a thread the control thread starts later steps below the loop


def in_thread(fn):
    out: dict = {}

    def run():
        try:
            out["value"] = fn()
        except Exception as exc:  # reported to the test below
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_a_thread_of_a_fifo_thread_steps_down_to_sched_other_off_the_loop_cpu():
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: there is no other CPU to step aside to")
    try:
        in_thread(lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1)))
    except PermissionError:
        pytest.skip("SCHED_FIFO not permitted here (needs root or CAP_SYS_NICE)")
    loop_cpu = min(os.sched_getaffinity(0))

    def as_the_planner_thread():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # as if started by the control thread
        os.sched_setaffinity(0, {loop_cpu})
        step_aside(loop_cpu)
        return os.sched_getscheduler(0), os.sched_getaffinity(0), os.getpriority(os.PRIO_PROCESS, 0)

    policy, cpus, nice = in_thread(as_the_planner_thread)
    assert policy == os.SCHED_OTHER
    assert loop_cpu not in cpus and cpus
    assert nice >= 10
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread is untouched
