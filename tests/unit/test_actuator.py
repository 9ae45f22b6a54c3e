"""Torque → rotor speed → voltage."""

import math

import pytest

from trms_rt.control.actuator import actuator_gains, applied_torques, speed_target, voltage
from trms_rt.control.model import rotor_acceleration, steady_speed_rad_s


@pytest.fixture
def gains(params):
    return actuator_gains(params, (0.03, 0.03), (0.0, 0.0), 2.5, 0.01)


@pytest.mark.parametrize("torque", [-0.01, -0.001, 0.0, 0.02, 0.09])
def test_speed_target_inverts_thrust(gains, params, torque):
    tail = gains[0]
    w, clamped = speed_target(tail, torque, tail.arm_m)
    assert not clamped
    assert applied_torques(gains, w, 0.0, 0.0)[0] == pytest.approx(torque, abs=1e-12)


def test_unreachable_torque_is_clamped(gains):
    w, clamped = speed_target(gains[0], -0.05, gains[0].arm_m)  # reverse tail gives ≈ −0.011 N·m
    assert clamped and w == gains[0].omega_min


def test_regularised_inverse_is_linear_near_zero(params):
    g = actuator_gains(params, (0.03, 0.03), (0.0, 0.0), 2.5, 0.01, linear_speed=(100.0, 0.0))[0]
    w1, _ = speed_target(g, 1e-6, g.arm_m)
    w2, _ = speed_target(g, 2e-6, g.arm_m)
    assert w2 == pytest.approx(2 * w1, rel=1e-3)  # the plain root would give √2
    w_big, _ = speed_target(g, 0.05, g.arm_m)
    assert w_big == pytest.approx(math.sqrt(0.05 / g.arm_m / g.k_pos) - 50.0, rel=0.05)


@pytest.mark.parametrize("torque", [-0.008, -0.0005, 0.0008, 0.003, 0.05])
def test_regularised_applied_torque_is_what_the_target_was_set_for(params, torque):
    """With ω0 > 0 only the regularised map gives back the torque the speed target was set for;
    eq. 9-10 gives less, which the estimator cannot see as a disturbance (a steady error at a hold)."""
    gains = actuator_gains(params, (0.03, 0.03), (0.0, 0.0), 2.5, 0.01, linear_speed=(106.2, 0.0))
    w, clamped = speed_target(gains[0], torque, gains[0].arm_m)
    assert not clamped
    regularised = (gains[0].linear_speed, gains[1].linear_speed)
    assert applied_torques(gains, w, 0.0, 0.0, regularised)[0] == pytest.approx(torque, abs=1e-12)
    square = applied_torques(gains, w, 0.0, 0.0)[0]
    assert abs(square) < abs(torque) and square * torque > 0
    assert applied_torques(gains, 0.0, 150.0, 0.0, regularised)[1] == applied_torques(gains, 0.0, 150.0, 0.0)[1]


def test_voltage_holds_steady_speed(gains, params):
    main = gains[1]
    target = 200.0
    _, u, sat = voltage(main, target, target, target, 0.01)
    assert not sat
    assert rotor_acceleration(params.main, u, target) == pytest.approx(0.0, abs=1e-9)
    assert steady_speed_rad_s(params.main, u) == pytest.approx(target)


def test_rate_limit_and_saturation(params):
    g = actuator_gains(params, (0.03, 0.03), (300.0, 1000.0), 2.5, 0.01, rise_limit=(100.0, 50.0))[1]
    w, u, sat = voltage(g, 100.0, 300.0, 100.0, 0.01)
    assert w == pytest.approx(100.5)  # rising |ω|: 50 rad/s² × 0.01 s
    w, u, sat = voltage(g, 100.0, 0.0, 100.0, 0.01)
    assert w == pytest.approx(90.0)  # falling |ω|: 1000 rad/s² × 0.01 s
    _, u, sat = voltage(g, 250.0, 250.0, 0.0, 0.01)
    assert sat and u == 2.5
