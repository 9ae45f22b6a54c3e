"""`simulate --log` end to end: read back with the mcap reader, SIGKILL + recover, disk full, report."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from trms_rt.cli import main
from trms_rt.logs.logread import read_log
from trms_rt.offline.logtools import check_cycles
from trms_rt.offline.report import FIGURES, report_data

TRIALS = 10
SAMPLES = 3000  # 30 s at 100 Hz


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def ten_trial_log(tmp_path_factory, shipped_config_path) -> tuple[Path, list[dict]]:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    code, out, err = run(
        "simulate", "-c", str(shipped_config_path), "--trials", str(TRIALS), "--json", "--log", str(path)
    )
    assert code == 0, err
    assert "0 dropped" in err
    return path, [json.loads(line) for line in out.splitlines()]


def test_every_cycle_is_logged_in_order_and_summaries_equal_the_json(ten_trial_log):
    path, rows = ten_trial_log
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        cycles = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/trms/cycle"])]
        summaries = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/trms/trial_summary"])]
        ffs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/trms/ilc_feedforward"])]
    assert len(cycles) == TRIALS * SAMPLES
    assert [(c["trial"], c["sample"]) for c in cycles] == [(k, i) for k in range(1, TRIALS + 1) for i in range(SAMPLES)]
    stamps = [c["timestamp"]["sec"] * 10**9 + c["timestamp"]["nsec"] for c in cycles]
    assert np.all(np.diff(stamps) == 10_000_000)  # one Ts apart, no gaps, across trial boundaries too
    for s in summaries:
        s.pop("timestamp")
    assert summaries == rows
    assert [f["trial"] for f in ffs] == list(range(1, TRIALS + 1))
    assert all(len(f["mu_yaw"]) == 300 for f in ffs)  # 30 s at the 0.1 s outer-loop period
    # the feedforward each cycle ran with is the logged trial feedforward
    k5 = [c for c in cycles if c["trial"] == 5]
    assert k5[1234]["feedforward"]["yaw"] == pytest.approx(ffs[4]["mu_yaw"][123])


def test_log_info_reports_a_complete_log(ten_trial_log):
    path, _ = ten_trial_log
    code, out, _ = run("log", "info", str(path))
    assert code == 0, out
    assert f"/trms/cycle {TRIALS * SAMPLES:12d}".replace(" ", "") in out.replace(" ", "")
    assert f"trials: {TRIALS}" in out and "problems: none" in out
    assert "config.yaml" in out and "trms.dbc" in out


def test_report_figures_show_the_logged_data(ten_trial_log, tmp_path):
    path, rows = ten_trial_log
    code, out, err = run("report", str(path), "-o", str(tmp_path), "--trial", "3")
    assert code == 0, err
    files = [Path(line) for line in out.splitlines()]
    expected = {name for name, *_ in FIGURES} | {
        "fig10_main_rotor.png",
        "fig11_tail_rotor.png",
        "convergence.png",
        "summary.md",
    }
    assert {f.name for f in files} == expected
    for f in files:
        if f.suffix == ".png":
            assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000
    d = report_data(path, 3)
    log = read_log(path)
    cyc = [c for c in log.messages["/trms/cycle"] if c["trial"] == 3]
    assert d["trial"] == 3 and d["t_s"].shape == (SAMPLES,)
    assert np.array_equal(d["angles"][:, 0], [c["angles_rad"]["yaw"] for c in cyc])
    assert np.allclose(d["error"], d["reference"] - d["angles"])
    assert np.array_equal(d["voltage"][:, 1], [c["command"]["main"] for c in cyc])
    # Fig. 4 shows the square wave: ±0.4 rad yaw and pitch, switching at 15 s
    assert set(np.round(d["reference"][:, 0], 6)) == {0.4, -0.4}
    assert d["reference"][1400, 0] == pytest.approx(-d["reference"][1600, 0])
    # the error RMS behind Fig. 5 is the trial's summary RMS (which also has the final sample at 30 s,
    # measured after the last cycle: hence not exact)
    assert np.sqrt(np.mean(d["error"] ** 2, axis=0)) == pytest.approx(
        [rows[2]["rms_rad"]["yaw"], rows[2]["rms_rad"]["pitch"]], rel=5e-3
    )
    # the convergence curve is the per-trial RMS/max of the run
    assert np.allclose(d["convergence"][:, 1], [r["rms_rad"]["yaw"] for r in rows])
    assert np.allclose(d["convergence"][:, 4], [r["max_abs_error_rad"]["pitch"] for r in rows])
    # Fig. 10: the rotor acceleration is the derivative of the plotted speed
    w = np.array([c["rotor_speed_rad_s"]["main"] for c in cyc])
    assert np.allclose(d["rotor_acceleration"][1:-1, 1], (w[2:] - w[:-2]) / (2 * 0.01))
    md = (tmp_path / "summary.md").read_text()
    assert md.count("\n| ") == TRIALS + 1 and f"{rows[9]['rms_rad']['yaw']:.4f}" in md


def test_sigkill_mid_run_loses_at_most_the_last_second(tmp_path, shipped_config_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trms_rt.cli",
            "simulate",
            "-c",
            str(shipped_config_path),
            "--trials",
            "200",
            "--no-progress",
            "--log",
            str(path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while (not path.exists() or path.stat().st_size < 500_000) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        time.sleep(1.3)
        killed_at_ns = time.monotonic_ns()  # CLOCK_MONOTONIC, the clock of wake_ns
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not read_log(path).indexed
    fixed = tmp_path / "fixed.mcap"
    code, out, err = run("log", "recover", str(path), str(fixed))
    assert code == 0, err
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None  # the seeking reader opens it
        cycles = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/trms/cycle"])]
    _, problems = check_cycles(read_log(fixed))
    assert problems == []
    lost_s = (killed_at_ns - cycles[-1]["wake_ns"]) * 1e-9
    print(f"recovered {len(cycles)} cycles; lost the last {lost_s:.3f} s before SIGKILL")
    assert 0 <= lost_s <= 1.0 + 0.15  # flush period + one writer tick


def write_config(tmp_path: Path, shipped: Path, **log: object) -> Path:
    data = yaml.safe_load(shipped.read_text())
    data["log"] = {**data.get("log", {}), **log}
    data["bus"]["dbc_file"] = str(shipped.parent / data["bus"]["dbc_file"])
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_disk_full_with_policy_continue_finishes_the_run(tmp_path, shipped_config_path):
    cfg = write_config(tmp_path, shipped_config_path, on_error="continue")
    code, out, err = run("simulate", "-c", str(cfg), "--trials", "2", "--json", "--log", "/dev/full")
    assert code == 1, err  # every trial ran, but the log asked for is incomplete: a script must hear of it
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["trial"] for r in rows] == [1, 2] and not any(r["aborted"] for r in rows)
    assert "No space left on device" in err and "policy continue" in err
    assert rows[1]["update"] == "accepted" or "logging" not in rows[1]["update_reason"]


def test_disk_full_with_policy_stop_stops_safely(tmp_path, shipped_config_path):
    cfg = write_config(tmp_path, shipped_config_path, on_error="stop")
    code, out, err = run("simulate", "-c", str(cfg), "--trials", "3", "--json", "--log", "/dev/full")
    assert code == 1
    rows = [json.loads(line) for line in out.splitlines()]
    assert len(rows) == 1  # no further trials without a log
    assert "safe stop" in rows[0]["aborted"] and "No space left" in rows[0]["aborted"]
    assert rows[0]["update"] == "rejected"
