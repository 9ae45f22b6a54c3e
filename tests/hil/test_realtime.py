"""Real-time HIL: the node's own safety timeout when the controller process dies."""

from __future__ import annotations

import os
import signal
import subprocess
import time

from hil.harness import armed_rig, simulate_over_can
from hil.harness import wait_event as _wait
from trms_rt.emulator.launcher import child_env
from trms_rt.protocol.conformance import DEADLINE_TOLERANCE_S


def test_node_zeroes_outputs_within_30ms_of_sigkill(transport, hil_config, emulator):
    interface, channel = transport[:2]
    path = hil_config({"trial": {"duration_s": 20.0, "step_bounds": []}})
    argv = simulate_over_can(
        path, "--mode", "realtime", "--interface", interface, "--channel", channel, "--trials", "1"
    )
    emu, events, ctrl = armed_rig(
        lambda: emulator(path, interface, channel, mode="realtime"),
        lambda: subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=child_env()),
        "SIGKILL",
    )
    try:
        os.kill(ctrl.pid, signal.SIGKILL)
        t_kill = time.time()
        zeroed = _wait(events, "outputs_zeroed", timeout_s=5.0, why="timeout")
    finally:
        if ctrl.poll() is None:
            ctrl.kill()
        ctrl.wait()
    after_kill_ms = (zeroed["wall"] - t_kill) * 1e3
    print(
        f"zeroed {after_kill_ms:.1f} ms after SIGKILL, {zeroed['since_last_command_ms']:.1f} ms after the last command"
    )
    # Commands stop when the last one reaches the node: one sent just before the kill may still be
    # crossing the hub at t_kill (measured 7 µs past once), so the 30 ms count from its arrival.
    arrival_after_kill_ms = after_kill_ms - zeroed["since_last_command_ms"]
    assert arrival_after_kill_ms <= 2.0  # no command arrives later than an in-flight one could
    assert 30.0 <= zeroed["since_last_command_ms"] <= 40.0  # the node's rule: 3 missed cycles
    # its timer fires a little after the deadline (44 µs once, when the kill came 2 µs after the last
    # command arrived): the node is held to the tolerance node-check gives a real node's deadline
    assert after_kill_ms <= 30.0 + DEADLINE_TOLERANCE_S * 1e3 + max(arrival_after_kill_ms, 0.0)
