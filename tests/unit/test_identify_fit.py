"""fit_rig holds at nominal what the data does not excite: reverse thrust, cable stiffness."""

from __future__ import annotations

import numpy as np
import pytest

from trms_rt.config import load_config
from trms_rt.offline.identify import LoggedRun, fit_rig
from trms_rt.runtime.trials import TrialRun, iterate_trials


@pytest.fixture(scope="module")
def nominal_runs(shipped_config_path) -> tuple[list[LoggedRun], object]:
    cfg = load_config(shipped_config_path)
    recs = []
    for _ in iterate_trials(cfg, 2, TrialRun(on_record=lambda k, rec: recs.append(rec))):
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
    # as if the tail had hardly reversed and yaw hardly moved: the branch that holds those terms
    fit = fit_rig(runs, plant, min_reverse_samples=10**9, min_cable_span_rad=10.0)
    assert not fit.reverse_excited and fit.reverse_thrust_scale.value == 1.0
    assert fit.cable_stiffness_Nm_per_rad is None
    over = fit.overlay()["plant"]
    assert "reverse_thrust_scale" not in over and "cable_stiffness_Nm_per_rad" not in over
    assert np.isfinite(fit.inertia_scale.value) and np.isfinite(fit.thrust_scale.value)


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda z: LoggedRun(0.01, z, z, z, z, z, z), "rotors hardly changed speed"),
        (lambda z: LoggedRun(0.01, z + 0.4, z - 0.5, z + 100.0, z + 200.0, z + 1.0, z + 1.0), "hardly changed"),
        (lambda z: LoggedRun(0.01, z * np.nan, z, z, z, z, z), "finite"),
        (lambda z: LoggedRun(0.01, z, z, z, z, z, z[:10]), "one length"),
        (lambda z: LoggedRun(0.01, z[:20], z[:20], z[:20], z[:20], z[:20], z[:20]), "at least"),
        (lambda z: LoggedRun(0.01, *(np.random.default_rng(1).normal(size=(6, len(z))))), "plausible rig|no positive"),
    ],
)
def test_logs_that_cannot_give_a_fit_are_refused_with_the_reason(shipped_config_path, make, words):
    from trms_rt.errors import IdentifyError, TrmsError

    plant = load_config(shipped_config_path).plant
    with pytest.raises(IdentifyError, match=words) as info:
        fit_rig([make(np.zeros(2000))], plant)
    assert isinstance(info.value, TrmsError) and isinstance(info.value, ValueError)
