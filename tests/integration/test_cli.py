"""The trms-rt command line, in-process and through the installed console script."""

import io
import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main


def run(*argv):
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


def test_simulate_json_lines(shipped_config_path):
    code, out, err = run("simulate", "-c", str(shipped_config_path), "--trials", "2", "--json")
    assert code == 0, err
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["trial"] for r in rows] == [1, 2]
    for r in rows:
        assert set(r) == {
            "trial",
            "rms_rad",
            "max_abs_error_rad",
            "learning_rms_rad",
            "steps",
            "saturation_share",
            "update",
            "update_reason",
            "aborted",
            "overruns",
            "wall_s",
        }
        assert set(r["rms_rad"]) == {"yaw", "pitch"}
        assert {s["axis"] for s in r["steps"]} == {"yaw", "pitch"}
        assert r["update"] in ("accepted", "rejected")


def test_simulate_table(shipped_config_path):
    code, out, _ = run("simulate", "-c", str(shipped_config_path), "--trials", "1", "--ilc", "p_type")
    assert code == 0
    assert "law p_type" in out and "RMS yaw" in out and "x real time" in out
    assert out.count("\n") >= 5


def test_simulate_rejects_zero_trials(shipped_config_path):
    code, _, err = run("simulate", "-c", str(shipped_config_path), "--trials", "0")
    assert code == 2 and "from 1 to" in err


def test_bad_config_refuses_with_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"control": {"gamma1": [0, 1]}, "ilc": {"law": "pid"}}))
    code, _, err = run("simulate", "-c", str(p))
    assert code == 2
    assert "control.gamma1[0]" in err and "ilc.law" in err
    code, _, err = run("check-config", str(p))
    assert code == 2 and "2 problem(s)" in err


def test_check_config_ok(shipped_config_path):
    code, out, _ = run("check-config", str(shipped_config_path))
    assert code == 0 and out.strip().endswith("OK")


def test_missing_config(tmp_path):
    code, _, err = run("design", "-c", str(tmp_path / "missing.yaml"))
    assert code == 2 and "not found" in err


def test_design_json(shipped_config_path):
    code, out, _ = run("design", "-c", str(shipped_config_path), "--json")
    assert code == 0
    rep = json.loads(out)
    assert rep["A_hurwitz"] and rep["theorem2_p_type_schur"]
    assert rep["law_monotonic"]
    for ax in rep["axes"].values():
        assert ax["p_type_rho_phi"] == pytest.approx(ax["p_type_rho_phi_numeric"])


def test_design_text(shipped_config_path):
    code, out, _ = run("design", "-c", str(shipped_config_path))
    assert code == 0 and "Theorem 2" in out and "eig(A)" in out


def test_show_config_is_a_valid_template(tmp_path):
    code, out, _ = run("show-config")
    assert code == 0
    p = tmp_path / "t.yaml"
    p.write_text(out)
    code, _, err = run("check-config", str(p))
    assert code == 2 and "bus.dbc_file" in err and "not found" in err  # check-config opens the DBC too
    shutil.copy(Path(__file__).resolve().parents[2] / "config" / "trms.dbc", tmp_path / "trms.dbc")
    assert run("check-config", str(p))[0] == 0


