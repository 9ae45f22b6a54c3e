"""Offline trials end to end: plant + controller + learning."""

from pathlib import Path

import numpy as np
import pytest

from trms_rt.backends.sim import SimBackend
from trms_rt.runtime.trials import TrialRun, iterate_trials, make_scenario, run_trial

PAPER_INNER = {
    "plant": {"actuator": "ideal_torque"},
    "control": {"actuator": {"output": "torque"}, "estimator": {"mode": "paper_literal"}},
    "ilc": {"initial_feedforward": "zero", "law": "p_type"},
}


def test_literal_compensator_diverges_on_appendix_parameters(make_config):
    """docs/design.md §1: τ = μ − φ̂ with unit input gain violates 0 < M̄ < 2M and diverges."""
    cfg = make_config({**PAPER_INNER, "control": {**PAPER_INNER["control"], "input_gain_kgm2": [1.0, 1.0]}})
    (r,) = list(iterate_trials(cfg, 1))
    assert r.aborted is not None and r.aborted.startswith("error bound at t=0.0")  # caught within 0.1 s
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


def test_default_scenario_steps_settle_after_learning(shipped_config):
    """Issue 2's figure on the shipped config, default seed: trials 6-10 (the distribution
    over seeds is studies/scenario.py). Pitch within 1.5x of its minimum-time bound; yaw,
    whose bound needs more reverse tail thrust than the rig has, at least beats the paper's
    10 s in 4 of the 5 trials; overshoot within 2 % (+0.5 % for one encoder count of slack)."""
    late = list(iterate_trials(shipped_config, 10))[5:]
    for r in late:
        by = {(s.axis, s.t_s): s for s in r.steps}
        assert by["pitch", 0.0].ratio <= 1.5 and by["pitch", 15.0].ratio <= 1.5
        assert all(s.overshoot_pct <= 2.5 for s in r.steps)
    yaw = [{(s.axis, s.t_s): s for s in r.steps}["yaw", 15.0].settling_s for r in late]
    assert sum(t is not None and t < 10.0 for t in yaw) >= 4, yaw


def test_same_seed_same_result(shipped_config):
    a = next(iterate_trials(shipped_config, 1))
    b = next(iterate_trials(shipped_config, 1))
    c = next(iterate_trials(shipped_config, 1, TrialRun(seed=99)))
    assert a.rms_rad == b.rms_rad
    assert a.rms_rad != c.rms_rad


def test_aborted_trial_is_not_learned(make_config):
    # from rest at -0.3 rad, pitch sags past -0.45 before the main rotor has spun up
    cfg = make_config({"trial": {"pitch_limit_rad": 0.45, "initial_angles_rad": [0.4, -0.3]}})
    results = list(iterate_trials(cfg, 2))
    assert results[0].aborted and not results[0].update.accepted
    assert "trial aborted" in results[0].update.reason


@pytest.mark.parametrize("inertia,thrust", [(0.7, 0.8), (0.7, 1.2), (1.3, 0.8), (1.3, 1.2)])
def test_robust_to_parameter_error(make_config, inertia, thrust):
    """Plant ±30 % inertia, ±20 % thrust against the controller's nominal model (short run;
    the run over every plant variant is `trms-rt evaluate`)."""
    cfg = make_config({"plant": {"inertia_scale": inertia, "thrust_scale": thrust}})
    results = list(iterate_trials(cfg, 4))
    assert all(r.aborted is None for r in results)
    assert all(np.isfinite(r.rms_rad).all() for r in results)
    assert results[-1].learning_rms_rad[1] < 0.1


def test_scenario_grid(shipped_config):
    sc = make_scenario(shipped_config)
    assert sc.n_inner == 3000 and sc.per_outer == 10 and sc.n_outer == 300


class SilentAtFirst(SimBackend):
    """The emulated rig, but its first ``n`` reads bring no valid measurement; records what was sent."""

    def __init__(self, cfg, n):
        super().__init__(cfg)
        self.n, self.reads, self.sent = n, 0, []

    def read(self, cycle):
        s = super().read(cycle)
        self.reads += 1
        return s._replace(fresh=False, status="no_new_data") if self.reads <= self.n else s

    def write(self, cycle, command):
        self.sent.append(("armed", command))
        super().write(cycle, command)

    def idle(self, cycle):
        self.sent.append(("idle", (0.0, 0.0)))
        super().write(cycle, (0.0, 0.0))


@pytest.mark.parametrize("silent", [1, 2])
def test_arming_waits_for_a_valid_measurement(shipped_config, silent):
    sc = make_scenario(shipped_config)
    backend = SilentAtFirst(shipped_config, silent)
    backend.begin_trial(shipped_config.trial.initial_angles_rad, 1)
    rec = run_trial(sc, backend, shipped_config.trial.initial_angles_rad, np.zeros((sc.n_outer, 2)))
    assert rec.aborted is None
    assert [k for k, _ in backend.sent[: silent + 1]] == ["idle"] * silent + ["armed"]


def test_no_valid_measurement_before_arming_is_a_fault_and_nothing_is_sent(shipped_config):
    sc = make_scenario(shipped_config)
    hold = shipped_config.bus.measurement_hold_cycles
    backend = SilentAtFirst(shipped_config, hold + 1)
    backend.begin_trial(shipped_config.trial.initial_angles_rad, 1)
    rec = run_trial(sc, backend, shipped_config.trial.initial_angles_rad, np.zeros((sc.n_outer, 2)))
    assert rec.stop == "fault" and "before arming" in rec.aborted and rec.aborted.endswith("never armed")
    assert {k for k, _ in backend.sent} == {"idle"} and all(c == (0.0, 0.0) for _, c in backend.sent)
    assert len(rec.command) == 0


