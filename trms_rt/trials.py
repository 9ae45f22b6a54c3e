"""Trials: read → update → write over an I/O backend, learning between trials.

This is the orchestration layer (the loop lives here; the RNG and the plant live in the
backend); the math it calls is pure. ``trms-rt simulate`` and ``trms-rt hil`` are thin CLIs
over :func:`iterate_trials`.
"""

from __future__ import annotations

import dataclasses
import gc
import time
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from trms_rt.config import Config
from trms_rt.controller import (ControlOutput, ControllerParams, controller_params, controller_step,
                                initial_controller_state)
from trms_rt.design import LinearModel, linear_model
from trms_rt.ilc import (IlcDesign, IlcState, UpdateResult, design_ilc, ilc_update, initial_state,
                         model_inverse_feedforward)
from trms_rt.metrics import AXES, StepMetric, rms, step_metrics
from trms_rt.backends.base import IoBackend
from trms_rt.references import learning_reference, raw_reference


@dataclass(frozen=True)
class Scenario:
    """Everything fixed across trials, derived once from the config."""

    cfg: Config
    controller: ControllerParams
    model: LinearModel
    ilc: IlcDesign
    t_s: np.ndarray  # (n_inner + 1,)
    raw_reference: np.ndarray  # (n_inner + 1, 2)
    per_outer: int
    n_inner: int
    n_outer: int


@dataclass
class TrialRecord:
    """Every inner sample of one trial (arrays of length n_samples, or n_samples + 1 for angles)."""

    t_s: np.ndarray
    angles_rad: np.ndarray  # measured, (n+1, 2)
    reference_rad: np.ndarray  # raw, (n+1, 2)
    learning_reference_rad: np.ndarray  # (n+1, 2)
    feedforward: np.ndarray  # μ, (n, 2) rad/s²
    disturbance_estimate: np.ndarray  # φ̂, (n, 2) rad/s²
    rates_rad_s: np.ndarray  # (n, 2)
    torque_cmd_Nm: np.ndarray  # (n, 2)
    command: np.ndarray  # (n, 2) V [tail, main]
    rotor_speed_rad_s: np.ndarray  # (n, 2) [tail, main]
    saturated: np.ndarray  # (n, 2) bool
    aborted: str | None


@dataclass(frozen=True)
class TrialResult:
    """Figures of one trial plus what the learning did with it."""

    trial: int
    rms_rad: tuple[float, float]
    max_abs_error_rad: tuple[float, float]
    learning_rms_rad: tuple[float, float]
    steps: tuple[StepMetric, ...]
    saturation_share: tuple[float, float]
    update: UpdateResult
    aborted: str | None
    wall_s: float

    def as_dict(self) -> dict:
        """The ``simulate --json`` object (keys documented in README)."""
        return {
            "trial": self.trial,
            "rms_rad": dict(zip(AXES, self.rms_rad)),
            "max_abs_error_rad": dict(zip(AXES, self.max_abs_error_rad)),
            "learning_rms_rad": dict(zip(AXES, self.learning_rms_rad)),
            "steps": [s.as_dict() for s in self.steps],
            "saturation_share": {"tail": self.saturation_share[0], "main": self.saturation_share[1]},
            "update": "accepted" if self.update.accepted else "rejected",
            "update_reason": self.update.reason,
            "aborted": self.aborted,
            "wall_s": self.wall_s,
        }


def make_scenario(cfg: Config) -> Scenario:
    """Derive plant, controller, designed model, ILC matrices and the time grid from ``cfg``."""
    ts = cfg.control.sample_time_s
    per_outer = round(cfg.ilc.period_s / ts)
    n_outer = round(cfg.trial.duration_s / cfg.ilc.period_s)
    n_inner = n_outer * per_outer
    t = np.arange(n_inner + 1) * ts
    model = linear_model(cfg.control.gamma1, cfg.control.gamma2, cfg.ilc.period_s)
    return Scenario(cfg, controller_params(cfg), model, design_ilc(cfg.ilc, model, n_outer), t,
                    raw_reference(cfg.reference, t), per_outer, n_inner, n_outer)


def run_trial(sc: Scenario, backend: IoBackend, start_pose: tuple[float, float] | None, feedforward: np.ndarray,
              recorder=None, trial: int = 0, t0_ns: int = 0) -> TrialRecord:
    """Run one trial: n_inner cycles of read → update → write, and a last read for the final state.

    Parameters
    ----------
    backend : IoBackend
        Already prepared with ``begin_trial``.
    start_pose : (yaw, pitch), rad, or None
        Where the learning reference starts: the configured pose, or None to start it from
        the first measurement (``trial.start: continue``).
    feedforward : (n_outer, 2) array
        ILC feedforward μ_k, rad/s².
    recorder : Recorder, optional
        Gets one cycle record per control cycle (enqueue only); log time ``t0_ns`` + t.
    """
    gc_was_enabled = gc.isenabled()
    gc.disable()  # a generation-2 collection of a trial's objects stalled the 100 Hz loop by 30+ ms
    try:
        return _run_trial(sc, backend, start_pose, feedforward, recorder, trial, t0_ns)
    finally:
        if gc_was_enabled:
            gc.enable()


