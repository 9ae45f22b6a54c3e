"""Settle planning beside the trials: the rig model simulated in worker processes.

Between two trials :class:`SettlePlanner` takes the learned feedforward and replans the yaw μ
around each yaw step (:mod:`trms_rt.control.settle`): one Levenberg–Marquardt step on the weighted
settling residual, with a central-difference Jacobian of the *closed loop* simulated on the rig
model (the config's ``plant:``), and the residual corrected by what the model got wrong about the
trial just measured. It runs in a background thread that farms the simulations out to
``settle_plan.workers`` processes at normal priority, off the loop's CPU, while the loop keeps
the bus alive with disarmed cycles; :func:`trms_rt.runtime.trials.iterate_trials` waits for it.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, wait
from typing import Any, TypeVar

import numpy as np

from trms_rt.config import Config
from trms_rt.control.settle import (
    PlanOutcome,
    SettleLayout,
    damped_step,
    owned_by_plan,
    piece_cycles,
    residual_end_cycle,
    settle_layout,
    settle_residual,
    settling_score,
    with_change,
)
from trms_rt.planning.model_trial import model_start, simulate
from trms_rt.runtime.rtsetup import step_aside
from trms_rt.runtime.trials import TrialRecord, make_scenario

log = logging.getLogger(__name__)

MODEL_NOISE_SEED = (
    2_147_483_647  # the model's sensor noise: the same in every simulation, so differences are the change's
)
MAX_TRIES = 5  # damping raises (×4) before a plan gives up and keeps the learned μ

_WORKER: dict = {}
_T = TypeVar("_T")


def _init_worker(cfg: Config, parent: int | None = None) -> None:
    """Worker process of run ``parent`` (pid): below the loop, off its CPU, with its own copy of the scenario."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the run answers it
    step_aside(cfg.loop.cpu)
    # the parent's pid from the parent itself: a run killed while its workers start is not theirs
    watched = os.getppid() if parent is None else parent
    threading.Thread(target=_exit_with_parent, args=(watched,), name="parent-watch", daemon=True).start()
    load_worker(cfg)


def load_worker(cfg: Config) -> None:
    """What this process's simulations share: the scenario, the windows and the homed model trial (the
    worker's initializer; a bench or a test calls it to run the worker's jobs in its own process)."""
    sc = make_scenario(cfg)
    _WORKER.update(
        cfg=cfg, sc=sc, layout=settle_layout(cfg), trial=model_start(sc, MODEL_NOISE_SEED, cfg.trial.initial_angles_rad)
    )


def _exit_with_parent(parent: int) -> None:
    """A killed run cannot stop its workers, and one blocked on the task queue never sees EOF (its
    copy of the queue holds the write end too): leave within 0.2 s of the parent's death."""
    while os.getppid() == parent:
        time.sleep(0.2)
    os._exit(0)


WORKER_TERM_WAIT_S = 2.0  # from SIGTERM to SIGKILL, and from SIGKILL to giving up


def _still_running(
    processes: list[multiprocessing.process.BaseProcess], timeout_s: float
) -> list[multiprocessing.process.BaseProcess]:
    """The processes that have not exited within ``timeout_s`` (s), seen on their sentinels."""
    by_sentinel: dict[Any, multiprocessing.process.BaseProcess] = {p.sentinel: p for p in processes}
    deadline = time.monotonic() + timeout_s
    while by_sentinel:
        left_s = deadline - time.monotonic()
        if left_s <= 0:
            break
        for ended in multiprocessing.connection.wait(list(by_sentinel), left_s):
            by_sentinel.pop(ended)
    return list(by_sentinel.values())


