"""A plant the simulated rig cannot integrate: the in-process run says so, and the emulated node faults safely."""

from __future__ import annotations

import subprocess
import sys

from trms_rt.emulator.launcher import child_env

DIVERGING = {"plant": {"k_g": 1e30}}  # schema-valid; the gyroscopic term explodes as the rotors spin up


def test_simulate_names_the_plant_parameters_instead_of_a_math_error(hil_config):
    path = hil_config(DIVERGING)
    res = subprocess.run(
        [sys.executable, "-m", "trms_rt", "simulate", "-c", str(path), "-n", "1", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
        env=child_env(),
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr and "bug" not in res.stderr, res.stderr
    assert "the simulated rig diverged" in res.stderr and "plant parameters (plant.*)" in res.stderr


def test_the_emulated_node_reports_fault_and_the_trial_stops_safely(hil_config):
    path = hil_config(DIVERGING)
    res = subprocess.run(
        [sys.executable, "-m", "trms_rt", "hil", "-c", str(path), "-n", "2", "--no-progress", "--json"],
        capture_output=True,
        text=True,
        timeout=240,
        env=child_env(),
    )
    assert "Traceback" not in res.stderr, res.stderr
    assert "the I/O node reports state Fault" in res.stdout, (res.stdout, res.stderr)
    assert "emulator: trms-rt emulate: the simulated rig diverged" in res.stderr  # the operator sees why
