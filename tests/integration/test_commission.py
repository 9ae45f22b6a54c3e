"""`trms-rt commission` on the emulated rig: every step runs, the kept config is a valid overlay, Ctrl-C keeps what was done."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main
from trms_rt.config import load_config
from trms_rt.logs.logread import iter_log

ROOT = Path(__file__).resolve().parents[2]
CFG = str(ROOT / "config" / "trms.yaml")
QUICK = ["--trials", "2", "--score-from", "1", "--ident-seconds", "30"]


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


def cycles(path: Path) -> int:
    return sum(1 for r in iter_log(path) if r.kind == "message" and r.name == "/trms/cycle")


@pytest.mark.slow
def test_on_a_rig_the_model_fits_it_tries_the_two_dof_design_and_writes_a_usable_overlay(tmp_path):
    out_dir = tmp_path / "rig1"
    code, out, err = run("commission", "-c", CFG, "-o", str(out_dir), *QUICK)
    assert code == 0, err
    for step in ("node-check", "identification experiment", "identify", "A/B trials", "figures"):
        assert f"**{step}**" in (out_dir / "report.md").read_text(), step
    report = (out_dir / "report.md").read_text()
    assert "the model's structure fits" in report and "| given | 2 |" in report and "| two_dof | 2 |" in report
    assert cycles(out_dir / "ident.mcap") >= 2900  # 30 s at 100 Hz, beside the start
    assert cycles(out_dir / "ab-1-given.mcap") >= 2 * 2900 and (out_dir / "ab-2-two_dof.mcap").is_file()
    assert "trial 2/2" in err  # a progress line per trial
    cfg = load_config([CFG, out_dir / "rig.yaml"])  # an overlay that loads on the given config
    kept = report.split("## Kept")[1]
    assert ("two_dof" in kept) == (cfg.settle_plan.after_trial > 0)
    assert yaml.safe_load((out_dir / "identified.yaml").read_text())["plant"]["inertia_scale"] > 0
    assert any(p.suffix == ".png" for p in (out_dir / "figures").iterdir())
    assert "rig.yaml" in out


@pytest.mark.slow
def test_on_a_rig_the_model_does_not_fit_it_keeps_the_given_config_and_says_why(tmp_path):
    out_dir = tmp_path / "rig2"
    code, out, err = run("commission", "-c", CFG, "--plant", "first-order rotors", "-o", str(out_dir), *QUICK)
    assert code == 0, err
    report = (out_dir / "report.md").read_text()
    assert "the model's structure does not fit" in report and "A/B trials**: 1 of 1 candidate(s)" in report
    assert yaml.safe_load((out_dir / "rig.yaml").read_text()) == {}
    assert load_config([CFG, out_dir / "rig.yaml"]).settle_plan.after_trial == 0


def test_bad_input_is_refused_before_anything_runs(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("mine")
    for argv, words in (
        (["-o", str(full)], "not an empty directory"),
        (["-o", str(tmp_path / "a"), "--plant", "bogus"], "not a plant variant"),
        (["-o", str(tmp_path / "b"), "--backend", "can", "--plant", "inertia x0.7"], "only with --backend sim"),
        (["-o", str(tmp_path / "c"), "--trials", "3", "--score-from", "5"], "at most --trials"),
    ):
        code, _, err = run("commission", "-c", CFG, *argv)
        assert code == 2 and words in err and "Traceback" not in err, (argv, err)
    assert (full / "x").read_text() == "mine" and not (tmp_path / "a").exists()


@pytest.mark.slow
def test_ctrl_c_stops_the_running_trial_safely_and_keeps_what_was_done(tmp_path):
    out_dir = tmp_path / "rig3"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [sys.executable, "-m", "trms_rt", "commission", "-c", CFG, "-o", str(out_dir)]
    argv += ["--trials", "60", "--ident-seconds", "30"]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert p.stderr is not None
    lines = []
    deadline = time.monotonic() + 120
    for line in p.stderr:  # wait until the A/B trials run
        lines.append(line)
        if "given trial 2/60" in line or time.monotonic() > deadline:
            break
    p.send_signal(signal.SIGINT)
    out, rest = p.communicate(timeout=60)
    err = "".join(lines) + rest
    assert p.returncode == 130, err
    report = (out_dir / "report.md").read_text()
    assert "**Interrupted** (by SIGINT)" in report and "identification experiment" in report
    assert not (out_dir / "rig.yaml").exists()  # nothing to compare with: nothing is kept
    assert cycles(out_dir / "ab-1-given.mcap") >= 2 * 2900 and cycles(out_dir / "ident.mcap") > 0
    assert "Traceback" not in err
