"""fit_rig holds at nominal what the data does not excite: reverse thrust, cable stiffness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trms_rt.config import load_config
from trms_rt.identify import LoggedRun, fit_rig
from trms_rt.trials import iterate_trials


@pytest.fixture(scope="module")
def nominal_runs(shipped_config_path) -> tuple[list[LoggedRun], object]:
    cfg = load_config(shipped_config_path)
    recs = []
    for _ in iterate_trials(cfg, 2, on_record=lambda k, rec: recs.append(rec)):
        pass
    runs = [
        LoggedRun(
            cfg.control.sample_time_s,
            r.angles_rad[:-1, 0],
            r.angles_rad[:-1, 1],
            r.rotor_speed_rad_s[:, 0],
            r.rotor_speed_rad_s[:, 1],
            r.command[:, 0],
            r.command[:, 1],
        )
        for r in recs
    ]
    return runs, cfg.plant


def test_a_trial_log_fits_every_knob_near_nominal(nominal_runs):
    runs, plant = nominal_runs
    fit = fit_rig(runs, plant)
    assert fit.reverse_excited and fit.cable_stiffness_Nm_per_rad is not None
    for est in (fit.inertia_scale, fit.thrust_scale, fit.friction_scale, fit.reverse_thrust_scale):
        assert est.value == pytest.approx(1.0, rel=0.15), fit
    assert set(fit.overlay()["plant"]) >= {"friction_scale", "reverse_thrust_scale", "cable_stiffness_Nm_per_rad"}


def test_what_the_data_does_not_excite_stays_nominal_and_out_of_the_overlay(nominal_runs):
    runs, plant = nominal_runs
    # the tail never reversing, yaw never moving: the branch that holds those terms
    flat = [
        dataclasses.replace(r, omega_tail_rad_s=np.abs(r.omega_tail_rad_s), yaw_rad=np.full_like(r.yaw_rad, 0.1))
        for r in runs
    ]
    fit = fit_rig(flat, plant)
    assert not fit.reverse_excited and fit.reverse_thrust_scale.value == 1.0
    assert fit.cable_stiffness_Nm_per_rad is None
    over = fit.overlay()["plant"]
    assert "reverse_thrust_scale" not in over and "cable_stiffness_Nm_per_rad" not in over
    assert np.isfinite(fit.inertia_scale.value) and np.isfinite(fit.thrust_scale.value)
