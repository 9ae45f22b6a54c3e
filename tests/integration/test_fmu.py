"""`plant.fmu.file`: an FMU made from the built-in model gives the built-in model's trials; a broken one a clear error."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main

pytest.importorskip("fmpy", reason="fmpy is not installed (pip install 'trms-rt[fmu]')")
pytest.importorskip("pythonfmu", reason="pythonfmu is not installed (pip install pythonfmu): it builds the test FMU")

ROOT = Path(__file__).resolve().parents[2]
CFG = str(ROOT / "config" / "trms.yaml")
SOURCE = ROOT / "tests" / "fmu" / "TrmsPlant.py"


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


def build(src: Path, out_dir: Path, tool: str = "pythonfmu") -> Path:
    got = subprocess.run(
        [sys.executable, "-m", tool, "build", "-f", str(src), "-d", str(out_dir)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert got.returncode == 0, got.stderr
    return out_dir / f"{src.stem}.fmu"


def overlay(d: Path, fmu: Path, **mapping: str) -> str:
    p = d / f"fmu-{len(list(d.glob('fmu-*.yaml')))}.yaml"
    p.write_text(yaml.safe_dump({"plant": {"fmu": {"file": str(fmu), **mapping}}}))
    return str(p)


@pytest.fixture(scope="module")
def fmu(tmp_path_factory) -> Path:
    return build(SOURCE, tmp_path_factory.mktemp("fmu"))


def ratios(jsonl: str) -> list[float | None]:
    return [s["ratio"] for line in jsonl.splitlines() for s in json.loads(line)["steps"]]


def test_an_fmu_of_the_built_in_model_gives_its_trials(fmu, tmp_path):
    t0 = time.perf_counter()
    code, builtin, err = run("simulate", "-c", CFG, "-n", "10", "--json", "--no-progress")
    t_builtin = time.perf_counter() - t0
    assert code == 0, err
    t0 = time.perf_counter()
    code, on_fmu, err = run("simulate", "-c", CFG, "-c", overlay(tmp_path, fmu), "-n", "10", "--json", "--no-progress")
    t_fmu = time.perf_counter() - t0
    assert code == 0, err
    a, b = ratios(builtin), ratios(on_fmu)
    assert len(a) == len(b) == 30 and sum(x is not None for x in a) >= 20
    for x, y in zip(a, b):
        assert (x is None) == (y is None) and (x is None or y == pytest.approx(x, rel=0.01)), (a, b)
    print(f"10 trials: built-in {t_builtin:.2f} s, FMU {t_fmu:.2f} s ({t_fmu / t_builtin:.1f}x)")


def test_an_fmi3_fmu_of_the_built_in_model_gives_its_trials(tmp_path):
    pytest.importorskip("pythonfmu3", reason="pythonfmu3 is not installed (pip install pythonfmu3): it builds the FMU")
    fmu3 = build(ROOT / "tests" / "fmu" / "TrmsPlant3.py", tmp_path, tool="pythonfmu3")
    code, builtin, err = run("simulate", "-c", CFG, "-n", "3", "--json", "--no-progress")
    assert code == 0, err
    code, on_fmu, err = run("simulate", "-c", CFG, "-c", overlay(tmp_path, fmu3), "-n", "3", "--json", "--no-progress")
    assert code == 0, err
    a, b = ratios(builtin), ratios(on_fmu)
    assert len(a) == len(b) == 9
    for x, y in zip(a, b):
        assert (x is None) == (y is None) and (x is None or y == pytest.approx(x, rel=0.01)), (a, b)


@pytest.mark.hil
@pytest.mark.slow
def test_the_emulated_node_runs_the_fmu_behind_the_bus(fmu, tmp_path):
    pytest.importorskip("can_remote", reason="python-can-remote is not installed (the hub extra)")
    code, over_bus, err = run("hil", "-c", CFG, "-c", overlay(tmp_path, fmu), "-n", "3", "--json", "--no-progress")
    assert code == 0, err
    code, builtin, err = run("hil", "-c", CFG, "-n", "3", "--json", "--no-progress")
    assert code == 0, err
    for x, y in zip(ratios(builtin), ratios(over_bus)):
        assert (x is None) == (y is None) and (x is None or y == pytest.approx(x, rel=0.01))


def rewritten(fmu: Path, out: Path, edit) -> Path:
    """A copy of ``fmu`` with its modelDescription.xml passed through ``edit``."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            dst.writestr(item, data)
    return out


def test_a_file_that_is_not_a_usable_fmu_is_a_clear_error(fmu, tmp_path):
    not_zip = tmp_path / "plant.fmu"
    not_zip.write_text("not a zip")
    me = rewritten(
        fmu,
        tmp_path / "me.fmu",
        lambda x: x.replace("<CoSimulation", "<ModelExchange").replace("</CoSimulation>", "</ModelExchange>"),
    )
    fmi1 = rewritten(fmu, tmp_path / "fmi1.fmu", lambda x: x.replace('fmiVersion="2.0"', 'fmiVersion="1.0"'))
    cases = [
        (overlay(tmp_path, tmp_path / "missing.fmu"), "no such file"),
        (overlay(tmp_path, not_zip), "not an FMU"),
        (overlay(tmp_path, me), "model exchange only"),
        (overlay(tmp_path, fmi1), "FMI 1.0; trms-rt runs FMI 2.0 and 3.0"),
        (overlay(tmp_path, fmu, output_yaw="psi"), "plant.fmu.output_yaw 'psi': TrmsPlant.fmu has no such variable"),
        (overlay(tmp_path, fmu, input_tail="yaw"), "plant.fmu.input_tail 'yaw': a output Real"),
    ]
    for layer, words in cases:
        code, _, err = run("simulate", "-c", CFG, "-c", layer, "-n", "1", "--no-progress")
        assert code == 2 and words in err and "Traceback" not in err, (words, err)


def test_a_model_that_fails_a_step_ends_the_run_with_a_message(tmp_path):
    broken = tmp_path / "src" / "TrmsBroken.py"
    broken.parent.mkdir()
    text = (
        SOURCE.read_text()
        .replace("class TrmsPlant(", "class TrmsBroken(")
        .replace("self.fail_at_s = -1.0", "self.fail_at_s = 2.0")
    )
    broken.write_text(text)
    fmu = build(broken, tmp_path)
    code, out, err = run("simulate", "-c", CFG, "-c", overlay(tmp_path, fmu), "-n", "2", "--no-progress")
    assert code != 0 and "Traceback" not in err
    assert "the FMU rig (TrmsBroken.fmu) failed a step at 2" in out + err, out + err


def test_the_settle_planner_plans_on_the_built_in_model_of_an_fmu_rig(fmu):
    from trms_rt.config import load_config
    from trms_rt.sim.fmu import builtin
    from trms_rt.sim.rig import SimulatedRig

    cfg = load_config([CFG])
    with_fmu = cfg.__class__(
        **{
            **cfg.__dict__,
            "plant": cfg.plant.__class__(**{**cfg.plant.__dict__, "fmu": cfg.plant.fmu.__class__(file=str(fmu))}),
        }
    )
    assert builtin(with_fmu).plant.fmu.file == "" and builtin(cfg) is cfg
    rig = SimulatedRig(with_fmu)
    with pytest.raises(TypeError, match="cannot be copied"):
        rig.copy()
    rig.close()
    assert shutil.which("true")  # nothing else: the instance is freed without an error
