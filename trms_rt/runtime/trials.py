"""Trials: read → update → write over an I/O backend, learning between trials.

This is the orchestration layer (the loop lives here; the RNG and the plant live in the
backend); the math it calls is pure. ``trms-rt simulate`` and ``trms-rt hil`` are thin CLIs
over :func:`iterate_trials`.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from trms_rt.backends.base import IoBackend
from trms_rt.config import Config
from trms_rt.control.controller import (
    ControllerParams,
    ControllerState,
    ControlOutput,
    ReferenceSample,
    controller_params,
    controller_step,
    initial_controller_state,
)
from trms_rt.control.design import LinearModel, linear_model
from trms_rt.control.ilc import (
    IlcDesign,
    IlcState,
    UpdateResult,
    design_ilc,
    ilc_update,
    initial_state,
    model_inverse_feedforward,
)
from trms_rt.control.metrics import AXES, StepMetric, bound_problems, find_steps, rms, trial_steps
from trms_rt.control.references import learning_reference, raw_reference
from trms_rt.control.settle import PlanOutcome
from trms_rt.errors import ConfigError
from trms_rt.logs.recorder import LoggedCycle, cycle_record
from trms_rt.runtime.context import CycleSink, Supervisor, TrialIo
from trms_rt.runtime.homing import HomingStart, home
from trms_rt.runtime.loop import FixedRateLoop
from trms_rt.runtime.stops import StopKind, StopRequest, measurement_stop, stop_message
from trms_rt.signals import Sample

log = logging.getLogger(__name__)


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
    overruns: int = 0  # cycles that missed their deadline (real time)
    stop: StopKind | None = None  # how the trial ended early
    homing_unsettled_rad: tuple[float, float] | None = None  # worst |pose − angle| of a homing that did not settle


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
    overruns: int = 0
    stop: StopKind | None = None  # TrialRecord.stop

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
            "overruns": self.overruns,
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
    raw = raw_reference(cfg.reference, t)
    start = cfg.trial.initial_angles_rad if cfg.trial.start == "rest" else None
    problems = _pose_problems(cfg, raw) + bound_problems(t, raw, start, cfg.trial.step_bounds, ts)
    if problems:
        raise ConfigError("; ".join(problems), problems)
    ilc = design_ilc(cfg.ilc, model, n_outer, q_filter_breaks(cfg, t, raw, per_outer))
    return Scenario(cfg, controller_params(cfg), model, ilc, t, raw, per_outer, n_inner, n_outer)


def _steps_by_axis(cfg: Config, t_s: np.ndarray, raw_rad: np.ndarray) -> tuple[list[int], list[int]]:
    """Sample indices [yaw, pitch] of the raw reference's steps (the start pose's counts at 0)."""
    start = cfg.trial.initial_angles_rad if cfg.trial.start == "rest" else (raw_rad[0, 0], raw_rad[0, 1])
    steps = find_steps(t_s, raw_rad, start)
    return [j for ax, j, _, _ in steps if ax == 0], [j for ax, j, _, _ in steps if ax == 1]


def _judged(cfg: Config) -> set[tuple[str, int]]:
    """(axis, sample index) of every step with a bound in ``trial.step_bounds``."""
    return {(b.axis, round(b.t_s / cfg.control.sample_time_s)) for b in cfg.trial.step_bounds}


def q_filter_breaks(
    cfg: Config, t_s: np.ndarray, raw_rad: np.ndarray, per_outer: int
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Where ``ilc.q_filter_steps: split`` splits each axis' Q-filter: the first outer sample [yaw, pitch]
    of every raw-reference step whose step before on that axis has a bound in ``trial.step_bounds``.

    Until such a step the axis is still settling the one before, judged on its 2 % band; a step
    that follows an unjudged one (yaw's start) keeps the smoothing, which moves it early.
    """
    judged = _judged(cfg)
    out: list[tuple[int, ...]] = []
    for axis, at in zip(AXES, _steps_by_axis(cfg, t_s, raw_rad)):
        out.append(tuple(math.ceil(j / per_outer) for prev, j in zip(at, at[1:]) if (axis, prev) in judged))
    return out[0], out[1]


