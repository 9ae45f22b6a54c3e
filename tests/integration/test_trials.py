"""Offline trials end to end: plant + controller + learning."""

import numpy as np
import pytest

from trms_rt.trials import iterate_trials, make_scenario

PAPER_INNER = {"plant": {"actuator": "ideal_torque"},
               "control": {"actuator": {"output": "torque"}, "estimator": {"mode": "paper_literal"}},
               "ilc": {"initial_feedforward": "zero", "law": "p_type"}}


def test_literal_compensator_diverges_on_appendix_parameters(make_config):
    """DESIGN.md §2.1: τ = μ − φ̂ with unit input gain violates 0 < M̄ < 2M and diverges."""
    cfg = make_config({**PAPER_INNER, "control": {**PAPER_INNER["control"], "input_gain_kgm2": [1.0, 1.0]}})
    (r,) = list(iterate_trials(cfg, 1))
    assert r.aborted is not None and "soft limit" in r.aborted
    assert not r.update.accepted


def test_nominal_input_gain_does_not_diverge(make_config):
    cfg = make_config(PAPER_INNER)  # M̄ = nominal diag(0.062, 0.065)
    (r,) = list(iterate_trials(cfg, 1))
    assert r.aborted is None
    assert max(r.max_abs_error_rad) < 1.0


def test_default_scenario_learns(shipped_config):
    results = list(iterate_trials(shipped_config, 3))
    assert [r.trial for r in results] == [1, 2, 3]
    assert all(r.aborted is None for r in results)
    assert results[2].learning_rms_rad[1] < results[0].learning_rms_rad[1]  # pitch learns
    steps = [(s.axis, s.t_s) for s in results[0].steps]
    assert steps == [("pitch", 0.0), ("yaw", 15.0), ("pitch", 15.0)]
    assert all(s.bound_s for s in results[0].steps)


def test_same_seed_same_result(shipped_config):
    a = next(iterate_trials(shipped_config, 1))
    b = next(iterate_trials(shipped_config, 1))
    c = next(iterate_trials(shipped_config, 1, seed=99))
    assert a.rms_rad == b.rms_rad
    assert a.rms_rad != c.rms_rad


def test_aborted_trial_is_not_learned(make_config):
    cfg = make_config({"trial": {"pitch_limit_rad": 0.45}})  # the 0.4 rad step overshoots this
    results = list(iterate_trials(cfg, 2))
    assert results[0].aborted and not results[0].update.accepted
    assert "trial aborted" in results[0].update.reason


@pytest.mark.parametrize("inertia,thrust", [(0.7, 0.8), (0.7, 1.2), (1.3, 0.8), (1.3, 1.2)])
def test_robust_to_parameter_error(make_config, inertia, thrust):
    """Plant ±30 % inertia, ±20 % thrust against the controller's nominal model (short run;
    the 50-trial run is bench/bench_robustness.py)."""
    cfg = make_config({"plant": {"inertia_scale": inertia, "thrust_scale": thrust}})
    results = list(iterate_trials(cfg, 4))
    assert all(r.aborted is None for r in results)
    assert all(np.isfinite(r.rms_rad).all() for r in results)
    assert results[-1].learning_rms_rad[1] < 0.1


def test_scenario_grid(shipped_config):
    sc = make_scenario(shipped_config)
    assert sc.n_inner == 3000 and sc.per_outer == 10 and sc.n_outer == 300