def test_running_error_beyond_its_bound_aborts_the_trial(make_config):
    cfg = make_config({"trial": {"max_error_rad": [1.0, 0.1]}})  # the pitch lags its reference by 0.2 rad at start
    r = next(iterate_trials(cfg, 1))
    assert r.aborted.startswith("error bound at t=") and "trial.max_error_rad [1.0, 0.1]" in r.aborted
    assert r.stop == "limit" and not r.update.accepted


def test_trial_saturated_beyond_the_share_is_not_learned_from(make_config):
    cfg = make_config({"ilc": {"max_saturation_share": 0.05}})  # the tail saturates in ~20 % of trial 1
    r = next(iterate_trials(cfg, 1))
    assert r.aborted is None and not r.update.accepted
    assert "ilc.max_saturation_share 0.05" in r.update.reason and max(r.saturation_share) > 0.05


def test_two_dof_tail_target_makes_the_yaw_step_faster():
    """config/trms_two_dof.yaml against the same settings with the reference target off (docs/design.md §6)."""
    import dataclasses

    from trms_rt.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / "trms_two_dof.yaml")
    act = dataclasses.replace(cfg.control.actuator, feedforward_rate_limit_rad_s2=(0.0, 0.0))
    off = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, actuator=act))

    def late_yaw(c):
        late = list(iterate_trials(c, 10))[5:]
        assert all(r.aborted is None and r.update.accepted for r in late)
        for r in late:
            by = {(s.axis, s.t_s): s for s in r.steps}
            assert by["pitch", 0.0].ratio <= 1.5 and by["pitch", 15.0].ratio <= 1.5
        return [{(s.axis, s.t_s): s for s in r.steps}["yaw", 15.0].ratio or float("inf") for r in late]

    on_ratio, off_ratio = np.median(late_yaw(cfg)), np.median(late_yaw(off))
    assert on_ratio < 0.8 * off_ratio, (on_ratio, off_ratio)


def test_two_dof_config_homes_so_the_start_barely_kicks_yaw():
    """config/trms_two_dof.yaml homes before each trial: the rotors start spun up and the tail target
    can answer the main rotor's spin-up, so the start excursion of trial 5 is within 0.05 rad
    (docs/design.md §6); from rest, with the same settings, it is several times that."""
    import dataclasses

    from trms_rt.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / "trms_two_dof.yaml")
    assert cfg.home.max_s > 0
    cold = dataclasses.replace(cfg, home=dataclasses.replace(cfg.home, max_s=0.0))

    def excursion_trial5(c) -> float:
        worst: dict[int, float] = {}

        def on_record(k, rec) -> None:
            first = rec.t_s[: len(rec.angles_rad)] < 5.0
            worst[k] = float(np.max(np.abs(rec.angles_rad[first, 0] - rec.reference_rad[first, 0])))

        results = list(iterate_trials(c, 5, TrialRun(on_record=on_record)))
        assert all(r.aborted is None for r in results)
        return worst[max(worst)]

    homed, from_rest = excursion_trial5(cfg), excursion_trial5(cold)
    assert homed <= 0.05, homed
    assert from_rest > 3 * homed, (homed, from_rest)


def test_regularised_applied_torque_lets_the_homed_yaw_hold_without_steady_error(caplog, memory_recorder):
    """Near zero tail thrust the speed target inverts F = k(|ω|+ω0)ω; if φ̂ counts eq. 9-10's
    k|ω|ω as applied, the loop's fixed point has μ − Γ1 q ≠ 0 and yaw rests short of the pose
    (≈ 0.03 rad at +0.4 rad); counting the regularised map, homing settles within 0.01 rad."""
    import dataclasses

    from trms_rt.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "config" / "trms_two_dof.yaml")

    def homing(applied: str) -> list[tuple[str, dict]]:
        est = dataclasses.replace(cfg.control.estimator, applied_torque=applied)
        c = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, estimator=est))
        log = memory_recorder()
        list(iterate_trials(c, 2, TrialRun(recorder=log)))
        return [(n, d) for n, d in log.events if n.startswith("homing") or n == "homed"]

    with caplog.at_level("WARNING", logger="trms_rt.runtime.trials"):
        square = homing("measured")
    said = [r.getMessage() for r in caplog.records if "homing did not settle" in r.getMessage()]
    # once per run, with the band and the fix; the second trial's is only in the log's events
    assert len(said) == 1 and "home.band_rad [0.01, 0.01]" in said[0] and "measured_regularised" in said[0]
    assert said[0].startswith("trial 1:") and "once per run" in said[0]
    caplog.clear()
    with caplog.at_level("WARNING", logger="trms_rt.runtime.trials"):
        regularised = homing("measured_regularised")
    assert not [r for r in caplog.records if "homing did not settle" in r.getMessage()]
    assert [n for n, _ in square] == ["homing_unsettled"] * 2
    assert all(d["max_error_rad"][0] > 0.02 for _, d in square), square
    assert [n for n, _ in regularised] == ["homed"] * 2, regularised
    assert all(d["max_error_rad"][0] <= cfg.home.band_rad[0] for _, d in regularised)
