"""The inner-loop controller as a whole: estimator + compensator + actuator, with its command limits."""

import pytest

from trms_rt.control.actuator import slew_voltage
from trms_rt.control.controller import controller_params, controller_step, initial_controller_state
from trms_rt.signals import Measurement

REST = Measurement(0.0, -0.5, 0.0, 0.0)


def run_steps(cfg, feedforward, n=20):
    p = controller_params(cfg)
    s = initial_controller_state(REST)
    outs = []
    for _ in range(n):
        s, out = controller_step(p, s, REST, feedforward)
        outs.append(out)
    return p, outs


@pytest.mark.parametrize("limit_V_s", [20.0, 100.0])
def test_voltage_slew_limit_binds_on_a_demand_for_full_voltage(make_config, limit_V_s):
    cfg = make_config(
        {
            "control": {
                "actuator": {
                    "voltage_rate_limit_V_s": [limit_V_s, limit_V_s],
                    "speed_rate_limit_rad_s2": [0.0, 0.0],
                    "speed_rise_rate_limit_rad_s2": [0.0, 0.0],
                }
            }
        }
    )
    # a huge feedforward asks both rotors for full speed at once: without the speed-rate
    # limits the voltage law would jump to ±2.5 V in the first sample
    _, outs = run_steps(cfg, (50.0, 50.0))
    volts = [(0.0, 0.0)] + [o.command for o in outs]
    step = limit_V_s * cfg.control.sample_time_s
    for prev, now in zip(volts, volts[1:]):
        assert all(abs(b - a) <= step + 1e-12 for a, b in zip(prev, now))
    assert outs[0].saturated == (True, True)  # the limited sample is flagged (no learning into it)
    assert max(abs(v) for v in outs[-1].command) == pytest.approx(2.5)  # it still gets there


def test_voltage_slew_limit_off_lets_the_command_jump(make_config):
    cfg = make_config(
        {
            "control": {
                "actuator": {
                    "voltage_rate_limit_V_s": [0.0, 0.0],
                    "speed_rate_limit_rad_s2": [0.0, 0.0],
                    "speed_rise_rate_limit_rad_s2": [0.0, 0.0],
                }
            }
        }
    )
    _, outs = run_steps(cfg, (50.0, 50.0), n=1)
    assert max(abs(v) for v in outs[0].command) == pytest.approx(2.5)


def test_slew_voltage_is_symmetric_and_passes_small_changes(make_config):
    p = controller_params(make_config({"control": {"actuator": {"voltage_rate_limit_V_s": [100.0, 100.0]}}}))
    tail = p.rotors[0]
    assert slew_voltage(tail, 0.0, 0.5) == (0.5, False)
    assert slew_voltage(tail, 0.0, 2.5) == (pytest.approx(1.0), True)
    assert slew_voltage(tail, 0.0, -2.5) == (pytest.approx(-1.0), True)
    assert slew_voltage(tail, -2.0, 2.5) == (pytest.approx(-1.0), True)