def _pose_problems(cfg: Config, raw_rad: np.ndarray) -> list[str]:
    """A reference or start pose at or beyond the soft limits: every trial would abort there."""
    problems = []
    source = "reference.csv_file" if cfg.reference.kind == "csv" else "reference.amplitude_rad/offset_rad"
    limits = (cfg.trial.yaw_limit_rad, cfg.trial.pitch_limit_rad)
    for a, axis in enumerate(AXES):
        peak = float(np.max(np.abs(raw_rad[:, a])))
        if peak >= limits[a]:
            problems.append(
                f"{source}: the {axis} reference reaches {peak:.3g} rad, at or beyond trial.{axis}_limit_rad "
                f"{limits[a]:g}, so every trial would abort there; keep the reference inside the limit"
            )
        pose = cfg.trial.initial_angles_rad[a]
        if abs(pose) >= limits[a]:
            problems.append(
                f"trial.initial_angles_rad[{a}]: {pose:g} rad is at or beyond trial.{axis}_limit_rad {limits[a]:g}; "
                "a trial would abort as it starts: give a start pose inside the limit"
            )
    return problems


def run_trial(
    sc: Scenario,
    io: TrialIo | IoBackend,
    start_pose: tuple[float, float] | None,
    feedforward: np.ndarray,
    trial: int = 0,
    t0_ns: int = 0,
) -> TrialRecord:
    """Run one trial: arm, n_inner cycles of read → update → write and a last read, then stop.

    Parameters
    ----------
    io : TrialIo or IoBackend
        The backend (already prepared with ``begin_trial``) and, optionally, the log (one cycle
        record per control cycle, an enqueue; log time ``t0_ns`` + t), the loop that paces the
        cycles (real time; None: as fast as the backend answers) and the supervisor, called after
        each command is written, whose request ends the trial as its kind says (an e-stop or a
        fault: 0 V at once).
    start_pose : (yaw, pitch), rad, or None
        Where the learning reference starts: the configured pose, or None to start it from
        the first measurement (``trial.start: continue``).
    feedforward : (n_outer, 2) array
        ILC feedforward μ_k, rad/s².
    """
    run = _Trial(sc, io if isinstance(io, TrialIo) else TrialIo(io), feedforward, trial, t0_ns)
    gc_was_enabled = gc.isenabled()
    gc.disable()  # a generation-2 collection of a trial's objects stalled the 100 Hz loop by 30+ ms
    try:
        if not _arm(run):
            return _never_armed(run)
        early = _start(run, start_pose)
        if early is not None:
            return early
        _cycles(run)
        if run.aborted:
            _stop(run)
        assert run.sample is not None and run.learn is not None
        if len(run.meas) == len(run.outs):  # stopped before reading the cycle's result: keep the arrays aligned
            run.meas.append(run.sample.measurement)
        rec = _record(sc, run.learn, run.meas, run.outs, feedforward, run.aborted)
        rec.overruns, rec.stop, rec.homing_unsettled_rad = run.overruns, run.stop, run.unsettled
        return rec
    finally:
        if gc_was_enabled:
            gc.enable()


@dataclass
class _Trial:
    """One trial's running state, handed from phase to phase (arm, start, cycles, stop)."""

    sc: Scenario
    io: TrialIo
    feedforward: np.ndarray
    trial: int
    t0_ns: int
    sample: Sample | None = None  # the cycle's measurement (the last read)
    wake: int = 0
    waited: int = 0  # disarmed cycles before arming
    learn: np.ndarray | None = None  # the learning reference, (n + 1, 2) rad
    learn_rows: list = dataclasses.field(default_factory=list)
    refs: list = dataclasses.field(default_factory=list)
    ctrl: ControllerState | None = None
    ff: list = dataclasses.field(default_factory=list)  # μ rows as tuples
    meas: list = dataclasses.field(default_factory=list)
    outs: list = dataclasses.field(default_factory=list)
    stop: StopKind | None = None
    aborted: str | None = None
    overruns: int = 0
    unsettled: tuple[float, float] | None = None

    @functools.cached_property
    def bounds(self) -> tuple[tuple[float, float], int, tuple[float, float]]:
        """(angle limits rad, measurement hold cycles, error bound rad) of the trial, read once."""
        cfg = self.sc.cfg
        return (
            (cfg.trial.yaw_limit_rad, cfg.trial.pitch_limit_rad),
            cfg.bus.measurement_hold_cycles,
            cfg.trial.max_error_rad,
        )


