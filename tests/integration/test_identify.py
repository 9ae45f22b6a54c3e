"""`trms-rt identify` recovers a plant's knobs from a 90 s log of ordinary trials from rest."""

from __future__ import annotations

import copy
import io
from pathlib import Path

import pytest
import yaml

from trms_rt.cli import main

ROOT = Path(__file__).resolve().parents[2]
TRUE = {
    "thrust_scale": 0.8,
    "inertia_scale": 1.3,
    "rotor_inertia_scale": 1.2,
    "friction_scale": 1.4,
    "reverse_thrust_scale": 0.7,
}
CABLE_NM_PER_RAD = 0.003  # ~2x nominal; weakly excited (yaw spans 0.8 rad), so judged within 30 %
MEASUREMENT_DELAY_S = 0.010


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def perturbed_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ident")
    cfg = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    cfg = copy.deepcopy(cfg)
    cfg["plant"].update(TRUE, cable_stiffness_Nm_per_rad=CABLE_NM_PER_RAD)
    cfg["plant"]["sensing"]["measurement_delay_s"] = MEASUREMENT_DELAY_S
    cfg["bus"]["dbc_file"] = str(ROOT / "config" / "trms.dbc")
    (d / "rig.yaml").write_text(yaml.safe_dump(cfg))
    code, _, err = run("simulate", "-c", str(d / "rig.yaml"), "-n", "3", "--log", str(d / "runs.mcap"))
    assert code == 0, err
    return d / "runs.mcap"


def test_identify_recovers_each_knob_within_10_percent_and_the_delay_within_2_ms(perturbed_log, tmp_path):
    code, out, err = run("identify", str(perturbed_log), "-o", str(tmp_path / "fit.yaml"))
    assert code == 0, err
    fit = yaml.safe_load((tmp_path / "fit.yaml").read_text())["plant"]
    for key, true in TRUE.items():
        assert fit[key] == pytest.approx(true, rel=0.10), (key, fit[key], out)
    assert fit["cable_stiffness_Nm_per_rad"] == pytest.approx(CABLE_NM_PER_RAD, rel=0.30), out
    assert fit["sensing"]["measurement_delay_s"] == pytest.approx(MEASUREMENT_DELAY_S, abs=0.002)
    assert "the model's structure fits these logs" in out  # a plant of the model's structure, scaled
    assert "M̄" not in out and "no controller setting is recommended" in out  # it advises nothing it did not check
    before, after = out.split("replay RMS (1 s windows): angles ")[1].split(" rad")[0].split(" → ")
    assert float(after) < 0.25 * float(before)  # the fitted plant replays the log far better
    assert "no better than" not in out
    from trms_rt.cli.common import DEFAULT_CONFIG
    from trms_rt.config import load_config

    applied = load_config([DEFAULT_CONFIG, tmp_path / "fit.yaml"])  # the overlay applies as a layer, as it says
    assert applied.plant.inertia_scale == pytest.approx(fit["inertia_scale"])
    assert f"-c {tmp_path / 'fit.yaml'}" in (tmp_path / "fit.yaml").read_text()


def test_the_nominal_plant_is_found_nominal(tmp_path):
    code, _, err = run("simulate", "-n", "2", "--log", str(tmp_path / "nominal.mcap"))
    assert code == 0, err
    code, out, err = run("identify", str(tmp_path / "nominal.mcap"), "-o", str(tmp_path / "fit.yaml"))
    assert code == 0, err
    fit = yaml.safe_load((tmp_path / "fit.yaml").read_text())["plant"]
    for key in TRUE:
        assert fit[key] == pytest.approx(1.0, rel=0.10), (key, out)
    before, after = (float(x) for x in out.split("replay RMS (1 s windows): angles ")[1].split(" rad")[0].split(" → "))
    # within its bias the fit can replay a nominal log a little worse: then it says to keep the config
    assert ("replays these logs no better than" in out) == (after > before), out


def test_identify_never_overwrites_and_refuses_too_little_data(perturbed_log, tmp_path):
    taken = tmp_path / "fit.yaml"
    taken.write_text("mine\n")
    code, _, err = run("identify", str(perturbed_log), "-o", str(taken))
    assert code == 2 and "exists" in err and taken.read_text() == "mine\n"
    code, _, err = run("simulate", "-n", "1", "--log", str(tmp_path / "short.mcap"), "-c", str(_short_config(tmp_path)))
    assert code == 0, err
    code, _, err = run("identify", str(tmp_path / "short.mcap"), "-o", str(tmp_path / "short-fit.yaml"))
    assert code == 1 and "at least 5 s" in err and not (tmp_path / "short-fit.yaml").exists()


