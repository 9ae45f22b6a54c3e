"""Reference generators and the feasible (learning) reference."""

import numpy as np
import pytest

from trms_rt.config import ReferenceConfig
from trms_rt.control.references import learning_reference, load_csv, quintic, ramped_step, raw_reference
from trms_rt.errors import ConfigError

T = np.arange(3001) * 0.01


def test_square_is_the_papers_scenario():
    r = raw_reference(ReferenceConfig(), T)
    assert np.all(r[T < 15.0] == 0.4)
    assert np.all(r[(T >= 15.0) & (T < 30.0)] == -0.4)
    assert r[-1, 0] == 0.4  # t = 30 s starts the next period


def test_quintic_endpoints():
    assert quintic(np.array([0.0]))[0] == 0.0 and quintic(np.array([1.0]))[0] == 1.0
    assert quintic(np.array([0.5]))[0] == pytest.approx(0.5)


def test_feasible_reference_is_smooth_and_reaches_the_levels():
    c = ReferenceConfig(transition_s=(3.0, 2.0), start_transition_s=6.0)
    raw = raw_reference(c, T)
    r = learning_reference(c, T, raw, (0.4, -0.5))
    assert r[0, 1] == pytest.approx(-0.5) and r[0, 0] == pytest.approx(0.4)
    assert np.max(np.abs(np.diff(r, axis=0))) < 0.01  # no jumps at 100 Hz
    assert r[T == 10.0][0, 1] == pytest.approx(0.4)
    assert r[T == 17.0][0, 1] == pytest.approx(-0.4)  # pitch done 2 s after the step
    assert r[T == 18.0][0, 0] == pytest.approx(-0.4)  # yaw done 3 s after the step


def test_learn_on_raw_is_the_raw_reference():
    c = ReferenceConfig(learn_on="raw")
    raw = raw_reference(c, T)
    assert learning_reference(c, T, raw, (0.0, 0.0)) is raw


def test_sine_and_smoothed_square():
    s = raw_reference(ReferenceConfig(kind="sine"), T)
    assert s[T == 7.5][0, 0] == pytest.approx(0.4)
    sm = raw_reference(ReferenceConfig(kind="smoothed_square", transition_s=(2.0, 2.0)), T)
    assert np.max(np.abs(np.diff(sm, axis=0))) < 0.01


def test_csv_reference(tmp_path):
    p = tmp_path / "ref.csv"
    p.write_text("t_s,yaw_rad,pitch_rad\n0,0,0\n10,0.5,-0.2\n30,0.5,-0.2\n")
    r = raw_reference(ReferenceConfig(kind="csv", csv_file=str(p)), T)
    assert r[T == 5.0][0].tolist() == pytest.approx([0.25, -0.1])


@pytest.mark.parametrize(
    "text,msg",
    [
        ("0,1,2\nx,y\n", "line 2"),
        ("0,1,2\n", "at least 2"),
        ("0,1,2\n0,1,2\n", "strictly increasing"),
        ("t_s,pitch_rad,yaw_rad\n0,0,0\n30,0.4,0\n", "the header is"),  # read in order, the axes would swap
        ("t_s,yaw_rad,pitch_rad,extra\n0,0,0,1\n30,0,0,1\n", "the header is"),
        ("0,0,0,1\n30,0,0,1\n", "the header is"),  # a fourth number is not dropped
        ("t_s,yaw_rad,pitch_rad\n0,0,0\n30,0,0,5\n", "line 3"),
    ],
)
def test_bad_csv(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ConfigError, match=msg):
        load_csv(str(p))


@pytest.mark.parametrize(
    "text",
    [
        "time,Yaw [rad],Pitch [rad]\n0,0.1,0.2\n30,0.1,0.2\n",
        "\ufefft_s,yaw_rad,pitch_rad\n0,0.1,0.2\n30,0.1,0.2\n",  # a byte-order mark
        "t_s,yaw_rad,pitch_rad,\n0,0.1,0.2,\n30,0.1,0.2,\n",  # a spreadsheet's trailing separator
        "# comment\n0,0.1,0.2\n30,0.1,0.2\n",
    ],
)
def test_a_csv_of_time_yaw_pitch_is_read_with_or_without_a_header(tmp_path, text):
    p = tmp_path / "ref.csv"
    p.write_text(text, encoding="utf-8")
    t, v = load_csv(str(p))
    assert t.tolist() == [0.0, 30.0] and v.tolist() == [[0.1, 0.2], [0.1, 0.2]]


