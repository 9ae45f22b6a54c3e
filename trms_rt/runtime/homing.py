"""Homing: before a trial, bring the rig to its start pose and hold it there, armed, under the inner loop.

A rig that has paused at 0 V rests with pitch at its zero-thrust angle and the rotors stopped;
from there the first seconds of a trial are spent spinning the main rotor up, and its reaction
kicks yaw (docs/design.md §6). Homing runs those seconds before the trial instead: the same
inner loop (eq. 24 + eq. 14) with the feedforward of the designed model along a quintic from
where the rig is to ``trial.initial_angles_rad``, until both angles have stayed within
``home.band_rad`` for ``home.settle_s``. The trial then starts from a held pose with the rotors
at the speeds that hold it and the controller's estimates warm, the same state every trial.

The pose is held with the designed model's feedforward at rest there, μ = Γ1 · pose, the same in
every trial (holding it with the trial's learned μ(0) instead tied one trial's start to the
last one's learning and diverged, docs/design.md §6). Every homing cycle is
supervised and logged like a trial's (samples −n … −1 before the trial's sample 0). Homing that
has not settled after ``home.max_s`` starts the trial anyway, from where the rig is, and says so.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass

from trms_rt.config import Config
from trms_rt.control.controller import ControllerParams, ControllerState, controller_step
from trms_rt.logs.recorder import LoggedCycle, cycle_record
from trms_rt.runtime.context import TrialIo
from trms_rt.runtime.stops import StopKind, measurement_stop, stop_message
from trms_rt.signals import Sample


@dataclass
class HomeResult:
    """Where homing left the rig, and whether the trial may start."""

    ctrl: ControllerState
    sample: Sample
    wake_ns: int
    cycles: int  # homing cycles run (each with a command written)
    stop: StopKind | None  # None: homed, the trial starts
    reason: str | None
    last_command: tuple[float, float]
    max_error_rad: tuple[float, float]  # largest |start pose − angle| of the last settle_s
    settled: bool = False  # held within home.band_rad for home.settle_s (else home.max_s ran out)


def home_feedforward(
    start_rad: tuple[float, float],
    pose_rad: tuple[float, float],
    t_s: float,
    move_s: float,
    gamma1: tuple[float, float],
    gamma2: tuple[float, float],
) -> tuple[float, float]:
    """μ = r̈ + Γ2 ṙ + Γ1 r along a quintic from ``start_rad`` to ``pose_rad`` (inverse of eq. 15), rad/s².

    Past ``move_s`` the quintic holds the pose: μ = Γ1 · pose.
    """
    out = []
    for a in range(2):
        d = pose_rad[a] - start_rad[a]
        if move_s <= 0 or t_s >= move_s:
            r, rd, rdd = pose_rad[a], 0.0, 0.0
        else:
            s = max(t_s, 0.0) / move_s
            r = start_rad[a] + d * s**3 * (10 - 15 * s + 6 * s * s)  # references.quintic, in floats: per cycle
            rd = d * 30 * s * s * (1 - s) ** 2 / move_s
            rdd = d * 60 * s * (1 - s) * (1 - 2 * s) / move_s**2
        out.append(rdd + gamma2[a] * rd + gamma1[a] * r)
    return out[0], out[1]


@dataclass(frozen=True)
class HomingStart:
    """Where homing starts: the pose to reach, and the controller state, measurement and wake time of the
    cycle the trial would start with; ``first_tag`` is the bus cycle of that sample (its SYNC; the first
    homing CMD answers it)."""

    pose_rad: tuple[float, float]
    ctrl: ControllerState
    sample: Sample
    wake_ns: int
    first_tag: int


@dataclass
class _Homing:
    """Homing's running state from cycle to cycle."""

    ctrl: ControllerState
    sample: Sample
    wake_ns: int
    j: int = 0
    missing: int = 0
    inside: int = 0
    last: tuple[float, float] = (0.0, 0.0)
    stop: StopKind | None = None
    reason: str | None = None
    settled: bool = False


