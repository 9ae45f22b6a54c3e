"""`trms-rt log export` and `trms_rt.log_frames`: a log's cycles read back by scipy, pandas (and Octave)."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import trms_rt
from trms_rt.cli import main
from trms_rt.logs.logread import iter_log
from trms_rt.offline.export import NAMES, TEXT, UNITS

ROOT = Path(__file__).resolve().parents[2]
CFG = str(ROOT / "config" / "trms.yaml")


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def log10(tmp_path_factory) -> tuple[Path, Counter]:
    d = tmp_path_factory.mktemp("export")
    code, _, err = run("simulate", "-c", CFG, "-n", "10", "--no-progress", "--log", str(d / "ten.mcap"))
    assert code == 0, err
    cycles = Counter(r.value["trial"] for r in iter_log(d / "ten.mcap") if r.name == "/trms/cycle")
    assert sorted(cycles) == list(range(1, 11))
    return d / "ten.mcap", cycles


def test_mat_holds_one_struct_per_trial_with_every_logged_cycle(log10, tmp_path):
    import scipy.io

    log, cycles = log10
    code, out, err = run("log", "export", str(log), "-o", str(tmp_path / "ten.mat"))
    assert code == 0 and "30000 cycles of 10 trial(s)" in out, err
    m = scipy.io.loadmat(tmp_path / "ten.mat", squeeze_me=True, struct_as_record=False)
    assert list(m["trials"]) == list(range(1, 11))
    for k, n in cycles.items():
        t = m[f"trial_{k}"]
        for name in NAMES:
            assert len(getattr(t, name)) == n, (k, name)
        assert t.summary.trial == k and t.summary.rms_rad_yaw > 0
        assert set(t.frame_status) == {"ok"} and np.all(np.diff(t.sample) == 1)
    assert m["units"].yaw_rad == "rad" and m["units"].command_tail_V == "V"
    assert "control:" in m["config_yaml"]


def test_csv_and_parquet_read_back_by_pandas_with_the_same_values(log10, tmp_path):
    import pandas as pd

    log, cycles = log10
    assert run("log", "export", str(log), "-o", str(tmp_path / "ten.csv"))[0] == 0
    assert run("log", "export", str(log), "-o", str(tmp_path / "ten.parquet"))[0] == 0
    c = pd.read_csv(tmp_path / "ten.csv", keep_default_na=False, na_values=["nan"])
    p = pd.read_parquet(tmp_path / "ten.parquet")
    assert list(c.columns) == [f"{n} [{UNITS[n]}]" for n in NAMES] and list(p.columns) == NAMES
    assert len(c) == len(p) == sum(cycles.values())
    for n in NAMES:
        a, b = c[f"{n} [{UNITS[n]}]"], p[n]
        if n in TEXT:
            assert a.astype(str).tolist() == b.astype(str).tolist(), n
        else:
            np.testing.assert_array_equal(a.to_numpy(float), b.to_numpy(float), err_msg=n)
    import pyarrow.parquet as pq

    f = pq.ParquetFile(tmp_path / "ten.parquet")
    assert f.schema_arrow.field("yaw_rad").metadata[b"unit"] == b"rad"
    assert len(json.loads(f.metadata.metadata[b"trms_rt.trial_summaries"])) == 10
    summaries = (tmp_path / "ten-summaries.jsonl").read_text().splitlines()
    assert [json.loads(s)["trial"] for s in summaries] == list(range(1, 11))
    assert "control:" in (tmp_path / "ten-config.yaml").read_text()


def test_log_frames_gives_a_dataframe_per_trial_with_units(log10):
    log, cycles = log10
    frames = trms_rt.log_frames(log, trials=[3, 4])
    assert sorted(frames) == [3, 4] and len(frames[3]) == cycles[3]
    df = frames[3]
    assert df["saturated_tail"].dtype == bool and df["trial"].eq(3).all()
    assert df.attrs["units"]["yaw_rate_rad_s"] == "rad/s" and df.attrs["summary"]["trial"] == 3


def test_a_trial_selection_exports_only_those_and_names_one_that_is_not_there(log10, tmp_path):
    import pandas as pd

    log, cycles = log10
    code, out, err = run("log", "export", str(log), "--trial", "2", "--trial", "12", "-o", str(tmp_path / "t.csv"))
    assert code == 1 and "no cycle of trial(s) 12" in err
    assert set(pd.read_csv(tmp_path / "t.csv")["trial [1]"]) == {2} and f"{cycles[2]} cycles" in out


def test_a_killed_log_exports_what_it_can_read_and_says_what_it_skipped(log10, tmp_path):
    import scipy.io

    log, _ = log10
    cut = tmp_path / "killed.mcap"
    data = log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # the writer killed half way: no index, a torn chunk
    code, out, err = run("log", "export", str(cut), "-o", str(tmp_path / "k.mat"))
    assert code == 1 and "skipped" in err and "Traceback" not in err, err
    m = scipy.io.loadmat(tmp_path / "k.mat", squeeze_me=True, struct_as_record=False)
    assert len(m["trials"]) >= 3 and len(m["trial_1"].yaw_rad) == 3000


def test_bad_output_names_are_refused_and_nothing_is_written_over(log10, tmp_path):
    log, _ = log10
    code, _, err = run("log", "export", str(log), "-o", str(tmp_path / "x.xlsx"))
    assert code == 2 and ".mat, .csv, .parquet" in err
    (tmp_path / "mine.mat").write_text("mine")
    code, _, err = run("log", "export", str(log), "-o", str(tmp_path / "mine.mat"))
    assert code == 2 and "exists" in err and (tmp_path / "mine.mat").read_text() == "mine"
    (tmp_path / "b-config.yaml").write_text("mine")
    code, _, err = run("log", "export", str(log), "-o", str(tmp_path / "b.csv"))
    assert code == 2 and "b-config.yaml" in err and not (tmp_path / "b.csv").exists()
    code, _, err = run("log", "export", str(tmp_path / "mine.mat"), "-o", str(tmp_path / "c.csv"))
    assert code == 2 and "Traceback" not in err


@pytest.mark.skipif(shutil.which("octave-cli") is None, reason="Octave is not installed (apt-get install octave)")
def test_octave_loads_the_mat_file(log10, tmp_path):
    log, cycles = log10
    assert run("log", "export", str(log), "-o", str(tmp_path / "ten.mat"))[0] == 0
    script = f"S = load('{tmp_path / 'ten.mat'}'); printf('%d %d %s\\n', numel(S.trial_3.yaw_rad), S.trial_3.summary.trial, S.units.yaw_rad);"
    got = subprocess.run(["octave-cli", "--no-gui", "--eval", script], capture_output=True, text=True, timeout=120)
    assert got.returncode == 0, got.stderr
    assert got.stdout.split() == [str(cycles[3]), "3", "rad"]