@pytest.mark.skipif(shutil.which("trms-rt") is None, reason="console script not installed (pip install -e .)")
def test_console_script_help():
    res = subprocess.run(["trms-rt", "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    for cmd in ("simulate", "design", "check-config", "show-config", "emulate", "hub", "hil", "examples:"):
        assert cmd in res.stdout


def test_run_refuses_a_resume_file_it_cannot_use_before_it_opens_the_bus(tmp_path, shipped_config_path):
    bad = tmp_path / "ff.json"
    bad.write_bytes(b"\xff\xfe not json")
    (tmp_path / "adir").mkdir()
    for path, why in (
        (bad, "is not UTF-8"),
        (tmp_path / "adir", "not a regular file"),
        (tmp_path / "no.json", "not found"),
    ):
        code, _, err = run("run", "-c", str(shipped_config_path), "--trials", "1", "--resume", str(path))
        assert code == 2 and why in err and "leave out --resume" in err, err
        assert "bus.interface" not in err  # refused before any bus was opened
    assert bad.read_bytes() == b"\xff\xfe not json"  # an operator's file stays where and what it was


def test_a_reader_that_stops_early_ends_the_run_quietly(shipped_config_path):
    exe = shutil.which("trms-rt")
    if exe is None:
        pytest.skip("the trms-rt console script is not installed (pip install -e .)")
    proc = subprocess.Popen(
        [exe, "simulate", "-c", str(shipped_config_path), "-n", "20", "--json", "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stdout.readline().startswith(b'{"trial": 1')
    proc.stdout.close()  # as `| head -1` does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141 and err == b"", err


@pytest.mark.parametrize(
    "service, words",
    [
        ({"control_socket": "/tmp/" + "d" * 120 + "/control.sock"}, "service.control_socket"),
        ({"state_dir": "FILE"}, "service.state_dir"),
        ({"log_dir": "/proc/no-such-dir"}, "service.log_dir"),
    ],
)
def test_serve_names_a_service_path_it_cannot_use_before_it_locks_or_opens_the_bus(
    tmp_path, config_file, service, words
):
    (tmp_path / "FILE").write_text("x")
    paths = {"control_socket": str(tmp_path / "ctl.sock"), "state_dir": str(tmp_path / "state")}
    paths["log_dir"] = str(tmp_path / "logs")
    cfg = config_file(
        {"service": {**paths, **{k: str(tmp_path / v) if v == "FILE" else v for k, v in service.items()}}}
    )
    code, _, err = run("serve", "-c", str(cfg))
    assert code == 2 and words in err and "bus.interface" not in err, err
    assert not (tmp_path / "ctl.sock.lock").exists()  # refused before the instance lock


def test_an_output_file_is_written_whole_and_never_over_one_made_meanwhile(tmp_path):
    from trms_rt.cli.common import write_new_file
    from trms_rt.errors import LogError

    out = tmp_path / "rig.yaml"
    write_new_file("-o", out, "a: 1\n")
    assert out.read_text() == "a: 1\n"
    with pytest.raises(LogError, match="exists"):  # as if another run wrote it after the first check
        write_new_file("-o", out, "b: 2\n")
    assert out.read_text() == "a: 1\n" and sorted(p.name for p in tmp_path.iterdir()) == ["rig.yaml"]
    with pytest.raises(LogError, match="cannot be written"):
        write_new_file("-o", tmp_path / "missing" / "x.yaml", "c: 3\n")


@pytest.mark.parametrize("address", ["", " ", ":"])
def test_an_empty_live_address_is_refused_not_taken_as_no_live_view(shipped_config_path, address):
    code, _, err = run("hil", "-c", str(shipped_config_path), "-n", "1", "--live", address)
    assert code == 2 and "give [HOST:]PORT" in err, err


@pytest.mark.parametrize(
    "argv",
    [
        ("simulate", "-c", ""),
        ("simulate", "--log", " "),
        ("simulate", "--backend", "can", "--channel", ""),
        ("simulate", "--backend", "can", "--interface", ""),
        ("node-check", "--channel", ""),
        ("run", "--resume", ""),
        ("serve", "--interface", ""),
        ("ctl", "status", "--socket", ""),
        ("tune", "-o", "tuned.yaml", "--scheduler", ""),
        ("check-config", ""),
        ("log", "info", ""),
        ("report", "", "-o", "out"),
        ("identify", "-o", "", "run.mcap"),
    ],
)
def test_an_empty_value_is_refused_not_taken_for_the_default_or_the_working_directory(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written anywhere else, and nothing is expected here
    code, _, err = run(*argv)
    assert code == 2 and "is empty: give a value" in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "argv",
    [
        ("hub", "--timing", "-"),
        ("emulate", "--timing", "-", "--seconds", "1"),
        ("simulate", "--log", "-"),
        ("log", "info", "-"),
        ("replay", "-"),
        ("identify", "-o", "-", "run.mcap"),
        ("check-config", " - "),
    ],
)
def test_a_dash_is_refused_not_taken_for_a_file_named_dash(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(*argv)
    assert code == 2 and "'-' (standard input/output) is not read or written here" in err, err
    assert list(tmp_path.iterdir()) == []


def test_serve_refuses_an_empty_live_address_too(shipped_config_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # serve opens its log and state here before it looks at --live
    code, _, err = run("serve", "-c", str(shipped_config_path), "--live", "")
    assert code == 2 and "give [HOST:]PORT" in err, err


def test_init_writes_a_config_and_dbc_that_load_and_never_writes_over_anything(tmp_path):
    from trms_rt.config import load_config

    d = tmp_path / "rig"
    code, out, err = run("init", str(d))
    assert code == 0 and sorted(p.name for p in d.iterdir()) == ["trms.dbc", "trms.yaml"], err
    assert load_config(d / "trms.yaml").bus.dbc_file == str(d / "trms.dbc")
    code, _, err = run("check-config", str(d / "trms.yaml"))
    assert code == 0, err
    (d / "trms.yaml").write_text("mine\n")
    code, _, err = run("init", str(d))
    assert code == 2 and "already exist" in err and (d / "trms.yaml").read_text() == "mine\n"
    (tmp_path / "afile").write_text("x")
    code, _, err = run("init", str(tmp_path / "afile"))
    assert code == 2 and "not a directory" in err
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    code, _, err = run("init", str(tmp_path / "dangling"))
    assert code == 2 and "symlink to nothing" in err and not (tmp_path / "nowhere").exists()


def test_init_leaves_a_file_that_appears_while_it_runs(tmp_path, monkeypatch):
    import trms_rt.newfile as newfile

    real = newfile.publish_new

    def racing(tmp, dst):  # another process makes trms.dbc between init's check and its write
        if dst.name == "trms.dbc":
            dst.write_text("theirs\n")
        return real(tmp, dst)

    monkeypatch.setattr(newfile, "publish_new", racing)
    code, _, err = run("init", str(tmp_path / "rig"))
    assert code == 2 and "appeared while init ran" in err
    assert (tmp_path / "rig" / "trms.dbc").read_text() == "theirs\n"
    assert not [p for p in (tmp_path / "rig").iterdir() if p.name.endswith(".tmp")]
