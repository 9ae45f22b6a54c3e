"""The simulated rig's realism knobs: each does what its key says, and the controller never sees them."""

from __future__ import annotations

import dataclasses

import pytest

from trms_rt.config import Config, PlantConfig, SensingConfig
from trms_rt.control.controller import controller_params
from trms_rt.control.model import derive_parameters
from trms_rt.sim.rig import SimulatedRig


def rig_with(**plant) -> SimulatedRig:
    sensing = plant.pop("sensing", {})
    base = SensingConfig(tacho_noise_rad_s=0.0, actuation_delay_s=0.0)
    cfg = Config(plant=dataclasses.replace(PlantConfig(), sensing=dataclasses.replace(base, **sensing), **plant))
    rig = SimulatedRig(cfg)
    rig.reset((0.0, 0.0))
    return rig


def main_speeds(rig: SimulatedRig, volts: float = 1.0, n: int = 40, start: int = 5) -> list[float]:
    """ω_main per sample under a voltage step applied after sample ``start``."""
    out = []
    for k in range(n):
        out.append(rig.step().omega_main)
        rig.apply((0.0, volts if k >= start else 0.0))
    return out


@pytest.mark.parametrize("delay_s, shift", [(0.01, 1), (0.02, 2), (0.03, 3)])
def test_an_actuation_delay_of_whole_cycles_shifts_the_response(delay_s, shift):
    ref = main_speeds(rig_with())
    late = main_speeds(rig_with(sensing={"actuation_delay_s": delay_s}))
    assert late[: 6 + shift] == [0.0] * (6 + shift)
    assert late[6 + shift :] == pytest.approx(ref[6 : len(ref) - shift], abs=1e-9)


def test_a_sub_cycle_actuation_delay_delays_within_the_period():
    ref = main_speeds(rig_with())
    late = main_speeds(rig_with(sensing={"actuation_delay_s": 0.005}))
    assert 0 < late[7] < ref[7]  # half a period of the step missing


def test_a_measurement_delay_reports_the_rig_as_it_was():
    ref = main_speeds(rig_with())
    late = main_speeds(rig_with(sensing={"measurement_delay_s": 0.02}))
    assert late[2:] == pytest.approx(ref[:-2], abs=1e-9)


def test_tachometer_bias_is_added_to_the_readings():
    m = rig_with(sensing={"tacho_bias_rad_s": (1.5, -2.0)}).step()
    assert (m.omega_tail, m.omega_main) == (1.5, -2.0)


def test_a_dead_zone_takes_its_width_off_the_voltage():
    assert max(main_speeds(rig_with(motor_dead_zone_V=(0.0, 0.5)), volts=0.4)) == 0.0
    assert main_speeds(rig_with(motor_dead_zone_V=(0.0, 0.5)), volts=1.0) == pytest.approx(
        main_speeds(rig_with(), volts=0.5), abs=1e-9
    )


def test_rotor_inertia_slows_the_spin_up():
    fast, slow = main_speeds(rig_with()), main_speeds(rig_with(rotor_inertia_scale=1.5))
    assert slow[10] < fast[10] and slow[-1] < fast[-1]


def test_reverse_thrust_scale_changes_only_reverse_thrust():
    p, q = derive_parameters(PlantConfig()), derive_parameters(PlantConfig(reverse_thrust_scale=0.5))
    assert q.main.thrust_neg == pytest.approx(0.5 * p.main.thrust_neg) and q.main.thrust_pos == p.main.thrust_pos


def test_the_controller_is_built_from_the_nominal_plant_whatever_the_knobs():
    knobs = {
        "inertia_scale": 1.3,
        "thrust_scale": 0.8,
        "friction_scale": 2.0,
        "rotor_inertia_scale": 1.2,
        "reverse_thrust_scale": 0.7,
        "motor_dead_zone_V": (0.1, 0.1),
        "sensing": SensingConfig(actuation_delay_s=0.02, measurement_delay_s=0.01, tacho_bias_rad_s=(1.0, 1.0)),
    }
    assert controller_params(Config(plant=dataclasses.replace(PlantConfig(), **knobs))) == controller_params(Config())


def test_real_time_commands_act_after_the_actuation_delay():
    rig = rig_with(sensing={"actuation_delay_s": 0.02})
    rig.reset((0.0, 0.0), wall_s=0.0)
    rig.apply((0.0, 1.0), wall_s=0.0)
    rig.run_until(0.0195)
    assert rig.state.omega_main == 0.0
    rig.run_until(0.05)
    assert rig.state.omega_main > 0.0
    rig.zero()  # a timeout: the pending command never arrives
    before = rig.state.omega_main
    rig.apply((0.0, 1.0), wall_s=0.05)
    rig.zero()
    rig.run_until(0.2)
    assert rig.state.omega_main < before


def test_a_plant_whose_integration_diverges_is_a_named_error_not_a_math_error():
    from trms_rt.errors import PlantDiverged, TrmsError

    rig = rig_with(k_g=1e30)  # schema-valid, not a rig: the gyroscopic term explodes at the first spin-up
    with pytest.raises(PlantDiverged) as exc:
        for _ in range(200):
            rig.step()
            rig.apply((1.0, 2.0))
    assert isinstance(exc.value, TrmsError) and isinstance(exc.value, ArithmeticError)
    assert "plant parameters (plant.*)" in str(exc.value) and "trms-rt identify" in str(exc.value)
    rig.reset((0.0, 0.0))  # a new trial starts from a finite state again
    assert rig.step().yaw == 0.0