def _run_trial(sc: Scenario, backend: IoBackend, start_pose: tuple[float, float] | None,
               feedforward: np.ndarray, recorder, trial: int, t0_ns: int) -> TrialRecord:
    limits = (sc.cfg.trial.yaw_limit_rad, sc.cfg.trial.pitch_limit_rad)
    wake = time.perf_counter_ns()
    sample = backend.read(0)
    m = sample.measurement
    if start_pose is None:
        start_pose = (m.yaw, m.pitch)
    learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, start_pose) if recorder else None
    ctrl = initial_controller_state(m)
    ff = [tuple(row) for row in feedforward]
    meas, outs = [m], []
    aborted = None
    cp, per_outer, ts = sc.controller, sc.per_outer, sc.cfg.control.sample_time_s
    raw = sc.raw_reference
    ts_ns = round(ts * 1e9)
    for i in range(sc.n_inner):
        c0 = time.perf_counter_ns()
        mu = ff[i // per_outer]
        ctrl, out = controller_step(cp, ctrl, m, mu)
        backend.write(i, out.command)
        if recorder is not None:
            recorder.cycle(t0_ns + i * ts_ns, (
                trial, i, i * ts, wake, time.perf_counter_ns() - c0, m.yaw, m.pitch, out.rate[0], out.rate[1],
                out.disturbance_estimate[0], out.disturbance_estimate[1], mu[0], mu[1], out.torque_cmd[0],
                out.torque_cmd[1], out.command[0], out.command[1], m.omega_tail, m.omega_main, raw[i, 0], raw[i, 1],
                learn[i, 0], learn[i, 1], out.saturated[0], out.saturated[1], sample.fresh, sample.status, False, ""))
        outs.append(out)
        wake = time.perf_counter_ns()
        sample = backend.read(i + 1)
        m = sample.measurement
        meas.append(m)
        if not (abs(m.yaw) <= limits[0] and abs(m.pitch) <= limits[1]):
            aborted = (f"soft limit at t={(i + 1) * ts:.2f} s: yaw {m.yaw:.3g} rad, pitch {m.pitch:.3g} rad "
                       f"(limits ±{limits[0]:g}, ±{limits[1]:g})")
            break
        if recorder is not None and recorder.failed:
            aborted = f"safe stop at t={(i + 1) * ts:.2f} s: {recorder.error}"
            break
    if aborted:
        backend.write(len(outs), (0.0, 0.0))
    return _record(sc, start_pose, meas, outs, feedforward, aborted)


def _record(sc: Scenario, start_pose: tuple[float, float], meas: list, outs: list, feedforward: np.ndarray,
            aborted: str | None) -> TrialRecord:
    n = len(outs)
    mm = np.array(meas)
    angles = mm[:, :2]
    t = sc.t_s[: n + 1]
    learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, start_pose)
    idx = np.arange(n) // sc.per_outer
    o = np.array(outs, dtype=float).reshape(n, len(ControlOutput._fields), 2)  # one conversion for all fields
    f = ControlOutput._fields
    return TrialRecord(
        t_s=t, angles_rad=angles, reference_rad=sc.raw_reference[: n + 1],
        learning_reference_rad=learn[: n + 1], feedforward=np.asarray(feedforward)[idx],
        disturbance_estimate=o[:, f.index("disturbance_estimate")], rates_rad_s=o[:, f.index("rate")],
        torque_cmd_Nm=o[:, f.index("torque_cmd")], command=o[:, f.index("command")],
        rotor_speed_rad_s=mm[:-1, 2:4], saturated=o[:, f.index("saturated")] > 0.5, aborted=aborted)


def _outer_saturation(sc: Scenario, sat: np.ndarray) -> np.ndarray:
    full = np.ones((sc.n_inner, 2), dtype=bool)
    full[: len(sat)] = sat
    return full.reshape(sc.n_outer, sc.per_outer, 2).any(axis=1)


