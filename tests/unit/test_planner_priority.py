"""The planner's thread steps aside from the loop before it starts any worker process."""

from __future__ import annotations

import os
import threading

import pytest

from trms_rt.planner import step_aside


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
