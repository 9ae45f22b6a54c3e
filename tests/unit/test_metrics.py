"""Settling time (2 % band) and overshoot."""

import numpy as np
import pytest

from trms_rt.config import StepBound
from trms_rt.control.metrics import bound_problems, find_steps, rms, step_metric, step_metrics

T = np.arange(0, 10.001, 0.01)


def test_first_order_settling_time():
    y = 1.0 - np.exp(-T / 0.5)  # enters the 2 % band at -0.5 ln 0.02 = 1.956 s
    settling, over = step_metric(T, y, 0, len(T), 0.0, 1.0, 0.02)
    assert settling == pytest.approx(1.96, abs=0.011)
    assert over == 0.0


def test_overshoot_and_late_exit():
    y = np.ones_like(T)
    y[100] = 1.3
    y[500] = 0.9  # leaves the band at 5 s: settles at 5.01 s
    settling, over = step_metric(T, y, 0, len(T), 0.0, 1.0, 0.02)
    assert over == pytest.approx(30.0)
    assert settling == pytest.approx(5.01)


def test_never_settles():
    y = np.zeros_like(T)
    assert step_metric(T, y, 0, len(T), 0.0, 1.0, 0.02)[0] is None


def test_steps_found_and_matched_to_bounds():
    raw = np.where(T < 5.0, 0.4, -0.4)[:, None].repeat(2, axis=1)
    y = raw.copy()
    steps = step_metrics(T, y, raw, (0.4, -0.5), 0.02, (StepBound(0.0, "pitch", 4.4), StepBound(5.0, "yaw", 2.0)), 0.01)
    assert [(s.axis, s.t_s, s.from_rad, s.to_rad) for s in steps] == [
        ("pitch", 0.0, -0.5, 0.4),
        ("yaw", 5.0, 0.4, -0.4),
        ("pitch", 5.0, 0.4, -0.4),
    ]
    assert steps[0].bound_s == 4.4 and steps[1].bound_s == 2.0 and steps[2].bound_s is None
    assert steps[1].settling_s == 0.0 and steps[1].ratio == 0.0


def test_a_settle_at_exactly_1p5_times_its_bound_is_1p5_on_a_late_grid():
    """45 s + 3.3 s on a 0.01 s grid is 48.300000000000004 in floats: the ratio must still be 1.5."""
    t = np.arange(0, 6001) * 0.01  # a 60 s trial
    raw = np.where(t < 45.0, 0.4, -0.4)[:, None].repeat(2, axis=1)
    y = raw.copy()
    y[(t >= 45.0) & (t < 48.295), 0] = 0.0  # yaw outside its band until 48.29 s: settled from 48.30 s
    assert float(t[4830] - t[4500]) != 3.3  # what the metric has to get right
    steps = step_metrics(t, y, raw, (0.4, 0.4), 0.02, (StepBound(45.0, "yaw", 2.2),), 0.01)
    yaw = next(s for s in steps if s.axis == "yaw")
    assert yaw.settling_s == 3.3 and yaw.ratio is not None and yaw.ratio <= 1.5, (yaw.settling_s, yaw.ratio)


def test_rms():
    assert rms(np.array([[3.0, 1.0], [-3.0, 1.0]])).tolist() == [3.0, 1.0]
    assert find_steps(T, np.zeros((len(T), 2)), (0.0, 0.0)) == []


def square(t_s: np.ndarray) -> np.ndarray:
    """Yaw steps 0.4 → -0.4 at t = 5 s; pitch constant (no steps)."""
    return np.column_stack([np.where(t_s < 5.0, 0.4, -0.4), np.zeros_like(t_s)])


def test_a_bound_where_its_axis_has_no_step_is_named_with_the_axis_steps():
    raw = square(T)
    ok = (StepBound(0.0, "yaw", 1.0), StepBound(5.0, "yaw", 2.0))
    assert bound_problems(T, raw, (0.0, 0.0), ok, 0.01) == []
    (msg,) = bound_problems(T, raw, (0.0, 0.0), (StepBound(7.0, "yaw", 2.0),), 0.01)
    assert "step_bounds[0]" in msg and "no yaw step at t_s 7" in msg and "t_s 0, 5" in msg


def test_a_bound_listed_twice_is_refused_and_axes_without_steps_are_not_checked():
    raw = square(T)
    twice = (StepBound(5.0, "yaw", 2.0), StepBound(5.0, "yaw", 3.0), StepBound(3.0, "pitch", 1.0))
    (msg,) = bound_problems(T, raw, (0.4, 0.0), twice, 0.01)  # pitch never steps: its bound is not checked
    assert "step_bounds[1]" in msg and "listed twice (also [0])" in msg


def test_the_start_step_is_not_checked_when_the_trial_starts_where_the_rig_is():
    raw = square(T)
    at_start = (StepBound(0.0, "yaw", 1.0),)
    assert bound_problems(T, raw, None, at_start, 0.01) == []
    assert bound_problems(T, raw, (0.4, 0.0), at_start, 0.01) != []  # from rest at the reference: no step at 0
