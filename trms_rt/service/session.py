"""``trms-rt run`` and ``trms-rt serve``: trials and the daemon around the real-time loop.

One thread runs the loop (the caller's, with SCHED_FIFO if permitted). Helper threads —
the MCAP writer and the control socket — are started before the real-time setup and stay
mostly idle. Everything the outside world asks for (signals, ``trms-rt ctl``) only sets a
flag or queues a command; the loop acts on it in :meth:`Session.supervise`, between cycles.
"""

from __future__ import annotations

import collections
import logging
import signal
import threading
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from trms_rt.backends.base import IoBackend
from trms_rt.config import Config, with_settings
from trms_rt.control.ilc import IlcState
from trms_rt.errors import ConfigError
from trms_rt.planning.planner import SettlePlanner, planner_for
from trms_rt.runtime.loop import FixedRateLoop, OverrunPolicy, WallClock
from trms_rt.runtime.rtsetup import RealtimeReport
from trms_rt.runtime.stops import SessionState, StopKind, StopRequest
from trms_rt.runtime.trials import TrialResult, TrialRun, idle_cycles, iterate_trials, make_scenario
from trms_rt.service.control_socket import Command, ControlRequest, ControlServer
from trms_rt.service.notify import Notifier
from trms_rt.service.store import config_fingerprint, save_feedforward

log = logging.getLogger(__name__)

# What a live client with --live-control may change: how the next batch learns and pauses, never
# what a cycle commands or what μ means, so the saved feedforward keeps the file's fingerprint.
LIVE_SETTINGS = frozenset(
    {
        "ilc.learning_gain",
        "ilc.error_weight",
        "ilc.change_weight",
        "ilc.q_filter_s",
        "ilc.learn_after_s",
        "ilc.reject_margin",
        "ilc.max_saturation_share",
        "loop.pause_s",
    }
)


def make_loop(cfg: Config) -> FixedRateLoop:
    """The wall-clock loop at control.sample_time_s with the configured overrun policy."""
    lc = cfg.loop
    return FixedRateLoop(
        cfg.control.sample_time_s,
        WallClock(cfg.loop.spin_us),
        OverrunPolicy(lc.overrun_limit, lc.overrun_window_s, lc.grace_s),
    )


def connect_realtime(cfg: Config) -> tuple[IoBackend, RealtimeReport]:
    """The rig's I/O node backend, then this thread's real-time setup, each step logged.

    The backend comes first so that its receive and heartbeat threads start before the
    setup, under the default scheduler; only the loop's thread runs SCHED_FIFO.
    """
    from trms_rt.backends.emulated import can_node_backend
    from trms_rt.runtime.rtsetup import prepare_realtime

    backend = can_node_backend(cfg, lockstep=False)
    rt = prepare_realtime(cfg.loop)
    rt.log_to(log)
    return backend, rt