def _short_config(tmp_path: Path) -> Path:
    cfg = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    cfg["trial"].update(duration_s=3.0, step_bounds=[])
    cfg["bus"]["dbc_file"] = str(ROOT / "config" / "trms.dbc")
    p = tmp_path / "short.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def test_the_identification_experiment_log_recovers_the_knobs(perturbed_log, tmp_path):
    rig_cfg = perturbed_log.parent / "rig.yaml"  # the perturbed plant of the fixture
    log = tmp_path / "ident.mcap"
    code, out, err = run("experiment", "ident", "-c", str(rig_cfg), "--log", str(log), "--seconds", "90")
    assert code == 0, err
    assert "next: trms-rt identify" in out and (tmp_path / "ident-reference.csv").exists()
    code, out, err = run("identify", str(log), "-o", str(tmp_path / "fit.yaml"))  # the nominal config
    assert code == 0, err
    fit = yaml.safe_load((tmp_path / "fit.yaml").read_text())["plant"]
    for key, true in TRUE.items():
        assert fit[key] == pytest.approx(true, rel=0.10), (key, fit[key], out)
    assert fit["sensing"]["measurement_delay_s"] == pytest.approx(MEASUREMENT_DELAY_S, abs=0.002)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--amplitude", "5", "0.2"], "80 % of the soft limits"),
        (["--amplitude", "nan", "0.2"], "80 % of the soft limits"),
        (["--seconds", "7200"], "at most 3600"),
        (["--seconds", "1e-9"], "give 1 to at most 3600"),  # was a reference.csv_file problem
    ],
)
def test_the_experiment_refuses_what_would_leave_the_limits(extra, needle, tmp_path):
    code, _, err = run("experiment", "ident", "--log", str(tmp_path / "x.mcap"), *extra)
    assert code == 2 and needle in err and not (tmp_path / "x.mcap").exists()


def test_the_experiment_checks_its_log_before_writing_anything(perturbed_log, tmp_path):
    code, _, err = run("experiment", "ident", "--log", str(perturbed_log), "--seconds", "5")
    assert code == 2 and "never overwritten" in err
    assert not perturbed_log.with_name(perturbed_log.stem + "-reference.csv").exists()


def test_the_experiment_refuses_a_device_as_its_log(tmp_path):
    """--log /dev/null wrote /dev/null-reference.csv."""
    code, _, err = run("experiment", "ident", "--log", "/dev/null", "--seconds", "5")
    assert code == 2 and "not a regular file" in err and not Path("/dev/null-reference.csv").exists()


def test_a_failed_experiment_leaves_nothing_that_stops_the_next(tmp_path):
    """A run that failed before its first cycle left an empty log and a CSV: the next was refused "exists"."""
    log = tmp_path / "ident.mcap"
    argv = ("experiment", "ident", "--log", str(log), "--seconds", "5", "--backend", "can")
    argv += ("--interface", "virtual", "--channel", f"nobody-{tmp_path.name}")  # a bus no node is on
    for _ in range(2):  # the second run meets the same failure, not "exists"
        code, _, err = run(*argv)
        assert code == 2 and "exists" not in err, err
        assert not log.exists() and not log.with_name("ident-reference.csv").exists()


def test_identify_says_when_the_models_structure_does_not_fit(tmp_path):
    """Another thrust curve: the scales fit the nearest they can, and identify says the structure does not fit."""
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"plant": {"structure": {"thrust_exponent": [1.7, 1.7]}}}))
    log = tmp_path / "ident.mcap"
    code, _, err = run(
        "experiment", "ident", "-c", str(ROOT / "config" / "trms.yaml"), "-c", str(rig), "--log", str(log)
    )
    assert code == 0, err
    code, out, err = run("identify", str(log), "-o", str(tmp_path / "fit.yaml"))
    assert code == 0, err
    assert "the model's structure does not fit these logs: pitch replays to" in out, out
    assert "does not fit" in (tmp_path / "fit.yaml").read_text().splitlines()[1]


def test_the_fit_verdict_names_each_signal_beyond_its_floor():
    from trms_rt.offline.identify import FITS_WITHIN, ReplayError, fit_verdict

    assert fit_verdict(ReplayError(0, 0, 0.005, 0.005, 1.0, 1.0)) == (True, [])
    fits, words = fit_verdict(ReplayError(0, 0, 0.005, 0.03, 1.0, 5.0))
    assert not fits and len(words) == 2 and words[0].startswith("pitch replays to 0.03 rad")
    assert "main rotor speed" in words[1] and f"{FITS_WITHIN.main_rad_s:g} rad/s" in words[1]
    assert not fit_verdict(ReplayError(0, 0, float("nan"), 0.005, 1.0, 1.0))[0]  # nothing replayed: no fit