def test_a_csv_that_does_not_cover_the_trial_is_refused_not_held(tmp_path):
    p = tmp_path / "ref.csv"
    p.write_text("t_s,yaw_rad,pitch_rad\n0,0,0\n10,0.5,-0.2\n")
    with pytest.raises(ConfigError, match="covers t_s 0 to 10 s and the trial runs 0 to 30 s"):
        raw_reference(ReferenceConfig(kind="csv", csv_file=str(p)), T)
    p.write_text("t_s,yaw_rad,pitch_rad\n1,0,0\n30,0.5,-0.2\n")
    with pytest.raises(ConfigError, match="covers t_s 1 to 30 s"):
        raw_reference(ReferenceConfig(kind="csv", csv_file=str(p)), T)


def test_missing_csv_names_the_key(tmp_path):
    with pytest.raises(ConfigError, match="reference.csv_file"):
        load_csv(str(tmp_path / "none.csv"))


@pytest.mark.parametrize("accel, decel", [(0.15, 0.35), (0.5, 0.5), (0.3, 0.2), (0.01, 0.01)])
def test_ramped_step_rises_holds_and_falls_smoothly(accel, decel):
    s = np.linspace(0.0, 1.0, 20001)
    p = ramped_step(s, accel, decel)
    v = np.gradient(p, s)
    a = np.gradient(v, s)
    assert p[0] == 0.0 and p[-1] == pytest.approx(1.0, abs=1e-12) and np.all(np.diff(p) >= 0)
    assert v.max() == pytest.approx(1.0 / (1.0 - 0.5 * (accel + decel)), rel=1e-3)  # the plateau speed
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3  # starts and ends at rest
    assert np.max(np.abs(np.diff(a))) < 0.05 * np.max(np.abs(a))  # no jump in acceleration
    held = (s > accel + 0.01) & (s < 1.0 - decel - 0.01)
    assert np.allclose(v[held], v.max(), rtol=1e-6)


def test_a_ramped_yaw_step_asks_for_less_speed_than_the_quintic_in_the_same_time():
    quint = ReferenceConfig(transition_s=(3.2, 2.5))
    ramped = ReferenceConfig(
        transition_s=(3.2, 2.5), transition_accel_fraction=(0.15, 0.0), transition_decel_fraction=(0.35, 0.0)
    )
    raw = raw_reference(quint, T)
    rq, rr = (learning_reference(c, T, raw, (0.4, 0.4)) for c in (quint, ramped))
    speed_q, speed_r = (np.max(np.abs(np.gradient(r[:, 0], T))) for r in (rq, rr))
    assert speed_r < 0.8 * speed_q  # 1/(1 - 0.25) = 1.33 of the mean speed, against the quintic's 1.875
    assert np.array_equal(rq[:, 1], rr[:, 1])  # pitch keeps its quintic
    after = T >= 15.0 + 3.2
    assert np.allclose(rr[after & (T < 29.9), 0], -0.4)  # both reach the level at the transition's end


@pytest.mark.parametrize("accel, decel", [(0.2, 0.0), (0.0, 0.3), (0.6, 0.5)])
def test_speed_fractions_must_come_as_a_pair_that_fits_the_transition(accel, decel):
    from trms_rt.config import validate

    _, errors = validate(
        {"reference": {"transition_accel_fraction": [accel, 0], "transition_decel_fraction": [decel, 0]}}
    )
    assert len(errors) == 1 and "transition_accel_fraction[0]" in errors[0] and "both 0" in errors[0]


#: Pitch followed its learning reference into a later step's band up to 0.18 s behind it
#: (32 seeds, trials 6-10 of config/trms_two_dof.yaml; docs/design.md §6, "The pitch reference of
#: the later steps"): a reference that is not in the band by then leaves pitch late of 1.05x.
PITCH_LAG_S = 0.18


@pytest.mark.parametrize("name", ["trms_two_dof.yaml"])  # the two-period config keeps 2.497 s (§6)
def test_the_two_dof_pitch_reference_leaves_its_lag_inside_1p05x_of_each_later_bound(name):
    from pathlib import Path

    from trms_rt.config import load_config
    from trms_rt.control.metrics import step_metrics
    from trms_rt.runtime.trials import make_scenario

    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / name)
    sc = make_scenario(cfg)
    start = cfg.trial.initial_angles_rad
    learn = learning_reference(cfg.reference, sc.t_s, sc.raw_reference, start)
    # the reference judged as the trials judge pitch: in its band from then to the next step
    steps = step_metrics(
        sc.t_s, learn, sc.raw_reference, start, cfg.trial.settle_band, cfg.trial.step_bounds, cfg.control.sample_time_s
    )
    later = [m for m in steps if m.axis == "pitch" and m.t_s > 0 and m.bound_s is not None]
    assert later
    for m in later:
        assert m.settling_s is not None and m.settling_s <= 1.05 * m.bound_s - PITCH_LAG_S, m
