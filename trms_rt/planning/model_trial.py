"""The rig model's trial in lockstep, resumable from any cycle: what the settle planner simulates.

:func:`trms_rt.runtime.trials.run_trial` on a :class:`~trms_rt.backends.sim.SimBackend` runs the same
cycles, with the supervision, logging and pacing a real trial needs. A plan simulates one trial
per Jacobian column, and a column's change starts at its piece: every cycle before it is the same
as the unchanged trial's. So :func:`simulate` can keep the state at the cycles asked for, and
resume from one of them, computing only the cycles a change can move. Homing does not depend on
the feedforward: :func:`model_start` runs it once. No I/O, no clock: the rig is the in-process model.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from trms_rt.backends.sim import SimBackend
from trms_rt.control.controller import ControllerState, controller_step, initial_controller_state
from trms_rt.control.references import learning_reference
from trms_rt.runtime.context import TrialIo
from trms_rt.runtime.homing import HomingStart, home
from trms_rt.runtime.stops import measurement_stop
from trms_rt.runtime.trials import Scenario, reference_samples
from trms_rt.signals import Measurement
from trms_rt.sim.fmu import builtin
from trms_rt.sim.rig import SimulatedRig


@dataclass(frozen=True)
class ModelState:
    """The closed loop just before cycle ``cycle`` computes its command."""

    cycle: int
    rig: SimulatedRig  # owned by this state: resume from rig.copy()
    ctrl: ControllerState
    measurement: Measurement


@dataclass(frozen=True)
class ModelTrial:
    """One trial's fixed parts and where it starts (after homing)."""

    start: ModelState
    learning_reference_rad: np.ndarray  # (n_inner + 1, 2)
    references: list  # two-degree-of-freedom reference samples per cycle ([] if none)


def model_start(sc: Scenario, seed: int, pose_rad: tuple[float, float]) -> ModelTrial:
    """The model rig reset at ``pose_rad`` with noise ``seed``, homed as ``run_trial`` homes it."""
    backend = SimBackend(builtin(sc.cfg), seed)  # an FMU is the rig; the model is the built-in one
    backend.begin_trial(pose_rad, 0)
    sample = backend.read(0)
    ctrl = initial_controller_state(sample.measurement)
    if sc.cfg.home.max_s > 0:
        homed = home(sc.cfg, sc.controller, TrialIo(backend), HomingStart(pose_rad, ctrl, sample, 0, 1))
        if homed.stop is not None:  # run_trial would not start this trial: nothing to plan on
            raise RuntimeError(f"the model rig did not home: {homed.reason}")
        ctrl, sample = homed.ctrl, homed.sample
    learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, pose_rad)
    return ModelTrial(ModelState(0, backend.rig, ctrl, sample.measurement), learn, reference_samples(sc, learn))


def simulate(
    sc: Scenario,
    trial: ModelTrial,
    feedforward: np.ndarray,
    state: ModelState | None = None,
    last_cycle: int | None = None,
    keep: Iterable[int] = (),
) -> tuple[np.ndarray, dict[int, ModelState]]:
    """Run the model trial from ``state`` (default: its start) up to sample ``last_cycle``.

    Parameters
    ----------
    feedforward : (n_outer, 2) array
        ILC feedforward μ, rad/s².
    state : ModelState, optional
        Where to resume (its rig is copied, so one state serves many runs).
    last_cycle : int, optional
        The last sample computed, ≤ ``sc.n_inner`` (default: the trial's end).
    keep : iterable of int
        Cycles whose state to return, for later runs to resume from.

    Returns
    -------
    angles_rad : (last_cycle − state.cycle + 1, 2) array
        [yaw, pitch] from the state's sample on, rad; NaN from where ``run_trial`` would stop
        (a soft limit or ``trial.max_error_rad``: the sample that crossed is kept, as there).
    kept : dict
        The states of ``keep`` reached.
    """
    state = trial.start if state is None else state
    last = sc.n_inner if last_cycle is None else min(last_cycle, sc.n_inner)
    cfg = sc.cfg
    limits = (cfg.trial.yaw_limit_rad, cfg.trial.pitch_limit_rad)
    max_error = cfg.trial.max_error_rad
    hold = cfg.bus.measurement_hold_cycles
    wanted = set(keep)
    kept: dict[int, ModelState] = {}
    ff = feedforward.tolist()
    learn = trial.learning_reference_rad.tolist()
    refs = trial.references
    cp, per_outer = sc.controller, sc.per_outer
    rig, ctrl, m = state.rig.copy(), state.ctrl, state.measurement
    first = state.cycle
    angles = np.full((last - first + 1, 2), np.nan)
    angles[0] = (m.yaw, m.pitch)
    for i in range(first, last):
        if i in wanted:
            kept[i] = ModelState(i, rig.copy(), ctrl, m)
        ctrl, out = controller_step(cp, ctrl, m, tuple(ff[i // per_outer]), refs[i] if refs else None)
        if not (math.isfinite(out.command[0]) and math.isfinite(out.command[1])):
            break
        rig.apply(out.command)
        m = rig.step()
        angles[i + 1 - first] = (m.yaw, m.pitch)
        _, kind, _ = measurement_stop(True, "ok", 0, hold, None, m.yaw, m.pitch, limits)
        r_yaw, r_pitch = learn[i + 1]
        if kind is not None or not (abs(r_yaw - m.yaw) <= max_error[0] and abs(r_pitch - m.pitch) <= max_error[1]):
            break
    return angles, kept
