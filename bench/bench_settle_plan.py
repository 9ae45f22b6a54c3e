"""How long a settle plan takes, and what resuming the model trial from its pieces saves.

For each config: ``--trials`` ordinary trials (no planning) give a learned feedforward; then, in
this process, the plan's Jacobian is taken twice on the rig model, by resuming each column's runs
from the unchanged trial's state at its piece (what the planner does) and by simulating whole
trials (two per piece), and the two are compared bit for bit. Last, one whole plan as a run makes
it: :class:`~trms_rt.planning.planner.SettlePlanner` with its ``settle_plan.workers`` processes.

    python bench/bench_settle_plan.py [-c config/trms_two_dof.yaml ...] [--trials 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
from _tree import ROOT

from trms_rt.config import load_config
from trms_rt.control.settle import settle_layout
from trms_rt.planning import planner
from trms_rt.runtime.trials import TrialRun, iterate_trials

DEFAULT = [str(ROOT / "config" / "trms_two_dof.yaml"), str(ROOT / "config" / "trms_two_dof_two_period.yaml")]


def learned_trial(cfg, trials: int):
    """The record, feedforward run and feedforward learned of the last of ``trials`` unplanned trials."""
    off = dataclasses.replace(cfg, settle_plan=dataclasses.replace(cfg.settle_plan, after_trial=0))
    seen: dict = {}
    learned: dict = {}
    for _ in iterate_trials(
        off,
        trials,
        TrialRun(
            seed=1,
            on_record=lambda k, rec: seen.__setitem__("rec", rec),
            on_learned=lambda k, state: learned.__setitem__("ff", state.feedforward),
        ),
    ):
        pass
    rec = seen["rec"]
    sc_per_outer = round(cfg.ilc.period_s / cfg.control.sample_time_s)
    return rec, rec.feedforward[::sc_per_outer].copy(), learned["ff"].copy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", nargs="+", default=DEFAULT)
    ap.add_argument("--trials", type=int, default=5, help="ordinary trials before the plan")
    args = ap.parse_args()
    for path in args.config:
        cfg = load_config(path)
        if cfg.settle_plan.after_trial <= 0:
            print(f"{path}: settle_plan.after_trial is 0 (planning off); give a config that plans", file=sys.stderr)
            continue
        rec, used, learned = learned_trial(cfg, args.trials)
        planner.load_worker(cfg)
        layout = settle_layout(cfg)
        n, probe = layout.n_params, cfg.settle_plan.probe_rad_s2
        t0 = time.perf_counter()
        resumed = planner.jacobian_columns((learned, list(range(n)), probe))
        t1 = time.perf_counter()
        columns = []
        for j in range(n):
            e = np.zeros(n)
            e[j] = probe
            columns.append((planner.model_residual((learned, e)) - planner.model_residual((learned, -e))) / (2 * probe))
        whole = np.column_stack(columns)
        t2 = time.perf_counter()
        same = np.array_equal(resumed, whole)
        print(
            f"{path}: {cfg.trial.duration_s:g} s trial, {len(layout.windows)} window(s), {n} pieces; "
            f"Jacobian in one process: resumed {t1 - t0:.2f} s, whole trials {t2 - t1:.2f} s "
            f"({(t2 - t1) / (t1 - t0):.1f}x), identical: {same}"
        )
        with planner.SettlePlanner(cfg) as plan:
            for label in ("first plan (workers start)", "second plan"):
                plan.start(args.trials, rec, used, learned)
                out = plan.result()
                print(f"  {label}: {out.seconds:.2f} s, {out.simulations} simulations, planned {out.planned}")


if __name__ == "__main__":
    main()