def learning_error(sc: Scenario, rec: TrialRecord) -> np.ndarray:
    """r_learn − y at the outer times 0..n_outer, (n_outer + 1, 2); NaN past an abort."""
    e = np.full((sc.n_outer + 1, 2), np.nan)
    idx = np.arange(sc.n_outer + 1) * sc.per_outer
    ok = idx < len(rec.angles_rad)
    e[ok] = rec.learning_reference_rad[idx[ok]] - rec.angles_rad[idx[ok]]
    return e


def initial_feedforward(sc: Scenario, start_pose: tuple[float, float]) -> np.ndarray:
    """μ_0: zero (paper) or the designed model's inverse of the learning reference."""
    if sc.cfg.ilc.initial_feedforward == "zero":
        return np.zeros((sc.n_outer, 2))
    learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, start_pose)
    mu = model_inverse_feedforward(learn, sc.cfg.control.sample_time_s, sc.per_outer,
                                   sc.cfg.control.gamma1, sc.cfg.control.gamma2)
    return np.clip(mu, -np.asarray(sc.cfg.ilc.feedforward_limit), np.asarray(sc.cfg.ilc.feedforward_limit))


def evaluate(sc: Scenario, k: int, rec: TrialRecord, update: UpdateResult, wall_s: float) -> TrialResult:
    """Figures of a recorded trial against the raw reference."""
    err = rec.reference_rad - rec.angles_rad
    lerr = rec.learning_reference_rad - rec.angles_rad
    steps = step_metrics(rec.t_s, rec.angles_rad, rec.reference_rad,
                         (float(rec.angles_rad[0, 0]), float(rec.angles_rad[0, 1])),
                         sc.cfg.trial.settle_band, sc.cfg.trial.step_bounds, sc.cfg.control.sample_time_s)
    sat = rec.saturated.mean(axis=0) if len(rec.saturated) else np.zeros(2)
    return TrialResult(k, tuple(map(float, rms(err))), tuple(map(float, np.max(np.abs(err), axis=0))),
                       tuple(map(float, rms(lerr))), tuple(steps), tuple(map(float, sat)), update,
                       rec.aborted, wall_s)


def with_overrides(cfg: Config, law: str | None = None) -> Config:
    """``cfg`` with a different ILC law (CLI ``--ilc``)."""
    if law is None:
        return cfg
    return dataclasses.replace(cfg, ilc=dataclasses.replace(cfg.ilc, law=law))


def iterate_trials(cfg: Config, trials: int, seed: int | None = None,
                   on_record: Callable[[int, TrialRecord], None] | None = None,
                   backend: IoBackend | None = None, recorder=None) -> Iterator[TrialResult]:
    """Run ``trials`` trials with learning in between, yielding each trial's result as it ends.

    ``backend`` defaults to the in-process plant (:class:`SimBackend`). With a ``recorder``
    every cycle, each trial's summary and feedforward, and the learning events are logged;
    log times are consecutive trial times from the start of the run.
    """
    sc = make_scenario(cfg)
    if backend is None:
        from trms_rt.backends.sim import SimBackend

        backend = SimBackend(cfg, seed)
    x0 = cfg.trial.initial_angles_rad
    pose: tuple[float, float] | None = x0
    state: IlcState = initial_state(initial_feedforward(sc, x0))
    run_ns = time.time_ns()
    trial_ns = round(cfg.trial.duration_s * 1e9)
    for k in range(1, trials + 1):
        t0 = time.perf_counter()
        t0_ns = run_ns + (k - 1) * trial_ns
        backend.begin_trial(pose, k)
        ff_used = state.feedforward
        rec = run_trial(sc, backend, pose, ff_used, recorder, k, t0_ns)
        usable = rec.aborted is None
        if recorder is not None and recorder.failed:
            usable = False
        state, upd = ilc_update(sc.ilc, state, learning_error(sc, rec), _outer_saturation(sc, rec.saturated),
                                usable, why_not=f"trial aborted: {rec.aborted}" if rec.aborted else
                                ("logging failed" if not usable else ""))
        if on_record is not None:
            on_record(k, rec)
        result = evaluate(sc, k, rec, upd, time.perf_counter() - t0)
        if recorder is not None:
            end_ns = t0_ns + trial_ns - 1
            recorder.feedforward(t0_ns, k, cfg.ilc.period_s, ff_used)
            recorder.trial_summary(end_ns, result.as_dict())
            if rec.aborted:
                recorder.event(end_ns, "trial_aborted", trial=k, reason=rec.aborted)
            if not upd.accepted:
                recorder.event(end_ns, "update_rejected", trial=k, reason=upd.reason)
        gc.collect()  # between trials, where a pause costs nothing
        yield result
        if recorder is not None and recorder.failed:
            return  # log.on_error: stop — no further trials without a log
        pose = None if (cfg.trial.start == "continue" and rec.aborted is None) else x0