def _arm(run: _Trial) -> bool:
    """Wait, disarmed at 0 V, for a valid measurement (at most ``bus.measurement_hold_cycles``); True when armable."""
    backend, loop = run.io.backend, run.io.loop
    if loop is not None:
        loop.start()
        run.wake = loop.wait().wake_ns
    else:
        run.wake = time.perf_counter_ns()
    run.sample = backend.read(0)
    hold = run.sc.cfg.bus.measurement_hold_cycles

    def armable() -> bool:
        return bool(run.sample is not None and run.sample.fresh and backend.measurements_valid and not backend.fault)

    while not armable() and run.waited < hold and not backend.fault:
        backend.idle(run.waited)
        run.waited += 1
        if loop is not None:
            loop.done()
            run.wake = loop.wait().wake_ns
        run.sample = backend.read(run.waited)
    return armable()


def _never_armed(run: _Trial) -> TrialRecord:
    """The record of a trial that never armed: the fault, one measurement, nothing commanded."""
    sc, backend, sample = run.sc, run.io.backend, run.sample
    assert sample is not None
    m = sample.measurement
    why = backend.fault or (
        f"no valid measurement in {run.waited + 1} cycle(s) before arming (last: {sample.status}; "
        f"bus.measurement_hold_cycles {sc.cfg.bus.measurement_hold_cycles})"
    )
    backend.idle(run.waited)
    run.learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, (m.yaw, m.pitch))
    rec = _record(sc, run.learn, [m], [], run.feedforward, f"fault at t=0.00 s: {why}; never armed")
    rec.stop = StopKind.FAULT
    run.ff, run.learn_rows = [tuple(r) for r in run.feedforward], run.learn.tolist()
    _log_stop_cycle(run, 0, (0.0, 0.0), rec.aborted or "")
    return rec


def _start(run: _Trial, start_pose: tuple[float, float] | None) -> TrialRecord | None:
    """The learning reference from the start pose, and homing to it if configured; a record if homing failed."""
    sc, io = run.sc, run.io
    assert run.sample is not None
    m = run.sample.measurement
    homing = start_pose is not None and sc.cfg.home.max_s > 0
    pose = (m.yaw, m.pitch) if start_pose is None else start_pose
    run.learn = learning_reference(sc.cfg.reference, sc.t_s, sc.raw_reference, pose)
    run.learn_rows = run.learn.tolist()  # the cycle reads it twice: list indexing, not numpy scalars
    run.refs = reference_samples(sc, run.learn)
    run.ctrl = initial_controller_state(m)
    run.ff = [tuple(row) for row in run.feedforward]
    if not homing:
        return None
    homed = home(
        sc.cfg,
        sc.controller,
        io,
        HomingStart(pose, run.ctrl, run.sample, run.wake, run.waited),  # its first CMD answers SYNC waited
        run.trial,
        run.t0_ns,
    )
    run.t0_ns += homed.cycles * round(sc.cfg.control.sample_time_s * 1e9)  # the trial's times follow homing's
    if homed.stop is not None:
        ramp = 0.0 if homed.stop.immediate else sc.cfg.loop.safe_stop_ramp_s
        safe_stop(io.backend, io.loop, homed.last_command, ramp, run.waited + homed.cycles)
        rec = _record(sc, run.learn, [homed.sample.measurement], [], run.feedforward, homed.reason)
        rec.stop = homed.stop
        if io.recorder is not None:
            io.recorder.event(run.t0_ns, "homing_failed", trial=run.trial, reason=homed.reason)
        return rec
    run.ctrl, run.sample, run.wake = homed.ctrl, homed.sample, homed.wake_ns
    run.unsettled = None if homed.settled else homed.max_error_rad
    if io.recorder is not None:
        name = "homed" if homed.settled else "homing_unsettled"
        io.recorder.event(
            run.t0_ns, name, trial=run.trial, cycles=homed.cycles, max_error_rad=list(homed.max_error_rad)
        )
    return None


