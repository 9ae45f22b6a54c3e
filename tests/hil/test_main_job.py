"""The README quick start's main job, end to end: `trms-rt hil` starts hub + emulator processes."""

import re
import shutil
import subprocess

import pytest


@pytest.mark.skipif(shutil.which("trms-rt") is None, reason="console script not installed (pip install -e .)")
def test_trms_rt_hil_runs_trials_over_the_bus(hil_config):
    path = hil_config({"trial": {"duration_s": 6.0, "step_bounds": [{"t_s": 0.0, "axis": "pitch", "bound_s": 4.4}]}})
    res = subprocess.run(
        ["trms-rt", "hil", "-c", str(path), "--trials", "2", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    rows = [ln for ln in lines if re.match(r"^\s+[12]\s+\d+\.\d{4}\s", ln)]  # per-trial table rows
    assert len(rows) == 2, res.stdout
    assert "over remote:ws://127.0.0.1:" in res.stdout and "(lockstep)" in res.stdout
    assert "frame problems: none" in res.stdout
