"""The model trial the planner simulates: the same samples as run_trial, and resumable to the bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trms_rt.backends.sim import SimBackend
from trms_rt.config import load_config
from trms_rt.planning.model_trial import model_start, simulate
from trms_rt.runtime.trials import initial_feedforward, make_scenario, run_trial

ROOT = Path(__file__).resolve().parents[2]
SEED = 7


def through_run_trial(cfg, sc, feedforward):
    backend = SimBackend(cfg, SEED)
    pose = cfg.trial.initial_angles_rad
    backend.begin_trial(pose, 0)
    return run_trial(sc, backend, pose, feedforward)


@pytest.fixture(scope="module", params=["trms.yaml", "trms_two_dof.yaml"])
def case(request):
    """(cfg, scenario, model trial, a feedforward that completes the trial); two_dof homes first."""
    cfg = load_config(ROOT / "config" / request.param)
    sc = make_scenario(cfg)
    return (
        cfg,
        sc,
        model_start(sc, SEED, cfg.trial.initial_angles_rad),
        initial_feedforward(sc, cfg.trial.initial_angles_rad),
    )


def test_the_model_trial_is_run_trial_on_the_sim_backend_to_the_bit(case):
    cfg, sc, trial, ff = case
    rec = through_run_trial(cfg, sc, ff)
    angles, _ = simulate(sc, trial, ff)
    assert rec.aborted is None and angles.shape == rec.angles_rad.shape == (sc.n_inner + 1, 2)
    assert np.array_equal(angles, rec.angles_rad)
    assert np.array_equal(trial.learning_reference_rad, rec.learning_reference_rad)


def test_where_run_trial_stops_the_model_trial_turns_to_nan():
    cfg = load_config(ROOT / "config" / "trms_two_dof.yaml")
    sc = make_scenario(cfg)
    ff = np.zeros((sc.n_outer, 2))  # no feedforward: the yaw error passes trial.max_error_rad
    rec = through_run_trial(cfg, sc, ff)
    angles, _ = simulate(sc, model_start(sc, SEED, cfg.trial.initial_angles_rad), ff)
    n = len(rec.angles_rad)
    assert "error bound" in rec.aborted and n < sc.n_inner + 1
    assert np.array_equal(angles[:n], rec.angles_rad)  # the sample that crossed is kept, as there
    assert np.isnan(angles[n:]).all()


def test_a_run_resumed_from_a_kept_state_is_the_rest_of_the_whole_run(case):
    _, sc, trial, ff = case
    whole, kept = simulate(sc, trial, ff, keep=[1000, 2000])
    assert sorted(kept) == [1000, 2000]
    for cycle in (1000, 2000):
        rest, _ = simulate(sc, trial, ff, kept[cycle])
        assert np.array_equal(rest, whole[cycle:])
    part, _ = simulate(sc, trial, ff, kept[1000], last_cycle=1500)
    assert np.array_equal(part, whole[1000:1501])
    again, _ = simulate(sc, trial, ff, kept[1000])  # the state is not used up by a run from it
    assert np.array_equal(again, whole[1000:])


def test_a_changed_feedforward_moves_nothing_before_it(case):
    _, sc, trial, ff = case
    changed = ff.copy()
    changed[150:, 0] += 0.5  # from outer sample 150 = cycle 1500 on
    a, _ = simulate(sc, trial, ff)
    b, _ = simulate(sc, trial, changed)
    assert np.array_equal(a[:1501], b[:1501])  # sample 1500 is measured before μ(150) acts
    assert not np.array_equal(a[1502:], b[1502:])


def test_a_copied_rig_steps_on_its_own():
    cfg = load_config(ROOT / "config" / "trms.yaml")
    sc = make_scenario(cfg)
    rig = model_start(sc, SEED, cfg.trial.initial_angles_rad).start.rig
    state, k, applied, sampled = rig.state, rig.k, list(rig._applied), list(rig._sampled)
    twin = rig.copy()
    twin.apply((2.0, 2.0))
    for _ in range(50):
        twin.step()
    assert rig.state == state and rig.k == k and rig.cmd == (0.0, 0.0)
    assert list(rig._applied) == applied and list(rig._sampled) == sampled  # the delay lines too
    assert twin.state != state
