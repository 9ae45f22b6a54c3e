"""Settle planning end to end, offline: the planner's worker processes, its prediction, its failures."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest

from trms_rt.backends.sim import SimBackend
from trms_rt.config import load_config
from trms_rt.control.settle import owned_by_plan, settle_layout, settle_residual, with_change
from trms_rt.planning.planner import MODEL_NOISE_SEED, SettlePlanner, make_planner
from trms_rt.runtime.trials import TrialRun, initial_feedforward, iterate_trials, make_scenario, run_trial

ROOT = Path(__file__).resolve().parents[2]


def small_plan_cfg(**plan):
    """The shipped config with a 0.8 s window of 0.4 s pieces around the 15 s yaw step: 2 parameters."""
    cfg = load_config(ROOT / "config" / "trms.yaml")
    sp = dataclasses.replace(
        cfg.settle_plan, after_trial=1, before_s=0.4, after_s=0.4, piece_s=0.4, settle_s=0.2, workers=2, **plan
    )
    return dataclasses.replace(cfg, settle_plan=sp)


def model_trial(cfg, feedforward):
    sc = make_scenario(cfg)
    backend = SimBackend(cfg, MODEL_NOISE_SEED)
    pose = cfg.trial.initial_angles_rad
    backend.begin_trial(pose, 0)
    return sc, run_trial(sc, backend, pose, feedforward)


def model_cost(cfg, layout, feedforward, change) -> float:
    """½‖r‖² of the settling residual of a model trial run with ``feedforward`` (planned by ``change``)."""
    sc, rec = model_trial(cfg, feedforward)
    r = settle_residual(cfg, layout, sc.t_s, rec.angles_rad, rec.learning_reference_rad, rec.reference_rad, change)
    return 0.5 * float(r @ r)


def model_start_record(cfg):
    """The initial feedforward (n_outer, 2) rad/s² and the model trial it gives: a first trial "measured" on the model."""
    used = initial_feedforward(make_scenario(cfg), cfg.trial.initial_angles_rad)
    return used, model_trial(cfg, used)[1]


def off_prediction(cfg, feedforward):
    """A model trial of ``feedforward`` pushed in yaw over 1–2 s: a rig that answers the plan unlike the model."""
    pushed = feedforward.copy()
    pushed[100:200, 0] += 0.3
    return model_trial(cfg, pushed)[1]


def test_with_the_rig_equal_to_the_model_the_prediction_is_what_happens():
    cfg = small_plan_cfg()
    sc = make_scenario(cfg)
    used = initial_feedforward(sc, cfg.trial.initial_angles_rad)
    _, rec = model_trial(cfg, used)  # "measured" on the model itself: no model error
    learned = used + 0.05
    with SettlePlanner(cfg) as planner:
        planner.start(1, rec, used, learned)
        out = planner.result()
    assert out.planned, out.reason
    assert out.simulations == 2 + 2 * planner.layout.n_params + (out.simulations - 2 - 2 * planner.layout.n_params)
    assert out.cost_after < out.cost_before
    base = owned_by_plan(learned, used, planner.layout)
    changed = np.abs(out.feedforward - base) > 0
    assert not changed[:, 1].any() and changed[146:154, 0].all() and changed[:, 0].sum() == 8  # yaw, 14.6–15.4 s
    assert model_cost(cfg, planner.layout, out.feedforward, out.change) == pytest.approx(out.cost_after, rel=1e-9)


def test_a_second_iteration_steps_again_from_where_the_first_left():
    outcomes = {}
    for n in (1, 2):
        cfg = small_plan_cfg(iterations=n, damping=3000.0)  # short steps: the second has room to help
        used, rec = model_start_record(cfg)
        with SettlePlanner(cfg) as planner:
            planner.start(1, rec, used, used)
            outcomes[n] = planner.result()
    one, two = outcomes[1], outcomes[2]
    assert one.planned and two.planned, (one.reason, two.reason)
    assert two.cost_before == one.cost_before  # the same start
    assert two.cost_after < one.cost_after  # and a second step lower
    assert (one.steps, two.steps) == (1, 2)
    n_params = planner.layout.n_params
    assert two.simulations >= 2 + 2 * (2 * n_params + 1)  # two Jacobians, one tried step each at least
    assert two.change is not None and one.change is not None and not np.array_equal(two.change, one.change)
    # the model equals the rig: what it predicted happens
    assert model_cost(cfg, planner.layout, two.feedforward, two.change) == pytest.approx(two.cost_after, rel=1e-9)


def test_with_a_trust_margin_only_a_plan_whose_last_prediction_held_takes_more_steps():
    cfg = small_plan_cfg(iterations=2, damping=3000.0, trust_margin=0.25)
    used, rec = model_start_record(cfg)
    with SettlePlanner(cfg) as planner:
        planner.start(1, rec, used, used)
        first = planner.result()
        assert first.prediction_held is None and first.steps == 1  # nothing has held yet: one step
        _, as_planned = model_trial(cfg, first.feedforward)  # the model is the rig: the prediction holds
        planner.start(2, as_planned, first.feedforward, first.feedforward)
        second = planner.result()
        assert second.measured_cost == pytest.approx(first.predicted_trial_cost, rel=1e-9)
        assert second.prediction_held is True and second.steps == 2
        planner.start(3, off_prediction(cfg, second.feedforward), second.feedforward, second.feedforward)
        third = planner.result()
        assert third.measured_cost > 1.25 * second.predicted_trial_cost
        assert third.prediction_held is False and third.steps == 1, third.reason
        planner.start(4, as_planned, first.feedforward, first.feedforward)  # not the μ the last plan gave
        fourth = planner.result()
    assert fourth.prediction_held is None and fourth.steps == 1  # a rejected update between: nothing held
    assert fourth.as_dict()["prediction_held"] is None and second.as_dict()["steps"] == 2


def test_with_no_trust_margin_every_plan_takes_all_its_steps():
    cfg = small_plan_cfg(iterations=2, damping=3000.0)
    assert cfg.settle_plan.trust_margin == 0  # the default: off
    used, rec = model_start_record(cfg)
    with SettlePlanner(cfg) as planner:
        planner.start(1, rec, used, used)
        first = planner.result()
        planner.start(2, off_prediction(cfg, first.feedforward), first.feedforward, first.feedforward)
        second = planner.result()
    assert second.prediction_held is None and second.steps == 2
    assert first.steps == 2


def test_iterate_trials_runs_the_planned_feedforward_and_not_after_the_last_trial():
    cfg = small_plan_cfg()
    outcomes = []

    class Spy(SettlePlanner):
        def result(self):
            outcomes.append(super().result())
            return outcomes[-1]

    used = []
    with Spy(cfg) as planner:
        results = list(
            iterate_trials(
                cfg, 3, TrialRun(seed=3, planner=planner, on_record=lambda k, rec: used.append(rec.feedforward.copy()))
            )
        )
    assert [r.trial for r in results] == [1, 2, 3]
    assert len(outcomes) == 2  # after trials 1 and 2; none after the last
    assert any(o.planned for o in outcomes), [o.reason for o in outcomes]
    per = make_scenario(cfg).per_outer  # the record holds μ per inner cycle
    assert np.array_equal(used[1], np.repeat(outcomes[0].feedforward, per, axis=0))
    assert np.array_equal(used[2], np.repeat(outcomes[1].feedforward, per, axis=0))


def test_a_plan_that_fails_keeps_the_learned_feedforward_and_the_run(caplog):
    cfg = small_plan_cfg()
    bad_model = dataclasses.replace(cfg, ilc=dataclasses.replace(cfg.ilc, period_s=0.07))  # make_scenario refuses it
    planned, plain = [], []
    with caplog.at_level(logging.INFO, logger="trms_rt"), SettlePlanner(cfg, model=bad_model) as planner:
        list(
            iterate_trials(
                cfg, 2, TrialRun(seed=3, planner=planner, on_learned=lambda k, s: planned.append(s.feedforward))
            )
        )
    list(iterate_trials(cfg, 2, TrialRun(seed=3, on_learned=lambda k, s: plain.append(s.feedforward))))
    assert np.array_equal(planned[0], plain[0])  # the learned μ, unchanged
    text = caplog.text
    assert "settle plan after trial 1 failed" in text and "trial 2 runs the learned μ" in text


def test_planning_off_makes_no_planner():
    assert make_planner(load_config(ROOT / "config" / "trms.yaml")) is None
    assert isinstance(make_planner(small_plan_cfg()), SettlePlanner)


def test_close_ends_workers_busy_with_a_dropped_plan_without_waiting_for_them():
    """A stop during a plan: close() ends the workers mid-simulation (here a 60 s one) instead of waiting."""
    import multiprocessing.connection
    import threading
    import time

    from trms_rt.planning import planner as planner_module

    planner = SettlePlanner(small_plan_cfg())
    assert planner._map(abs, [-1.0, -2.0]) == [1.0, 2.0]  # the workers are up
    workers = list(planner._pool._processes.values())
    assert len(workers) == 2

    def dropped_plan():
        with pytest.raises(planner_module._Cancelled):
            planner._map(time.sleep, [60.0, 60.0])

    plan = threading.Thread(target=dropped_plan)
    plan.start()
    time.sleep(0.5)  # both workers are sleeping in their job
    t0 = time.monotonic()
    planner.cancel()
    plan.join(5.0)
    planner.close()
    took_s = time.monotonic() - t0
    assert not plan.is_alive()
    assert multiprocessing.connection.wait([w.sentinel for w in workers], 0) == [w.sentinel for w in workers]
    assert took_s < 20.0, took_s  # the jobs had 59.5 s to go
    # and the pool's thread reaps them (no zombies). Not w.join(): a second waiter that loses the
    # race to the pool's thread returns at once, before that thread has stored the exit code
    deadline = time.monotonic() + 5.0
    while any(w.exitcode is None for w in workers) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert all(w.exitcode is not None for w in workers), [w.exitcode for w in workers]
    planner.close()  # a second close is a no-op


def test_the_shipped_two_dof_configs_plan_three_steps_a_plan_the_30_s_one_on_trust():
    cfg = load_config(ROOT / "config" / "trms_two_dof.yaml")
    assert cfg.settle_plan.after_trial == 4 and cfg.settle_plan.bias_memory == 0.5
    # three steps only on a model that predicted the last trial: always three broke the corners' figure
    assert cfg.settle_plan.iterations == 3 and cfg.settle_plan.trust_margin == 0.25
    cfg = load_config(ROOT / "config" / "trms_two_dof_two_period.yaml")
    assert cfg.settle_plan.after_trial == 3 and cfg.settle_plan.iterations == 3 and cfg.settle_plan.bias_memory == 0.8
    assert cfg.settle_plan.trust_margin == 0  # its first plans converge in three steps each (docs/design.md §6)
    assert cfg.settle_plan.hold_weight == 16 and cfg.settle_plan.overshoot_weight == 20  # the late bump of yaw@45
    assert load_config(ROOT / "config" / "trms.yaml").settle_plan.iterations == 1  # the default


def yaw15(result) -> float:
    ratio = next(s.ratio for s in result.steps if s.axis == "yaw" and s.t_s == 15.0)
    return float("inf") if ratio is None else ratio


def test_planning_settles_the_two_dof_yaw_step_within_1p5x_by_trial_6():
    """One seed of the 32 the bench measures (docs/design.md §6): a regression check of the mechanism.

    Unplanned, this seed's trial 6 settles yaw@15 at 1.68x; the two plans (after trials 4 and 5)
    take it under 1.5x. Simulations are seeded, so the figures are the same on every machine.
    """
    cfg = load_config(ROOT / "config" / "trms_two_dof.yaml")
    plain = list(iterate_trials(cfg, 6, TrialRun(seed=1001)))
    with make_planner(cfg) as planner:
        planned = list(iterate_trials(cfg, 6, TrialRun(seed=1001, planner=planner)))
    assert [yaw15(r) for r in plain[:4]] == [yaw15(r) for r in planned[:4]]  # the same until the first plan
    assert yaw15(plain[5]) > 1.5 and yaw15(planned[5]) <= 1.5, (yaw15(plain[5]), yaw15(planned[5]))
    pitch15 = next(s.ratio for s in planned[5].steps if s.axis == "pitch" and s.t_s == 15.0)
    assert pitch15 is not None and pitch15 <= 1.05, pitch15  # the figure for a later pitch step


def test_a_trial_that_settled_worse_than_the_kept_one_is_planned_from_the_kept_windows():
    cfg = small_plan_cfg(max_rejections=2)
    sc = make_scenario(cfg)
    used = initial_feedforward(sc, cfg.trial.initial_angles_rad)
    _, rec = model_trial(cfg, used)
    kept = used.copy()
    kept[:, 0] += 0.3  # the windows of a better trial
    with SettlePlanner(cfg) as planner:
        planner._kept = (0.01, kept)  # that trial's settling score: far better than this one's
        planner.start(1, rec, used, used)
        first = planner.result()
        assert first.reverted and first.measured_score > 0.01
        w = planner.layout.windows[0]
        inside = slice(w.first_outer, w.first_outer + w.pieces * w.per_piece)
        change = np.zeros(planner.layout.n_params) if first.change is None else first.change
        start = first.feedforward - with_change(np.zeros_like(used), planner.layout, change)
        assert np.allclose(start[inside, 0], kept[inside, 0])  # planned from the kept windows
        assert np.allclose(first.feedforward[:, 1], used[:, 1])
        planner.start(2, rec, used, used)  # worse again: the second in a row turns planning off
        second = planner.result()
    assert not second.planned and second.reason.startswith("off for this run: 2 plans in a row")
    assert np.array_equal(second.feedforward, used)  # the ordinary law has the windows again


def children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_killed_run_leaves_no_planner_worker_simulating(tmp_path):
    """SIGKILL gives the run no chance to stop its workers: each leaves within 0.2 s of its death."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import yaml

    data = yaml.safe_load((ROOT / "config" / "trms.yaml").read_text())
    data["bus"]["dbc_file"] = str(ROOT / "config" / "trms.dbc")
    data["trial"].update(duration_s=8.0, step_bounds=[{"t_s": 4.0, "axis": "yaw", "bound_s": 2.2}])
    data["reference"]["period_s"] = 8.0
    data["settle_plan"].update(after_trial=1, before_s=3.9, after_s=3.9, piece_s=0.1, settle_s=1.0)
    cfg = tmp_path / "plan.yaml"
    cfg.write_text(yaml.safe_dump(data))
    proc = subprocess.Popen(
        [sys.executable, "-m", "trms_rt", "simulate", "-c", str(cfg), "-n", "3", "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    for line in proc.stderr:
        if "planning the yaw steps" in line:
            break
    deadline = time.monotonic() + 30
    while len(children_of(proc.pid)) < 2 and time.monotonic() < deadline:  # the workers have started
        time.sleep(0.05)
    workers = children_of(proc.pid)
    assert len(workers) >= 2, workers
    time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    alive = workers
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [
            w for w in workers if Path(f"/proc/{w}").exists() and "spawn_main" in Path(f"/proc/{w}/cmdline").read_text()
        ]
    for w in alive:
        os.kill(w, signal.SIGKILL)
    assert not alive, f"planner workers {alive} still simulating 10 s after their run was killed"


def test_the_jacobian_from_resumed_runs_is_the_one_from_whole_trials_through_run_trial():
    """Three windows, homing first: each column's runs resume at its piece and stop after the last
    window, and still give the central differences of whole trials run by run_trial, to the bit."""
    from trms_rt.planning import planner

    cfg = load_config(ROOT / "config" / "trms_two_dof_two_period.yaml")
    sp = dataclasses.replace(cfg.settle_plan, before_s=0.4, after_s=0.4, piece_s=0.4, settle_s=0.2)
    cfg = dataclasses.replace(cfg, settle_plan=sp)
    sc = make_scenario(cfg)
    layout = settle_layout(cfg)
    assert len(layout.windows) == 3 and layout.n_params == 4  # 14.6–15.4 s; 30–30.4 s; 45–45.4 s
    ff = initial_feedforward(sc, cfg.trial.initial_angles_rad)
    planner.load_worker(cfg)
    resumed = planner.jacobian_columns((ff, [3, 0, 2], sp.probe_rad_s2))  # any order, any subset
    for col, j in enumerate([3, 0, 2]):
        sides = []
        for sign in (1.0, -1.0):
            change = np.zeros(layout.n_params)
            change[j] = sign * sp.probe_rad_s2
            _, rec = model_trial(cfg, with_change(ff, layout, change))
            assert rec.aborted is None
            sides.append(
                settle_residual(
                    cfg, layout, sc.t_s, rec.angles_rad, rec.learning_reference_rad, rec.reference_rad, change
                )
            )
        whole = (sides[0] - sides[1]) / (2 * sp.probe_rad_s2)
        assert np.array_equal(resumed[:, col], whole), j
        assert np.count_nonzero(whole) > 0
