"""Settle planning's math: windows, the change, the residual, the damped step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trms_rt.config import Config, SettlePlanConfig, StepBound, TrialConfig, validate
from trms_rt.control.settle import damped_step, owned_by_plan, settle_layout, settle_residual, with_change


def cfg_with(steps: tuple[StepBound, ...], duration_s: float = 30.0, **plan) -> Config:
    base = Config()
    return dataclasses.replace(
        base,
        trial=dataclasses.replace(TrialConfig(), duration_s=duration_s, step_bounds=steps),
        settle_plan=dataclasses.replace(SettlePlanConfig(), after_trial=4, **plan),
    )


ONE = (StepBound(0.0, "pitch", 4.4), StepBound(15.0, "yaw", 2.2), StepBound(15.0, "pitch", 2.2))
THREE = ONE + (StepBound(30.0, "yaw", 2.26), StepBound(45.0, "yaw", 2.2))


def test_one_window_around_the_yaw_step_of_the_30_s_trial():
    lay = settle_layout(cfg_with(ONE))
    (w,) = lay.windows
    assert (w.step_s, w.first_outer, w.pieces, w.per_piece) == (15.0, 120, 45, 2)  # 12–21 s in 0.2 s pieces
    assert w.end_s == pytest.approx(22.0) and w.next_step_s == 30.0
    assert lay.n_params == 45


def test_three_windows_do_not_overlap_and_stop_at_the_next_step():
    lay = settle_layout(cfg_with(THREE, 60.0, after_s=20.0))
    firsts = [w.first_outer for w in lay.windows]
    ends = [w.first_outer + w.pieces * w.per_piece for w in lay.windows]
    assert firsts == [120, 300, 450]
    assert ends == [300, 450, 600]
    assert [w.next_step_s for w in lay.windows] == [30.0, 45.0, 60.0]


def test_the_horizon_reads_past_the_last_piece_up_to_the_next_yaw_step_or_the_trial_end():
    lay = settle_layout(cfg_with(THREE, 60.0, horizon_s=4.0))
    assert [w.end_s for w in lay.windows] == pytest.approx([25.0, 40.0, 55.0])  # each window's pieces end at step + 6 s
    lay = settle_layout(cfg_with(THREE, 60.0, horizon_s=20.0))
    assert [w.end_s for w in lay.windows] == pytest.approx([30.0, 45.0, 60.0])
    assert [w.first_outer + w.pieces * w.per_piece for w in lay.windows] == [210, 360, 510]  # the pieces stay


def test_a_window_is_clipped_to_the_trial():
    lay = settle_layout(cfg_with((StepBound(28.0, "yaw", 2.2),)))
    (w,) = lay.windows
    assert w.first_outer + w.pieces * w.per_piece <= 300 and w.end_s <= 30.0


def test_with_change_adds_only_to_yaw_inside_the_windows():
    cfg = cfg_with(ONE)
    lay = settle_layout(cfg)
    ff = np.ones((300, 2))
    change = np.arange(lay.n_params, dtype=float)
    out = with_change(ff, lay, change)
    assert np.array_equal(out[:, 1], ff[:, 1])  # pitch untouched
    assert np.array_equal(out[:120, 0], ff[:120, 0]) and np.array_equal(out[210:, 0], ff[210:, 0])
    assert np.array_equal(out[120:210, 0] - 1.0, np.repeat(change, 2))
    assert np.array_equal(ff, np.ones((300, 2)))  # the input is not changed


def test_the_plan_owns_the_yaw_in_its_windows():
    lay = settle_layout(cfg_with(ONE))
    learned, used = np.zeros((300, 2)), np.full((300, 2), 7.0)
    out = owned_by_plan(learned, used, lay)
    assert np.all(out[120:210, 0] == 7.0) and np.all(out[:120, 0] == 0.0) and np.all(out[:, 1] == 0.0)


def trial_arrays(n: int = 3001):
    t = np.arange(n) * 0.01
    ref = np.where(t < 15.0, 0.4, -0.4)[:, None] * np.ones((1, 2))
    return t, ref


def test_the_residual_weighs_move_hold_pitch_and_change():
    cfg = cfg_with(ONE, move_weight=1.0, hold_weight=10.0, pitch_weight=100.0, change_weight=1000.0)
    lay = settle_layout(cfg)
    t, ref = trial_arrays()
    angles = ref.copy()
    angles[:, 0] += 0.01  # yaw 0.01 rad off everywhere, pitch exact
    r = settle_residual(cfg, lay, t, angles, ref, ref, np.zeros(lay.n_params))
    move = (t >= 12.0) & (t < 18.0)
    hold = (t >= 18.0) & (t < 22.0)
    assert len(r) == move.sum() + hold.sum() + ((t >= 12.0) & (t < 22.0)).sum() + lay.n_params
    assert np.allclose(r[: move.sum()], 0.01) and np.allclose(r[move.sum() : move.sum() + hold.sum()], 0.1)
    assert np.allclose(r[move.sum() + hold.sum() : -lay.n_params], 0.0)
    r2 = settle_residual(cfg, lay, t, ref, ref, ref, np.full(lay.n_params, 0.5))
    assert np.allclose(r2[-lay.n_params :], 500.0) and np.allclose(r2[: -lay.n_params], 0.0)


def test_the_overshoot_term_counts_yaw_past_the_final_value_in_the_step_direction_only():
    base = cfg_with(ONE, move_weight=0.0, hold_weight=0.0, pitch_weight=0.0, change_weight=0.0)
    cfg = cfg_with(ONE, move_weight=0.0, hold_weight=0.0, pitch_weight=0.0, change_weight=0.0, overshoot_weight=5.0)
    lay = settle_layout(cfg)
    t, ref = trial_arrays()  # the yaw step at 15 s goes down, 0.4 → -0.4 rad
    zero = np.zeros(lay.n_params)
    past = (t >= 15.0) & (t < 22.0)
    extra = len(settle_residual(cfg, lay, t, ref, ref, ref, zero)) - len(
        settle_residual(base, lay, t, ref, ref, ref, zero)
    )
    assert extra == past.sum()  # one entry per cycle from the step to the window's end, whatever yaw does
    for off_rad, want in ((-0.01, 0.05), (0.01, 0.0)):  # below -0.4 is past it; above is short of it
        angles = ref.copy()
        angles[:, 0] += off_rad
        r = settle_residual(cfg, lay, t, angles, ref, ref, zero)
        assert np.allclose(np.abs(r).max(), want) and np.isclose(np.abs(r).sum(), want * past.sum())
    up = -ref  # the same step upwards: above +0.4 is past it
    angles = up.copy()
    angles[:, 0] += 0.01
    assert np.isclose(np.abs(settle_residual(cfg, lay, t, angles, up, up, zero)).sum(), 0.05 * past.sum())


def test_a_short_or_non_finite_record_keeps_the_length_and_stays_finite():
    cfg = cfg_with(ONE)
    lay = settle_layout(cfg)
    t, ref = trial_arrays()
    full = settle_residual(cfg, lay, t, ref, ref, ref, np.zeros(lay.n_params))
    short = settle_residual(cfg, lay, t, ref[:1600], ref, ref, np.zeros(lay.n_params))  # ended at 16 s
    assert short.shape == full.shape and np.all(np.isfinite(short))
    assert np.abs(short).max() >= 1e3  # the missing samples count, heavily
    # an aborted trial's record: its references end where its angles do
    record = settle_residual(cfg, lay, t, ref[:1600], ref[:1600], ref[:1600], np.zeros(lay.n_params))
    assert np.array_equal(record, short)


def test_the_damped_step_solves_a_linear_least_squares_problem():
    rng = np.random.default_rng(1)
    jac = rng.normal(size=(40, 5))
    x_true = rng.normal(size=5)
    residual_at_0 = -jac @ x_true  # r(x) = J x − J x_true
    assert np.allclose(damped_step(jac, residual_at_0, 1e-9), x_true, atol=1e-6)
    small = damped_step(jac, residual_at_0, 1e3)
    assert np.linalg.norm(small) < np.linalg.norm(x_true)  # damping shortens the step


def test_settle_plan_config_errors_name_the_key_and_the_fix():
    _, errors = validate({"settle_plan": {"after_trial": 4, "piece_s": 0.15}})
    assert any(e.startswith("settle_plan.piece_s: 0.15 must be a whole multiple of ilc.period_s") for e in errors)
    _, errors = validate(
        {"settle_plan": {"after_trial": 4}, "trial": {"step_bounds": [{"t_s": 0, "axis": "pitch", "bound_s": 4.4}]}}
    )
    assert any("settle_plan.after_trial" in e and "no yaw step after t = 0" in e for e in errors), errors
    cfg, errors = validate({"settle_plan": {"after_trial": 0, "piece_s": 0.15}})
    assert errors == [] and cfg.settle_plan.after_trial == 0  # off: nothing else is checked


def test_the_settling_score_is_the_worst_ratio_per_window():
    from trms_rt.control.settle import UNSETTLED_RATIO, settling_score

    cfg = cfg_with(ONE)
    lay = settle_layout(cfg)
    t, ref = trial_arrays()
    ref[:, 1] = np.where(t < 15.0, -0.5, 0.4)  # pitch steps too
    angles = ref.copy()
    settled_at = (t >= 15.0) & (t < 18.3)  # yaw reaches its band 3.3 s after the step: 1.5x of 2.2 s
    angles[settled_at, 0] = 0.0
    angles[(t >= 15.0) & (t < 16.1), 1] = 0.0  # pitch 1.1 s: 0.5x
    assert settling_score(cfg, lay, t, angles, ref) == pytest.approx(3.3 / 2.2, abs=0.01)
    angles[t >= 15.0, 0] = 0.0  # yaw never settles
    assert settling_score(cfg, lay, t, angles, ref) == UNSETTLED_RATIO
    angles[2000:, :] = np.nan
    assert settling_score(cfg, lay, t, angles, ref) == UNSETTLED_RATIO


def test_a_window_after_a_judged_yaw_step_knows_that_step():
    assert [w.previous_step_s for w in settle_layout(cfg_with(ONE)).windows] == [None]  # yaw@0 is not judged
    assert [w.previous_step_s for w in settle_layout(cfg_with(THREE, 60.0)).windows] == [None, 15.0, 30.0]
    with_yaw_at_0 = ONE + (StepBound(0.0, "yaw", 4.1),)
    assert [w.previous_step_s for w in settle_layout(cfg_with(with_yaw_at_0)).windows] == [0.0]


def test_a_window_after_a_judged_yaw_step_starts_at_its_step():
    """Until then yaw must hold the step before within its band: the plan may not move it early."""
    lay = settle_layout(cfg_with(THREE, 60.0))
    assert [w.first_outer for w in lay.windows] == [120, 300, 450]  # 12 s, then 30 s and 45 s themselves
    assert [w.pieces for w in lay.windows] == [45, 30, 30]
    with_yaw_at_0 = settle_layout(cfg_with(ONE + (StepBound(0.0, "yaw", 4.1),)))
    assert with_yaw_at_0.windows[0].first_outer == 150


def test_each_piece_starts_where_its_change_first_acts_and_the_residuals_end_after_the_last_window():
    from trms_rt.control.settle import piece_cycles, residual_end_cycle

    lay = settle_layout(cfg_with(THREE, 60.0))
    starts = piece_cycles(lay, 10)
    assert len(starts) == lay.n_params
    assert starts[:2] == [1200, 1220] and starts[45] == 3000 and starts[-1] == (450 + 29 * 2) * 10
    end = residual_end_cycle(lay, 0.01)
    assert end == round(lay.windows[-1].end_s / 0.01)
    t, ref = np.arange(6001) * 0.01, np.zeros((6001, 2))
    late = ref.copy()
    late[end + 1 :, 0] = 1.0  # after the end: no residual reads it
    zero = np.zeros(lay.n_params)
    assert np.array_equal(
        settle_residual(cfg_with(THREE, 60.0), lay, t, late, ref, ref, zero),
        settle_residual(cfg_with(THREE, 60.0), lay, t, ref, ref, ref, zero),
    )
