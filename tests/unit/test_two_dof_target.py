"""The two-degree-of-freedom speed target (``control.actuator.feedforward_rate_limit_rad_s2``).

The torque the loop would command on the learning reference gets its own speed target, limited
only by the feedforward rate limit; the speed-rate limits act on the feedback's deviation from it.
"""

import numpy as np
import pytest

from trms_rt.control.actuator import reference_speed, speed_target
from trms_rt.control.controller import ReferenceSample, controller_params, controller_step, initial_controller_state
from trms_rt.signals import Measurement

TS = 0.01
FAST = 2000.0  # rad/s², the feedforward's limit in these tests


def params(make_config, fast=(FAST, 0.0)):
    return controller_params(
        make_config(
            {
                "control": {
                    "actuator": {
                        "feedforward_rate_limit_rad_s2": list(fast),
                        "speed_rate_limit_rad_s2": [200.0, 1000.0],
                        "speed_rise_rate_limit_rad_s2": [200.0, 1000.0],
                        "voltage_rate_limit_V_s": [0.0, 0.0],
                    }
                }
            }
        )
    )


def tail_targets(p, mu_yaw, reference, n=30, noise=None):
    """Tail speed targets over ``n`` samples at rest, with an optional yaw-encoder noise sequence."""
    rest = Measurement(0.0, -0.5, 0.0, 0.0)
    s = initial_controller_state(rest)
    out = []
    for i in range(n):
        m = rest if noise is None else rest._replace(yaw=float(noise[i]))
        s, _ = controller_step(p, s, m, (mu_yaw, 0.0), reference)
        out.append(s.speed_target[0])
    return np.array(out)


def test_reference_speed_is_the_inverse_thrust_map_moved_at_most_ff_step(make_config):
    tail = params(make_config).rotors[0]
    assert tail.ff_step == pytest.approx(FAST * TS)
    want, _ = speed_target(tail, 0.004, tail.arm_m)
    assert reference_speed(tail, 0.004, tail.arm_m, want) == pytest.approx(want)
    assert reference_speed(tail, 0.004, tail.arm_m, want - 100.0) == pytest.approx(want - 100.0 + FAST * TS)
    assert reference_speed(tail, -0.004, tail.arm_m, 0.0) == pytest.approx(-FAST * TS)


def test_a_reference_changes_nothing_while_the_key_is_off(make_config):
    p = params(make_config, fast=(0.0, 0.0))
    ref = ReferenceSample((0.0, -0.5), (0.0, 0.0))
    noise = np.random.default_rng(3).normal(0.0, 0.002, 30)
    np.testing.assert_array_equal(tail_targets(p, 3.0, ref, noise=noise), tail_targets(p, 3.0, None, noise=noise))


def test_a_feedforward_demand_moves_the_target_faster_than_the_speed_rate_limit(make_config):
    p = params(make_config)
    on_ref = ReferenceSample((0.0, -0.5), (0.0, 0.0))  # the rig is on its reference: the demand is feedforward
    fast = np.diff(np.r_[0.0, tail_targets(p, 3.0, on_ref)])
    slow = np.diff(np.r_[0.0, tail_targets(p, 3.0, None)])
    limit = 200.0 * TS
    assert np.abs(slow).max() <= limit + 1e-9  # without a reference the whole target is rate-limited
    assert np.abs(fast).max() > 3 * limit  # with it the feedforward part is not
    assert np.abs(fast).max() <= FAST * TS + limit + 1e-9  # but it is limited by its own rate


def test_the_feedback_deviation_from_the_reference_target_stays_rate_limited(make_config):
    p = params(make_config)
    # the reference is still; what moves the target is encoder noise through the feedback (Γ, φ̂)
    ref = ReferenceSample((0.0, -0.5), (0.0, 0.0))
    noise = np.random.default_rng(5).normal(0.0, 0.01, 200)
    rest = Measurement(0.0, -0.5, 0.0, 0.0)
    s = initial_controller_state(rest)
    dev = []
    for x in noise:
        s, _ = controller_step(p, s, rest._replace(yaw=float(x)), (0.0, 0.0), ref)
        assert s.reference_speed is not None
        dev.append(s.speed_target[0] - s.reference_speed[0])
    assert np.abs(np.diff(dev)).max() <= 200.0 * TS + 1e-9


def test_without_a_reference_the_reference_target_follows_the_whole_target(make_config):
    """Homing steps without a reference; the trial's first reference target then starts from the last target."""
    p = params(make_config)
    rest = Measurement(0.0, -0.5, 0.0, 0.0)
    s = initial_controller_state(rest)
    for _ in range(5):
        s, _ = controller_step(p, s, rest, (3.0, 0.0), None)
        assert s.reference_speed == s.speed_target


def test_the_reference_target_does_not_follow_a_fast_disturbance_estimate(make_config):
    """A 1 Hz swing of the estimate (a loop through the two rotors' reactions) stays on the rate-limited path.

    The reference target sees d̂ low-passed once more: its torque swings by far less than the
    estimate's own d̂ (which the whole, rate-limited target follows).
    """
    p = params(make_config)
    tail, est = p.rotors[0], p.estimator[0]
    ref = ReferenceSample((0.0, -0.5), (0.0, 0.0))
    rest = Measurement(0.0, -0.5, 0.0, 0.0)
    s = initial_controller_state(rest)
    dist_torque, ref_torque = [], []
    for i in range(3000):
        yaw = 0.02 * np.sin(2 * np.pi * 1.0 * i * TS)  # q̈ amplitude 0.79 rad/s², all of it "disturbance"
        s, out = controller_step(p, s, rest._replace(yaw=float(yaw)), (0.0, 0.0), ref)
        d_hat = out.disturbance_estimate[0] - est.gamma1 * yaw - est.gamma2 * out.rate[0]
        dist_torque.append(p.input_gain[0] * d_hat)
        assert s.reference_speed is not None
        w = s.reference_speed[0]
        k = tail.k_pos if w >= 0 else tail.k_neg
        ref_torque.append(tail.arm_m * k * (abs(w) + tail.linear_speed) * w * np.cos(-0.5))

    def swing(x):  # after the filters' start transient
        return np.ptp(np.asarray(x)[2000:])

    assert swing(dist_torque) > 1e-3  # the estimate swings
    assert swing(ref_torque) < 0.2 * swing(dist_torque)  # the fast path does not follow it