def model_outcome(job: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The settling residual and the angles (n_inner + 1, 2) rad of one model trial with feedforward
    ``job[0]`` changed by ``job[1]``.

    A worker's job: the process runs :func:`load_worker` first (a bench or a test may, too).
    """
    feedforward, change = job
    cfg, sc, layout, trial = _WORKER["cfg"], _WORKER["sc"], _WORKER["layout"], _WORKER["trial"]
    angles, _ = simulate(sc, trial, with_change(feedforward, layout, change))
    residual = settle_residual(cfg, layout, sc.t_s, angles, trial.learning_reference_rad, sc.raw_reference, change)
    return residual, angles


def model_residual(job: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The settling residual of one model trial (:func:`model_outcome` without the angles)."""
    return model_outcome(job)[0]


def jacobian_columns(job: tuple[np.ndarray, list[int], float]) -> np.ndarray:
    """Central-difference columns of the settling residual for pieces ``job[1]`` around ``job[0]``
    (a worker's job, as :func:`model_residual`).

    A piece's change cannot move the cycles before it, and no residual reads the cycles after the
    last window: each run resumes from the unchanged trial's state where its piece starts and stops
    there, instead of simulating the whole trial. The columns are the same, to the bit.
    """
    feedforward, pieces, probe_rad_s2 = job
    cfg, sc, layout, trial = _WORKER["cfg"], _WORKER["sc"], _WORKER["layout"], _WORKER["trial"]
    starts = piece_cycles(layout, sc.per_outer)
    end = residual_end_cycle(layout, cfg.control.sample_time_s)
    nominal, kept = simulate(sc, trial, feedforward, last_cycle=end, keep=[starts[j] for j in pieces])
    full = np.full((sc.n_inner + 1, 2), np.nan)  # past the residuals' end: never read
    full[: len(nominal)] = nominal
    columns = []
    for j in pieces:
        first = starts[j]
        sides = []
        for sign in (1.0, -1.0):
            change = np.zeros(layout.n_params)
            change[j] = sign * probe_rad_s2
            # a nominal that stopped before this piece: the changed run stops there too
            segment = (
                simulate(sc, trial, with_change(feedforward, layout, change), kept[first], end)[0]
                if first in kept
                else nominal[first:]
            )
            angles = full.copy()
            angles[first : first + len(segment)] = segment
            sides.append(
                settle_residual(cfg, layout, sc.t_s, angles, trial.learning_reference_rad, sc.raw_reference, change)
            )
        columns.append((sides[0] - sides[1]) / (2 * probe_rad_s2))
    return np.column_stack(columns)


class SettlePlanner:
    """Plans the yaw μ around the yaw steps between trials (``settle_plan:``), one plan at a time.

    Parameters
    ----------
    cfg : Config
        ``settle_plan.after_trial`` > 0; its ``plant:`` is the model planned on, unless ``model``.
    model : Config, optional
        The config whose plant is simulated instead (a bench's rig that differs from the model).
    """

    def __init__(self, cfg: Config, model: Config | None = None):
        self.cfg = cfg
        self.model = cfg if model is None else model
        self.after_trial = cfg.settle_plan.after_trial
        self.layout: SettleLayout = settle_layout(cfg)
        sc = make_scenario(cfg)
        self._t_s = sc.t_s  # the model's residuals are on the full grid, so the measured one is too
        self._pool: ProcessPoolExecutor | None = None
        self._thread: threading.Thread | None = None
        self._outcome: PlanOutcome | None = None
        self._bias: np.ndarray | None = None
        self._reference_rad = sc.raw_reference
        self._predicted: tuple[float, np.ndarray] | None = None  # the last plan's (predicted_trial_cost, μ)
        self._kept: tuple[float, np.ndarray] | None = None  # (settling score, μ) of the last trial kept
        # (settling score, μ) of the last trial the ordinary law ran before the first plan: planning must
        # never leave the rig worse than that, whatever the model says
        self._unplanned: tuple[float, np.ndarray] | None = None
        self._rejections = 0  # plans in a row whose trial settled worse than the one kept
        self._damping = cfg.settle_plan.damping
        self._off = ""  # why planning stopped for this run ("" = on)
        self._cancel = threading.Event()

    # ------------------------------------------------------------------ the job

    def start(self, trial: int, record: TrialRecord, used: np.ndarray, learned: np.ndarray) -> None:
        """Begin planning the μ for the trial after ``trial`` (which ran ``used`` and learned ``learned``)."""
        if self._thread is not None:
            self.result()
        self._outcome = None
        self._cancel.clear()
        self._thread = threading.Thread(
            target=self._run, args=(trial, record, used.copy(), learned.copy()), name="settle-plan", daemon=True
        )
        self._thread.start()

    def ready(self) -> bool:
        """True when the plan started last has finished (or none was started)."""
        return self._thread is None or not self._thread.is_alive()

    def result(self) -> PlanOutcome:
        """The plan started last; waits for it."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._outcome is None:
            raise RuntimeError("SettlePlanner.result() before start()")
        return self._outcome

    def cancel(self) -> None:
        """Stop the plan under way within 0.05 s (simulations running finish unseen); its outcome keeps the learned μ."""
        self._cancel.set()

    def close(self) -> None:
        """Stop the plan under way and end the worker processes at once."""
        self.cancel()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._stop_workers()

    def _stop_workers(self) -> None:
        """End the pool's processes without waiting for the simulations they run (nothing reads them).

        Waiting instead took 8 s after Ctrl-C on a loaded machine: workers at nice 10 beside two
        busy processes were still importing or simulating. Exits are seen on each process's
        sentinel, which reaps nothing: the pool's own thread reaps them, and a second waiter
        racing it could read a reaped worker as alive.
        """
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())  # terminate_workers() from 3.14
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.terminate()
        running = _still_running(processes, WORKER_TERM_WAIT_S)
        for p in running:
            p.kill()
        if _still_running(running, WORKER_TERM_WAIT_S):
            log.warning("%d settle-plan worker(s) outlived SIGKILL for %.0f s", len(running), WORKER_TERM_WAIT_S)

    def __enter__(self) -> SettlePlanner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the plan

    def _map(self, work: Callable[[Any], _T], jobs: list) -> list[_T]:
        if self._cancel.is_set():
            raise _Cancelled
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.cfg.settle_plan.workers,
                mp_context=multiprocessing.get_context("spawn"),  # no fork of a process with a real-time thread
                initializer=_init_worker,
                initargs=(self.model, os.getpid()),
            )
        futures = [self._pool.submit(work, job) for job in jobs]
        while True:  # a stop request must not wait for a Jacobian's worth of simulations
            _, pending = wait(futures, timeout=0.05)
            if not pending:
                return [f.result() for f in futures]
            if self._cancel.is_set():
                for f in pending:
                    f.cancel()
                raise _Cancelled

    def _run(self, trial: int, record: TrialRecord, used: np.ndarray, learned: np.ndarray) -> None:
        step_aside(self.cfg.loop.cpu)  # before the pool's processes and threads start from here
        t0 = time.perf_counter()
        try:
            self._outcome = self._plan(record, used, learned, t0)
        except _Cancelled:
            self._outcome = PlanOutcome(learned, "cancelled", time.perf_counter() - t0)
        except Exception as exc:  # a plan that fails must never take the run with it: the learned μ stays
            self._stop_workers()  # a worker that died breaks the pool: the next plan starts a new one
            log.warning(
                "settle plan after trial %d failed (%s: %s); trial %d runs the learned μ",
                trial,
                type(exc).__name__,
                exc,
                trial + 1,
            )
            self._outcome = PlanOutcome(learned, f"failed: {type(exc).__name__}: {exc}", time.perf_counter() - t0)

    def _plan(self, record: TrialRecord, used: np.ndarray, learned: np.ndarray, t0: float) -> PlanOutcome:
        sp, layout = self.cfg.settle_plan, self.layout
        zero = np.zeros(layout.n_params)
        measured = settle_residual(
            self.cfg, layout, self._t_s, record.angles_rad, record.learning_reference_rad, record.reference_rad, zero
        )
        measured_cost = 0.5 * float(measured @ measured)
        held = None  # a trial that did not run the last plan's μ (its update was rejected) checks nothing
        if sp.trust_margin > 0 and self._predicted is not None and np.array_equal(used, self._predicted[1]):
            held = measured_cost <= self._predicted[0] * (1.0 + sp.trust_margin)
        self._predicted = None
        score = settling_score(self.cfg, layout, record.t_s, record.angles_rad, record.reference_rad)
        if self._unplanned is None:
            self._unplanned = (score, used.copy())
        base, reverted = used, False
        worse_than_unplanned = score > self._unplanned[0] * (1.0 + sp.reject_margin)
        if (
            not self._off
            and self._kept is not None
            and (score > self._kept[0] * (1.0 + sp.reject_margin) or worse_than_unplanned)
        ):
            # the rig settled worse than on the windows kept last: back to those, with shorter steps
            base, reverted = self._kept[1], True
            self._rejections += 1
            self._damping *= 4.0
            if self._rejections >= sp.max_rejections:
                self._off = (
                    f"off for this run: {self._rejections} plans in a row settled worse on the rig than "
                    f"planned or than the ordinary law before planning (settle_plan.max_rejections "
                    f"{sp.max_rejections}); the ordinary law has the yaw windows again, from where it left "
                    "them (is the config's plant this rig's? trms-rt identify)"
                )
                log.warning("settle planning %s", self._off)
                # the model mispredicts this rig: never leave the rig on its plans' windows
                return PlanOutcome(
                    owned_by_plan(learned, self._unplanned[1], layout),
                    self._off,
                    time.perf_counter() - t0,
                    measured_cost=measured_cost,
                    measured_score=score,
                )
        elif not self._off:
            self._kept = (score, used.copy())
            self._rejections = 0
            self._damping = sp.damping
        if self._off:
            return PlanOutcome(
                learned, self._off, time.perf_counter() - t0, measured_cost=measured_cost, measured_score=score
            )
        learned = owned_by_plan(learned, base, layout)  # kept as it ran if no step helps
        (model_used, _), (model_learned, _) = self._map(model_outcome, [(used, zero), (learned, zero)])
        bias = measured - model_used
        if self._bias is not None and sp.bias_memory > 0:
            bias = sp.bias_memory * self._bias + (1.0 - sp.bias_memory) * bias
        self._bias = bias
        residual = model_learned + bias
        first = float(residual @ residual)
        why = "reverted to the windows kept last: the rig settled worse than planned" if reverted else ""
        # more than one step only on a model whose last prediction held: a longer step on a wrong one
        # takes the rig further from where it was measured
        iterations = sp.iterations if held or sp.trust_margin == 0 else 1
        total, residual, before, steps, sims = self._descend(learned, residual, bias, iterations)
        if not steps:
            why = "; ".join(filter(None, [why, f"no step lowered the cost in {MAX_TRIES} tries"]))
        planned: np.ndarray | None = total if steps else None
        trial_part = residual[: len(residual) - layout.n_params]  # without the change term, as measured
        predicted_trial_cost = 0.5 * float(trial_part @ trial_part)
        if planned is not None:
            limit = np.asarray(self.cfg.ilc.feedforward_limit)
            feedforward = np.clip(with_change(learned, layout, planned), -limit, limit)
        else:  # the windows stay as they ran
            feedforward = learned
        self._predicted = (predicted_trial_cost, feedforward)
        return PlanOutcome(
            feedforward,
            why,
            time.perf_counter() - t0,
            sims,
            0.5 * first,
            0.5 * before,
            change=planned,
            measured_cost=measured_cost,
            measured_score=score,
            reverted=reverted,
            steps=steps,
            predicted_trial_cost=predicted_trial_cost,
            prediction_held=held,
        )

    def _descend(
        self, learned: np.ndarray, residual: np.ndarray, bias: np.ndarray, iterations: int
    ) -> tuple[np.ndarray, np.ndarray, float, int, int]:
        """Damped Gauss-Newton steps on the model from ``learned``: (change, residual, cost, steps, simulations).

        Each step starts from where the last left (its Jacobian there); a step is taken only if it
        lowers the cost, the damping growing ×4 per refused try, at most :data:`MAX_TRIES`.
        """
        layout = self.layout
        before = float(residual @ residual)
        damping, total, sims, steps = self._damping, np.zeros(layout.n_params), 2, 0
        for _ in range(iterations):
            jacobian = self._jacobian(with_change(learned, layout, total))
            sims += 2 * layout.n_params
            for _ in range(MAX_TRIES):
                change = damped_step(jacobian, residual, damping)
                trial_residual, _ = self._map(model_outcome, [(learned, total + change)])[0]
                trial_residual = trial_residual + bias
                sims += 1
                after = float(trial_residual @ trial_residual)
                if after < before:
                    break
                damping *= 4.0
            else:
                break
            total, residual, before, steps = total + change, trial_residual, after, steps + 1
        return total, residual, before, steps, sims

    def _jacobian(self, feedforward: np.ndarray) -> np.ndarray:
        """The settling residual's Jacobian (k, n_params) at ``feedforward``, its columns farmed out."""
        layout = self.layout
        chunks = 2 * self.cfg.settle_plan.workers  # interleaved: each worker gets early (long) and late (short) pieces
        parts = [list(range(c, layout.n_params, chunks)) for c in range(min(chunks, layout.n_params))]
        blocks = self._map(jacobian_columns, [(feedforward, part, self.cfg.settle_plan.probe_rad_s2) for part in parts])
        jacobian = np.empty((blocks[0].shape[0], layout.n_params))
        for part, block in zip(parts, blocks):
            jacobian[:, part] = block
        return jacobian


class _Cancelled(Exception):
    pass


def make_planner(cfg: Config, model: Config | None = None) -> SettlePlanner | None:
    """The planner ``cfg.settle_plan`` asks for (on ``model``'s plant if given), or None when planning is off."""
    return SettlePlanner(cfg, model) if cfg.settle_plan.after_trial > 0 else None


@contextlib.contextmanager
def planner_for(cfg: Config, model: Config | None = None) -> Iterator[SettlePlanner | None]:
    """:func:`make_planner` for a run (None when planning is off), its worker processes stopped after.

    The workers are started with ``spawn`` (a process with a real-time thread is never forked), so
    each imports the main module again: a script that calls this needs the
    ``if __name__ == "__main__":`` guard. Without it every worker runs the script's trials before it
    takes a job (its own plans fail, each with a warning) and writes the script's outputs again.
    """
    planner = make_planner(cfg, model)
    try:
        yield planner
    finally:
        if planner is not None:
            planner.close()