def _cycles(run: _Trial) -> None:
    """The trial's control cycles; ends early with ``run.stop``/``run.aborted`` set. Locals for speed."""
    sc, io = run.sc, run.io
    backend, recorder, loop = io.backend, io.recorder, io.loop
    sample, ctrl, wake, ff, refs, learn_rows = run.sample, run.ctrl, run.wake, run.ff, run.refs, run.learn_rows
    assert sample is not None and ctrl is not None
    m = sample.measurement
    meas, outs = [m], run.outs
    run.meas = meas
    cp, per_outer, ts = sc.controller, sc.per_outer, sc.cfg.control.sample_time_s
    raw = sc.raw_reference
    ts_ns = round(ts * 1e9)
    missing = 0
    isfinite = math.isfinite
    for i in range(sc.n_inner):
        c0 = time.perf_counter_ns()
        cpu0 = time.thread_time_ns() if loop is not None or recorder is not None else None
        mu = ff[i // per_outer]
        ctrl, out = controller_step(cp, ctrl, m, mu, refs[i] if refs else None)
        if not (isfinite(out.command[0]) and isfinite(out.command[1])):
            run.stop = StopKind.FAULT
            run.aborted = (
                f"fault at t={i * ts:.2f} s: non-finite command {out.command} (NaN/Inf in the control path); never sent"
            )
            break
        backend.write(i, out.command)
        overrun = loop.done(sample.received_ns, sample.sampled_ns, cpu0) if loop is not None else False
        run.overruns += overrun
        if recorder is not None:
            elapsed = time.perf_counter_ns() - c0
            cpu = time.thread_time_ns() - cpu0 if cpu0 is not None else 0
            ref_raw = (raw[i, 0], raw[i, 1])
            record = cycle_record(
                run.trial,
                i,
                i * ts,
                wake,
                elapsed,
                m,
                out,
                mu,
                ref_raw,
                learn_rows[i],
                sample.fresh,
                sample.status,
                overrun,
                cpu_ns=cpu,
            )
            recorder.cycle(run.t0_ns + i * ts_ns, record)
        outs.append(out)
        req = io.requested_stop(i, (raw[i, 0] - m.yaw, raw[i, 1] - m.pitch))
        if req is not None:
            run.stop, run.aborted = req.kind, f"safe stop at t={(i + 1) * ts:.2f} s: {req.reason}"
            break
        wake = loop.wait().wake_ns if loop is not None else time.perf_counter_ns()
        sample = backend.read(i + 1)
        m = sample.measurement
        meas.append(m)
        missing = _after_read(run, i + 1, sample, missing)
        if run.aborted:
            break
    run.sample, run.ctrl, run.wake = sample, ctrl, wake


def _after_read(run: _Trial, i: int, sample: Sample, missing: int) -> int:
    """Judge cycle ``i``'s measurement (held too long, beyond the limits, the error bound, a failed log).

    Sets ``run.stop`` and ``run.aborted`` when the trial must end; returns the count of cycles
    the backend has held the last valid value (it decides how long that is acceptable). It runs
    every cycle: the bounds are read once per trial (``run.bounds``), a message only on a stop.
    """
    limits, hold, max_error = run.bounds
    backend, recorder, m = run.io.backend, run.io.recorder, sample.measurement
    missing, kind, why = measurement_stop(
        sample.fresh, sample.status, missing, hold, backend.fault, m.yaw, m.pitch, limits
    )
    if kind is not None:
        run.stop, run.aborted = kind, stop_message(kind, _at(run, i), why)
        return missing
    r_yaw, r_pitch = run.learn_rows[i]
    e_yaw, e_pitch = r_yaw - m.yaw, r_pitch - m.pitch
    if not (abs(e_yaw) <= max_error[0] and abs(e_pitch) <= max_error[1]):  # NaN-safe: NaN fails too
        run.stop = StopKind.LIMIT
        run.aborted = (
            f"error bound {_at(run, i)}: error yaw {e_yaw:+.3g} rad, pitch {e_pitch:+.3g} rad "
            f"(trial.max_error_rad {list(max_error)}): the trial is diverging"
        )
    elif recorder is not None and recorder.failed:
        run.stop, run.aborted = StopKind.SAFE_STOP, f"safe stop {_at(run, i)}: {recorder.error}"
    return missing


def _at(run: _Trial, i: int) -> str:
    return f"at t={i * run.sc.cfg.control.sample_time_s:.2f} s"


def _stop(run: _Trial) -> None:
    """End an aborted trial: log its stop cycle, then 0 V at once (faults, e-stop) or a ramp (the rest)."""
    last = run.outs[-1].command if run.outs else (0.0, 0.0)
    ramp = 0.0 if run.stop is not None and run.stop.immediate else run.sc.cfg.loop.safe_stop_ramp_s
    _log_stop_cycle(run, len(run.outs), last if ramp else (0.0, 0.0), run.aborted or "")
    safe_stop(run.io.backend, run.io.loop, last, ramp, len(run.outs))


def reference_samples(sc: Scenario, learn: np.ndarray) -> list[ReferenceSample]:
    """The learning reference and its rate per inner sample, for two-degree-of-freedom targets; [] if none."""
    if not any(r.ff_step for r in sc.controller.rotors):
        return []
    rate = np.gradient(learn, sc.cfg.control.sample_time_s, axis=0)
    return [ReferenceSample((a[0], a[1]), (b[0], b[1])) for a, b in zip(learn.tolist(), rate.tolist())]


def _log_stop_cycle(run: _Trial, i: int, command: tuple[float, float], reason: str) -> None:
    """Log the cycle in which a trial stopped: its measurement, flags, the stop output and why."""
    recorder, sc, sample = run.io.recorder, run.sc, run.sample
    if recorder is None:
        return
    assert sample is not None
    m = sample.measurement
    ts = sc.cfg.control.sample_time_s
    o = run.outs[-1] if run.outs else None
    rate, phi, torque = (o.rate, o.disturbance_estimate, o.torque_cmd) if o else ((0.0, 0.0),) * 3
    mu = run.ff[min(i, sc.n_inner - 1) // sc.per_outer]
    raw, learn = sc.raw_reference, run.learn_rows[i]
    recorder.cycle(
        run.t0_ns + i * round(ts * 1e9),
        LoggedCycle(
            run.trial,
            i,
            i * ts,
            time.perf_counter_ns(),
            0,
            m.yaw,
            m.pitch,
            rate[0],
            rate[1],
            phi[0],
            phi[1],
            mu[0],
            mu[1],
            torque[0],
            torque[1],
            command[0],
            command[1],
            m.omega_tail,
            m.omega_main,
            raw[i, 0],
            raw[i, 1],
            learn[0],
            learn[1],
            False,
            False,
            sample.fresh,
            sample.status,
            False,
            reason,
        ),
    )


def safe_stop(
    backend: IoBackend, loop: FixedRateLoop | None, last_command: tuple[float, float], ramp_s: float, cycle: int
) -> None:
    """Ramp the voltages linearly from ``last_command`` to 0 within ``ramp_s`` (real time), then disarm.

    Without a loop (offline, lockstep) there is no time to ramp in: the output goes to 0 at once.
    The last command is a disarm (0 V, not armed), so a node that rebooted is never armed again.
    """
    if loop is not None and ramp_s > 0:
        n = max(1, round(ramp_s * 1e9 / loop.period_ns))
        for j in range(1, n + 1):
            loop.wait()
            backend.read(cycle + j)
            scale = 1.0 - j / n
            backend.write(cycle + j, (last_command[0] * scale, last_command[1] * scale))
            loop.done()
        cycle += n
    backend.idle(cycle)


def idle_cycles(
    backend: IoBackend,
    loop: FixedRateLoop,
    duration_s: float,
    supervise: Supervisor | None = None,
    until: Callable[[], bool] | None = None,
) -> StopRequest | None:
    """Keep the bus alive with disarmed 0 V cycles for ``duration_s`` (or until ``until()``).

    Returns the supervisor's stop request if it gave one.
    """
    loop.start()
    n = None if duration_s == float("inf") else round(duration_s * 1e9 / loop.period_ns)
    i = 0
    while n is None or i < n:
        loop.wait()
        sample = backend.read(i)
        backend.idle(i)
        loop.done(sample.received_ns, sample.sampled_ns)
        if supervise is not None:
            req = supervise(-1, (0.0, 0.0))
            if req is not None:
                return req
        if until is not None and until():
            return None
        i += 1
    return None


def _record(
    sc: Scenario, learn: np.ndarray, meas: list, outs: list, feedforward: np.ndarray, aborted: str | None
) -> TrialRecord:
    n = len(outs)
    mm = np.array(meas)
    angles = mm[:, :2]
    t = sc.t_s[: n + 1]
    idx = np.arange(n) // sc.per_outer
    o = np.array(outs, dtype=float).reshape(n, len(ControlOutput._fields), 2)  # one conversion for all fields
    f = ControlOutput._fields
    return TrialRecord(
        t_s=t,
        angles_rad=angles,
        reference_rad=sc.raw_reference[: n + 1],
        learning_reference_rad=learn[: n + 1],
        feedforward=np.asarray(feedforward)[idx],
        disturbance_estimate=o[:, f.index("disturbance_estimate")],
        rates_rad_s=o[:, f.index("rate")],
        torque_cmd_Nm=o[:, f.index("torque_cmd")],
        command=o[:, f.index("command")],
        rotor_speed_rad_s=mm[:-1, 2:4],
        saturated=o[:, f.index("saturated")] > 0.5,
        aborted=aborted,
    )


def _axes(x: np.ndarray) -> tuple[float, float]:
    """A per-axis (or per-rotor) pair of a length-2 array."""
    return float(x[0]), float(x[1])


def outer_saturation(sc: Scenario, sat: np.ndarray) -> np.ndarray:
    full = np.ones((sc.n_inner, 2), dtype=bool)
    full[: len(sat)] = sat
    return np.asarray(full.reshape(sc.n_outer, sc.per_outer, 2).any(axis=1), dtype=bool)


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
    mu = model_inverse_feedforward(
        learn, sc.cfg.control.sample_time_s, sc.per_outer, sc.cfg.control.gamma1, sc.cfg.control.gamma2
    )
    return np.clip(mu, -np.asarray(sc.cfg.ilc.feedforward_limit), np.asarray(sc.cfg.ilc.feedforward_limit))


def evaluate(sc: Scenario, k: int, rec: TrialRecord, update: UpdateResult, wall_s: float) -> TrialResult:
    """Figures of a recorded trial against the raw reference."""
    err = rec.reference_rad - rec.angles_rad
    lerr = rec.learning_reference_rad - rec.angles_rad
    steps = trial_steps(sc.cfg, rec.t_s, rec.angles_rad, rec.reference_rad)
    sat = rec.saturated.mean(axis=0) if len(rec.saturated) else np.zeros(2)
    return TrialResult(
        k,
        _axes(rms(err)),
        _axes(np.max(np.abs(err), axis=0)),
        _axes(rms(lerr)),
        tuple(steps),
        _axes(sat),
        update,
        rec.aborted,
        wall_s,
        rec.overruns,
        rec.stop,
    )


def _say_unsettled(cfg: Config, trial: int, worst_rad: tuple[float, float], first: bool) -> None:
    """A homing that did not settle: a warning with the fix for the run's first, the rest at debug level."""
    h = cfg.home
    short = cfg.control.estimator.applied_torque == "measured" and worst_rad[0] > h.band_rad[0]
    (log.warning if first else log.debug)(
        "trial %d: homing did not settle: |start pose − angle| reached yaw %.3f, pitch %.3f rad over the last "
        "home.settle_s %g s, outside home.band_rad %s; the trial started after home.max_s %g s from there "
        "(widen home.band_rad or raise home.max_s%s)%s",
        trial,
        worst_rad[0],
        worst_rad[1],
        h.settle_s,
        list(h.band_rad),
        h.max_s,
        "; yaw resting short of the pose is the steady error that control.estimator.applied_torque "
        "measured_regularised removes, docs/design.md §7"
        if short
        else "",
        "; said once per run, the log's homing_unsettled events have every trial" if first else "",
    )


def with_overrides(cfg: Config, law: str | None = None) -> Config:
    """``cfg`` with a different ILC law (CLI ``--ilc``)."""
    if law is None:
        return cfg
    return dataclasses.replace(cfg, ilc=dataclasses.replace(cfg.ilc, law=law))


class FeedforwardPlanner(Protocol):
    """What :func:`iterate_trials` needs of a planner (:class:`trms_rt.planning.planner.SettlePlanner`)."""

    after_trial: int

    def start(self, trial: int, record: TrialRecord, used: np.ndarray, learned: np.ndarray) -> None: ...

    def ready(self) -> bool: ...

    def result(self) -> PlanOutcome: ...

    def cancel(self) -> None: ...


def _plan_next(
    cfg: Config,
    k: int,
    rec: TrialRecord,
    ff_used: np.ndarray,
    state: IlcState,
    planner: FeedforwardPlanner,
    io: TrialIo,
    t0_ns: int,
) -> tuple[IlcState, bool]:
    """Trial k+1's feedforward replanned from ``state``'s; True if a stop came while it ran (the plan is dropped)."""
    log.info("trial %d: planning the yaw steps for trial %d on the rig model", k, k + 1)
    planner.start(k, rec, ff_used, state.feedforward)
    stopped = False
    if io.loop is not None:
        stopped = idle_cycles(io.backend, io.loop, float("inf"), io.supervise, until=planner.ready) is not None
        if stopped:
            planner.cancel()
    outcome = planner.result()
    if io.recorder is not None:
        at_ns = t0_ns + round(cfg.trial.duration_s * 1e9) if io.loop is None else time.time_ns()
        io.recorder.event(at_ns, "settle_plan", trial=k, **outcome.as_dict())
    if stopped:
        return state, True
    if not outcome.planned:
        log.info("trial %d: not planned (%s)", k, outcome.reason)
        return dataclasses.replace(state, feedforward=outcome.feedforward), False
    log.info(
        "trial %d: planned in %.1f s (%d step(s), %d simulations), settling score %.2f, predicted cost %.3g -> %.3g%s%s",
        k,
        outcome.seconds,
        outcome.steps,
        outcome.simulations,
        outcome.measured_score,
        outcome.cost_before,
        outcome.cost_after,
        " (from the windows kept before: this trial settled worse)" if outcome.reverted else "",
        " (this trial missed the last plan's prediction: one step)" if outcome.prediction_held is False else "",
    )
    return dataclasses.replace(state, feedforward=outcome.feedforward), False


@dataclass(frozen=True)
class TrialRun:
    """How a run of trials is set up: where it runs, what watches it, where it starts (all optional).

    The defaults run offline on the plant model (:class:`SimBackend`) from the initial
    feedforward, numbered from 1, unlogged.

    Attributes
    ----------
    seed : int, optional
        Noise seed of the default in-process plant (without ``backend``).
    on_record : callable(trial, TrialRecord), optional
        Called with each trial's record as it ends.
    backend : IoBackend, optional
        Defaults to the in-process plant (:class:`SimBackend`).
    recorder : Recorder, optional
        Every cycle, each trial's summary and feedforward, and the learning events are
        logged; log times are consecutive trial times from the start of the run (offline), or
        the wall clock (with a loop).
    loop : FixedRateLoop, optional
        Real-time pacing: trials are separated by ``loop.pause_s`` of disarmed 0 V cycles
        (the ILC update runs at the start of the pause), overruns are counted, and a trial
        with overruns is not learned from.
    supervise : callable, optional
        Per-cycle supervisor (see :func:`run_trial`); a reason ends the trial and the run.
    feedforward : (n_outer, 2) array, optional
        Resume learning from this feedforward μ instead of the initial one.
    on_learned : callable(trial, IlcState), optional
        Called after each update (e.g. to save the feedforward).
    first_trial : int
        Number of the first trial (a service numbers its trials across batches).
    planner : FeedforwardPlanner, optional
        Replans the learned feedforward between trials from ``planner.after_trial`` on
        (``settle_plan:``, :mod:`trms_rt.planning.planner`); with a loop the bus is kept alive with
        disarmed cycles while it runs.
    plan_after_last : bool
        Plan after the last trial too (a service: its next batch starts from the saved feedforward).
    """

    seed: int | None = None
    on_record: Callable[[int, TrialRecord], None] | None = None
    backend: IoBackend | None = None
    recorder: Any = None
    loop: FixedRateLoop | None = None
    supervise: Supervisor | None = None
    feedforward: np.ndarray | None = None
    on_learned: Callable[[int, IlcState], None] | None = None
    first_trial: int = 1
    planner: FeedforwardPlanner | None = None
    plan_after_last: bool = False


def iterate_trials(cfg: Config, trials: int, run: TrialRun = TrialRun()) -> Iterator[TrialResult]:
    """Run ``trials`` trials of ``cfg`` with learning in between, yielding each trial's result as it ends.

    ``run`` says where they run and what watches them (:class:`TrialRun`; default: offline).
    """
    seed, on_record, backend, recorder, loop = run.seed, run.on_record, run.backend, run.recorder, run.loop
    supervise, feedforward, on_learned, first_trial = run.supervise, run.feedforward, run.on_learned, run.first_trial
    planner, plan_after_last = run.planner, run.plan_after_last
    sc = make_scenario(cfg)
    if backend is None:
        from trms_rt.backends.sim import SimBackend

        backend = SimBackend(cfg, seed)
    io = TrialIo(backend, recorder, loop, supervise)
    last = first_trial + trials - 1
    x0 = cfg.trial.initial_angles_rad
    pose: tuple[float, float] | None = x0
    state: IlcState = initial_state(initial_feedforward(sc, x0) if feedforward is None else feedforward)
    unsettled_said = False  # a homing that did not settle is warned about once per run
    # a run's first cycles can meet start-up transients (new process, new bus connection): in the
    # soak one in ~20 runs lost 3 cycles 0.03 s into its first trial. Disarmed, that costs nothing.
    if (
        loop is not None
        and cfg.loop.warmup_s > 0
        and idle_cycles(backend, loop, cfg.loop.warmup_s, supervise) is not None
    ):
        return
    run_ns = time.time_ns()
    trial_ns = round((cfg.trial.duration_s + cfg.home.max_s) * 1e9)  # offline log times: room for homing
    for k in range(first_trial, last + 1):
        t0 = time.perf_counter()
        t0_ns = run_ns + (k - first_trial) * trial_ns if loop is None else time.time_ns()
        backend.begin_trial(pose, k)
        ff_used = state.feedforward
        if recorder is not None and loop is not None:
            recorder.event(t0_ns, "trial_start", trial=k)
        rec = run_trial(sc, io, pose, ff_used, k, t0_ns)
        if rec.homing_unsettled_rad is not None:
            _say_unsettled(cfg, k, rec.homing_unsettled_rad, first=not unsettled_said)
            unsettled_said = True
        if loop is not None:
            backend.idle(sc.n_inner + 1)  # disarm at once: the node must not time out while we learn
        why_not = _why_not_learned(cfg, rec, recorder)
        state, upd = ilc_update(
            sc.ilc, state, learning_error(sc, rec), outer_saturation(sc, rec.saturated), not why_not, why_not=why_not
        )
        stopped = False
        if planner is not None and upd.accepted and k >= planner.after_trial and (plan_after_last or k < last):
            state, stopped = _plan_next(cfg, k, rec, ff_used, state, planner, io, t0_ns)
        if on_learned is not None:
            on_learned(k, state)
        if on_record is not None:
            on_record(k, rec)
        result = evaluate(sc, k, rec, upd, time.perf_counter() - t0)
        if recorder is not None:
            end_ns = t0_ns + trial_ns - 1 if loop is None else time.time_ns()
            _log_trial_end(io, k, (t0_ns, end_ns), rec, upd, result, ff_used, cfg.ilc.period_s)
        gc.collect()  # between trials, where a pause costs nothing
        yield result
        if (rec.stop is not None and rec.stop.ends_run) or (recorder is not None and recorder.failed) or stopped:
            return  # a safe stop or a fault ends the run: disarmed until an explicit re-arm
        pose = None if (cfg.trial.start == "continue" and rec.aborted is None) else x0
        if loop is not None and k < last and idle_cycles(backend, loop, cfg.loop.pause_s, supervise) is not None:
            return


def _why_not_learned(cfg: Config, rec: TrialRecord, recorder: CycleSink | None) -> str:
    """Why a trial is not learned from (aborted, overruns, saturated, the log failed), or ''."""
    sat_share = float(rec.saturated.mean(axis=0).max()) if len(rec.saturated) else 0.0
    if rec.aborted:
        return f"trial aborted: {rec.aborted}"
    if rec.overruns:
        return f"{rec.overruns} deadline overrun(s) in the trial"
    if sat_share > cfg.ilc.max_saturation_share:
        return f"saturated in {100 * sat_share:.0f} % of the trial (ilc.max_saturation_share {cfg.ilc.max_saturation_share:g})"
    if recorder is not None and recorder.failed:
        return "logging failed"
    return ""


def _log_trial_end(
    io: TrialIo,
    k: int,
    times_ns: tuple[int, int],
    rec: TrialRecord,
    upd: UpdateResult,
    result: TrialResult,
    ff_used: np.ndarray,
    period_s: float,
) -> None:
    """A trial's feedforward, summary and events in the log: start and end log times ``times_ns``."""
    recorder = io.recorder
    assert recorder is not None
    t0_ns, end_ns = times_ns
    recorder.feedforward(t0_ns, k, period_s, ff_used)
    recorder.trial_summary(end_ns, result.as_dict())
    if rec.aborted:
        recorder.event(end_ns, "trial_aborted", trial=k, reason=rec.aborted)
    if not upd.accepted:
        recorder.event(end_ns, "update_rejected", trial=k, reason=upd.reason)
    if io.loop is not None:
        recorder.event(end_ns, "loop_timing", trial=k, **io.loop.stats())
    bus_stats = io.backend.stats
    if bus_stats:  # frame classification counts (E2E statuses, stale, out of range, send failures)
        recorder.event(end_ns, "bus_stats", trial=k, counts=dict(bus_stats), e2e=io.backend.e2e_states)