def home(
    cfg: Config, cp: ControllerParams, io: TrialIo, start: HomingStart, trial: int = 0, t0_ns: int = 0
) -> HomeResult:
    """Run homing cycles until the rig holds ``start.pose_rad`` (see the module text).

    Parameters
    ----------
    io : TrialIo
        The backend, and the log (it gets the homing cycles at the end, samples −n … −1, log
        times ``t0_ns`` + j·Ts), the loop and the supervisor, as for a trial.
    start : HomingStart
        The pose, and the controller state, measurement and wake time as the trial would start.

    Returns
    -------
    HomeResult
        ``stop`` None when the trial may start (``settled`` says whether the rig held the pose
        within the band); else why homing ended (a fault, a stop request, a limit): the trial
        must not start and the caller stops safely.
    """
    h = cfg.home
    ts = cfg.control.sample_time_s
    n_settle = max(1, round(h.settle_s / ts))
    window: collections.deque[tuple[float, float]] = collections.deque(maxlen=n_settle)
    logged: list[LoggedCycle] = []
    m = start.sample.measurement
    run = _Homing(start.ctrl, start.sample, start.wake_ns)
    origin = (m.yaw, m.pitch)
    for _ in range(max(1, round(h.max_s / ts))):
        if not _homing_cycle(cfg, cp, io, start, run, origin, logged, trial):
            break
        err = (
            abs(start.pose_rad[0] - run.sample.measurement.yaw),
            abs(start.pose_rad[1] - run.sample.measurement.pitch),
        )
        window.append(err)
        past_move = run.j * ts >= h.move_s
        run.inside = run.inside + 1 if past_move and err[0] <= h.band_rad[0] and err[1] <= h.band_rad[1] else 0
        if run.inside >= n_settle:
            run.settled = True
            break
    if io.recorder is not None:
        n, ts_ns = len(logged), round(ts * 1e9)
        for k, c in enumerate(logged):
            io.recorder.cycle(t0_ns + k * ts_ns, c._replace(sample=k - n, t_s=(k - n) * ts))
    return HomeResult(
        run.ctrl, run.sample, run.wake_ns, run.j, run.stop, run.reason, run.last, _worst(window), run.settled
    )


def _homing_cycle(
    cfg: Config,
    cp: ControllerParams,
    io: TrialIo,
    start: HomingStart,
    run: _Homing,
    origin: tuple[float, float],
    logged: list[LoggedCycle],
    trial: int,
) -> bool:
    """One homing cycle: command, record, supervise, read; False when homing must end (``run.stop`` says why)."""
    ts = cfg.control.sample_time_s
    c0 = time.perf_counter_ns()
    cpu0 = time.thread_time_ns() if io.loop is not None or io.recorder is not None else None
    pose, m, backend, loop = start.pose_rad, run.sample.measurement, io.backend, io.loop
    mu = home_feedforward(origin, pose, run.j * ts, cfg.home.move_s, cfg.control.gamma1, cfg.control.gamma2)
    run.ctrl, out = controller_step(cp, run.ctrl, m, mu)
    if not (math.isfinite(out.command[0]) and math.isfinite(out.command[1])):
        run.stop, run.reason = StopKind.FAULT, f"fault while homing: non-finite command {out.command}; never sent"
        return False
    backend.write(start.first_tag + run.j, out.command)
    run.last = out.command
    overrun = loop.done(run.sample.received_ns, run.sample.sampled_ns, cpu0) if loop is not None else False
    if io.recorder is not None:
        s = run.sample
        elapsed = time.perf_counter_ns() - c0
        cpu = time.thread_time_ns() - cpu0 if cpu0 is not None else 0
        logged.append(
            cycle_record(
                trial,
                run.j,
                run.j * ts,
                run.wake_ns,
                elapsed,
                m,
                out,
                mu,
                pose,
                pose,
                s.fresh,
                s.status,
                overrun,
                cpu_ns=cpu,
            )
        )
    run.j += 1
    # cycle 0, not −1 (idle): the rig is armed, so stop and e-stop requests apply here too
    req = io.requested_stop(0, (pose[0] - m.yaw, pose[1] - m.pitch))
    if req is not None:
        run.stop, run.reason = req.kind, f"safe stop while homing: {req.reason}"
        return False
    run.wake_ns = loop.wait().wake_ns if loop is not None else time.perf_counter_ns()
    run.sample = backend.read(start.first_tag + run.j)
    m = run.sample.measurement
    limits = (cfg.trial.yaw_limit_rad, cfg.trial.pitch_limit_rad)
    run.missing, kind, why = measurement_stop(
        run.sample.fresh,
        run.sample.status,
        run.missing,
        cfg.bus.measurement_hold_cycles,
        backend.fault,
        m.yaw,
        m.pitch,
        limits,
    )
    if kind is not None:
        run.stop, run.reason = kind, stop_message(kind, "while homing", why)
        return False
    return True


def _worst(window: collections.deque[tuple[float, float]]) -> tuple[float, float]:
    if not window:
        return (math.nan, math.nan)
    return (max(e[0] for e in window), max(e[1] for e in window))