class Session:
    """Runs trial batches on a real-time loop and answers to signals, the watchdog and ``ctl``.

    Parameters
    ----------
    cfg : Config
    backend : IoBackend
        Connected (the node's heartbeat seen).
    err : text stream
        Progress line and messages.
    recorder : Recorder, optional
    notifier : Notifier, optional
        systemd notify (READY, STATUS, WATCHDOG).
    control : ControlServer, optional
    feedforward : (n_outer, 2) array, optional
        Resumed μ.
    state_file : Path, optional
        Where the learned μ is saved after every update and at exit.
    progress : bool
        Live progress line on ``err``.
    trials_learned : int
        Trials the resumed feedforward was learned from.
    """

    def __init__(
        self,
        cfg: Config,
        backend: IoBackend,
        err: TextIO,
        recorder=None,
        notifier: Notifier | None = None,
        control: ControlServer | None = None,
        feedforward: np.ndarray | None = None,
        state_file: Path | None = None,
        progress: bool = False,
        trials_learned: int = 0,
    ) -> None:
        self.cfg = cfg
        self.backend = backend
        self.err = err
        self.recorder = recorder
        self.notifier = notifier or Notifier({})
        self.control = control
        self.feedforward = feedforward
        self.state_file = state_file
        self.progress = progress
        self.loop = make_loop(cfg)
        self.ts = cfg.control.sample_time_s
        self.fingerprint = config_fingerprint(cfg)
        self.state = SessionState.STARTING
        self.stop_request: StopRequest | None = None  # consumed by the next trial cycle (or cleared when idle)
        self.terminating: str | None = None  # SIGTERM/SIGINT: leave after a safe stop
        self.pending_trials = 0
        self.trial = 0
        self.batch_end = 0
        self.trials_done = 0
        self.t_s = 0.0
        self.last_error = (0.0, 0.0)
        self.results: list[TrialResult] = []
        self.saved_trial: int | None = None  # trials learned from, as saved
        self.trials_learned = trials_learned
        self._batch_learned = 0
        self.messages: list[str] = []
        self.fault: str | None = None  # set when a batch ends in a fault; cleared only by `ctl rearm`
        self._next_watchdog = 0
        self._cycle = 0
        self._batch_start = 1
        self.settings_changed: dict[str, object] = {}  # live changes since start, applied from the next batch
        self._settings_queue: collections.deque[tuple[dict[str, object], Config]] = collections.deque()
        self._settings_lock = threading.Lock()
        self._planner: SettlePlanner | None = None  # the batch's, while it runs
        self._requested_cfg = cfg  # the config with every accepted request, queued or applied

    # ------------------------------------------------------------------ signals

    def install_signal_handlers(self, *signums: int) -> None:
        for s in signums:
            signal.signal(s, self._on_signal)

    def _on_signal(self, signum: int, frame) -> None:
        self.terminating = signal.Signals(signum).name
        self.pending_trials = 0

    # ------------------------------------------------------------------ per cycle

    def supervise(self, cycle: int, error_rad: tuple[float, float]) -> StopRequest | None:
        """Called by the loop after every command: watchdog, commands, progress; a request stops the trial."""
        now = self.loop.clock.now_ns()
        self._cycle += 1
        wd = self.notifier.watchdog_period_ns
        # WATCHDOG=1 only while the loop meets its deadlines: a starving loop lets systemd restart us
        if wd and now >= self._next_watchdog and self.loop.overruns_in_window() == 0:
            self.notifier.notify(WATCHDOG=1)
            self._next_watchdog = now + wd
        if cycle >= 0:
            self.t_s = (cycle + 1) * self.ts
            self.last_error = error_rad
        if self.control is not None:
            while self.control.commands:
                self._command(self.control.commands.popleft())
        while self._settings_queue:
            changes, self.cfg = self._settings_queue.popleft()
            self.settings_changed.update(changes)
            self._event("settings", changes=changes, applies="from the next batch")
        if self._cycle % 50 == 0:
            self._report_progress()
        if cycle < 0 and self.fault is None and self.backend.fault:  # between trials or idle: still supervised
            in_batch = self.state is SessionState.PAUSE
            self._enter_fault(self.backend.fault)
            if in_batch:  # ends the batch; serve's idle goes on, disarmed, refusing trials
                return StopRequest(StopKind.FAULT, f"fault: {self.fault}")
        if self.terminating:
            return StopRequest(StopKind.SAFE_STOP, f"{self.terminating}: stopping")
        if self.stop_request:
            why, self.stop_request = self.stop_request, None
            return why if cycle >= 0 else None  # idle: nothing to stop, the pending trials are dropped
        return None

    def _command(self, req: ControlRequest) -> None:
        if req.cmd is Command.TRIALS:
            self.pending_trials += req.n
        elif req.cmd is Command.STOP:
            self.pending_trials = 0
            self.stop_request = StopRequest(StopKind.SAFE_STOP, "stop requested (trms-rt ctl stop)")
        elif req.cmd is Command.ESTOP:
            self.pending_trials = 0
            self.stop_request = StopRequest(StopKind.E_STOP, "e-stop requested (trms-rt ctl estop)")
        elif req.cmd is Command.REARM:
            self.fault = None
            self.backend.clear_fault()
            if self.state is SessionState.FAULT:
                self.state = SessionState.IDLE
        self._event("command", cmd=req.cmd.value, **({"n": req.n} if req.cmd is Command.TRIALS else {}))

    def refuse(self, req: ControlRequest) -> str | None:
        """Why ``ctl`` cannot have this now (called on the control-socket thread)."""
        if req.cmd is Command.TRIALS and self.fault:
            return f"faulted: {self.fault}; find the cause, then `trms-rt ctl rearm`"
        if req.cmd is Command.REARM and not self.fault:
            return "not faulted: nothing to re-arm"
        return None

    def request_settings(self, changes: dict[str, object]) -> str | None:
        """Validate a live client's changes (any thread) and queue them for the loop; an error text or None.

        They apply from the next batch: a running batch keeps the settings it started with.
        """
        bad = sorted(str(k) for k in changes if k not in LIVE_SETTINGS)
        if bad:
            return (
                f"{', '.join(bad)[:200]}: not settable live (settable: {', '.join(sorted(LIVE_SETTINGS))}); "
                "edit the config file and restart for the others"
            )
        with self._settings_lock:
            try:
                new = with_settings(self._requested_cfg, changes)
            except ConfigError as exc:
                return str(exc)
            self._requested_cfg = new
            self._settings_queue.append((dict(changes), new))
        return None

    def _event(self, name: str, **detail) -> None:
        if self.recorder is not None:
            self.recorder.event(time.time_ns(), name, **detail)

    def _report_progress(self) -> None:
        st = self.status_line()
        if self.progress:
            self.err.write("\r" + st[:150].ljust(150))
            self.err.flush()
        if self.notifier.enabled and self._cycle % 100 == 0:
            self.notifier.notify(STATUS=st)

    @property
    def planning(self) -> bool:
        """A settle plan for the next trial is under way (the loop sends disarmed cycles meanwhile)."""
        planner = self._planner
        return planner is not None and self.state is SessionState.PAUSE and not planner.ready()

    def status_line(self) -> str:
        if self.planning:
            return (
                f"pause: planning the yaw steps of trial {self.trial + 1} on the rig model; "
                f"{self.trials_done} trial(s) done, overruns {self.loop.overruns}"
            )
        if self.state is SessionState.TRIAL:
            return (
                f"trial {self.trial} ({self.trial - self._batch_start + 1}/{self.batch_end - self._batch_start + 1}) "
                f"t {self.t_s:5.1f} s  error yaw {self.last_error[0]:+.3f} pitch {self.last_error[1]:+.3f} rad  "
                f"overruns {self.loop.overruns}"
            )
        return f"{self.state}; {self.trials_done} trial(s) done, overruns {self.loop.overruns}"

    def status(self) -> dict:
        """What ``trms-rt ctl status`` shows (called from the control-socket thread)."""
        last = self.results[-1].as_dict() if self.results else None
        return {
            "state": self.state,
            "planning": self.planning,
            "fault": self.fault,
            "line": self.status_line(),
            "trial": self.trial,
            "t_s": self.t_s,
            "error_rad": {"yaw": self.last_error[0], "pitch": self.last_error[1]},
            "pending_trials": self.pending_trials,
            "trials_done": self.trials_done,
            "saved_feedforward_trial": self.saved_trial,
            "loop": self.loop.stats(),
            "bus": _copy(self.backend.stats),
            "last_trial": last,
            "e2e": self.backend.e2e_states,
            "messages": self.messages[-5:],
            "settings_changed": _copy(self.settings_changed),
        }

    # ------------------------------------------------------------------ batches

    def run_batch(self, n: int, out: TextIO | None = None, json_lines: bool = False) -> list[TrialResult]:
        """Run ``n`` trials (pause between them), learning and saving after each; results in order."""
        import json

        self._batch_start = self.trials_done + 1
        self._batch_learned = 0
        self.batch_end = self.trials_done + n
        self.state = SessionState.TRIAL
        self._event("arm", trials=n, first=self._batch_start)
        results = []
        with planner_for(self.cfg) as planner:
            self._planner = planner
            try:
                for r in iterate_trials(
                    self.cfg,
                    n,
                    TrialRun(
                        backend=self.backend,
                        recorder=self.recorder,
                        loop=self.loop,
                        supervise=self._supervise_trial,
                        feedforward=self.feedforward,
                        on_learned=self._learned,
                        first_trial=self._batch_start,
                        planner=planner,
                        plan_after_last=True,
                    ),
                ):
                    results.append(r)
                    self.results.append(r)
                    self.trials_done = r.trial
                    if out is not None and json_lines:
                        out.write(json.dumps(r.as_dict()) + "\n")
                        out.flush()
                    if self.progress:
                        self.err.write("\n")
            finally:
                self._planner = None
        self.backend.idle(0)
        self.state = SessionState.IDLE
        if self.fault is None and results and results[-1].stop is StopKind.FAULT:
            self._enter_fault(results[-1].aborted or "the last trial ended in a fault")
        elif self.fault is not None:
            self.state = SessionState.FAULT
        self._event("disarm", trials=len(results))
        return results

    def _enter_fault(self, reason: str) -> None:
        """Disarmed and refusing trials until ``ctl rearm``; said on stderr, in status and in the log."""
        self.fault = reason
        self.state = SessionState.FAULT
        self.pending_trials = 0
        self.messages.append(f"FAULT: {reason}; disarmed until `trms-rt ctl rearm`")
        log.error("trms-rt: FAULT: %s", reason)
        self._event("fault", reason=reason)

    def _supervise_trial(self, cycle: int, error_rad: tuple[float, float]) -> StopRequest | None:
        if cycle == 0:
            self.trial = self.trials_done + 1
            self.state = SessionState.TRIAL
        elif cycle < 0:
            self.state = SessionState.PAUSE
        return self.supervise(cycle, error_rad)

    def _learned(self, k: int, state: IlcState) -> None:
        self.feedforward = state.feedforward
        self.trials_learned += state.trials_learned - self._batch_learned
        self._batch_learned = state.trials_learned
        if self.state_file is not None:
            self.save()

    def save(self) -> None:
        """Write the current μ atomically (after each update and at exit)."""
        if self.state_file is None or self.feedforward is None:
            return
        try:
            save_feedforward(self.state_file, self.feedforward, self.fingerprint, self.trials_learned)
            self.saved_trial = self.trials_learned
        except OSError as exc:
            msg = f"could not save the feedforward to {self.state_file}: {exc.strerror or exc}"
            self.messages.append(msg)
            log.warning("trms-rt: %s", msg)

    # ------------------------------------------------------------------ daemon

    def serve_forever(self) -> None:
        """Idle (disarmed, 0 V, bus alive) until ``ctl trials N``; run; repeat; until SIGTERM."""
        self.state = SessionState.IDLE
        self.notifier.notify(
            READY=1, STATUS=f"idle; ready for `trms-rt ctl trials N`; {self.messages[-1] if self.messages else ''}"
        )
        while not self.terminating:
            idle_cycles(
                self.backend,
                self.loop,
                float("inf"),
                self.supervise,
                until=lambda: self.pending_trials > 0 or bool(self.terminating),
            )
            if self.terminating:
                break
            n, self.pending_trials = self.pending_trials, 0
            if n and not self.fault:
                self.run_batch(n)

    def shutdown(self) -> None:
        """0 V and disarmed (the trial's safe stop has already ramped), feedforward saved."""
        self.state = SessionState.STOPPING
        self.notifier.notify(STOPPING=1, STATUS="stopping: 0 V, saving the feedforward, finishing the log")
        try:
            self.backend.idle(0)
        except Exception as exc:  # the bus may be gone; the node zeroes by itself after 3 cycles
            log.error("trms-rt: could not send the final 0 V command: %s", exc)
        self.save()
        self._event("stop", reason=self.terminating or "done", trials=self.trials_done)


def _copy(d: dict) -> dict:
    """A copy of a dict the loop thread may be adding keys to (a resize mid-copy raises: retry)."""
    for _ in range(5):
        try:
            return dict(d)
        except RuntimeError:
            continue
    return {}


def initial_feedforward_for(cfg: Config, state_file: Path, move_aside: bool = False):
    """The saved μ from ``state_file`` if it fits this config (a :class:`~trms_rt.service.store.Resumed`).

    ``move_aside``: a refused file is renamed out of the way (the service's own state file).
    """
    from trms_rt.service.store import load_feedforward

    sc = make_scenario(cfg)
    return load_feedforward(state_file, config_fingerprint(cfg), (sc.n_outer, 2), cfg.ilc.feedforward_limit, move_aside)


def stderr_is_tty(err: TextIO) -> bool:
    try:
        return err.isatty()
    except (AttributeError, ValueError):
        return False
