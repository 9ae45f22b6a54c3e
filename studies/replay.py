"""Is a missed step the learned μ's or the noise's? Replay each trial's μ under other noise seeds.

Runs ``--trials`` trials of one noise seed with learning and settle planning between them, as
``studies/yaw.py`` does, and keeps the feedforward μ each trial ran. Then each μ from trial
``--from-trial`` on is run again, without learning, on the model rig under ``--noise-seeds`` other
tachometer-noise seeds (the simulated rig's only random input). A step that misses (yaw over
1.5× its bound or 2 % overshoot, pitch after t = 0 over 1.05×) under every noise seed is the μ's;
one that misses under some is a μ at the edge, which the noise decides.

    python studies/replay.py [-c config/trms_two_dof_two_period.yaml] [--seed 22] [--trials 10]
                                 [--from-trial 4] [--noise-seeds 8] [--set settle_plan.bias_memory=0.8]
"""

from __future__ import annotations

import argparse
import logging

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np
import yaml

from trms_rt.config import Config, load_config, with_settings
from trms_rt.control.metrics import StepMetric, trial_steps
from trms_rt.planning import planner as planning
from trms_rt.planning.model_trial import model_start, simulate
from trms_rt.runtime.trials import Scenario, iterate_trials, make_scenario

YAW_LIMIT, PITCH_LIMIT, OVERSHOOT_LIMIT_PCT = 1.5, 1.05, 2.0
REPLAY_SEED_BASE = 1000  # noise seeds of the replays: 1000, 1001, ...


def misses(steps: list[StepMetric]) -> list[str]:
    """The judged steps after t = 0 that miss the yaw issue's figures, as ``axis@t ratio``."""
    out = []
    for s in steps:
        if s.t_s <= 0 or s.bound_s is None:
            continue
        limit = YAW_LIMIT if s.axis == "yaw" else PITCH_LIMIT
        if s.ratio is None or s.ratio > limit or (s.axis == "yaw" and s.overshoot_pct > OVERSHOOT_LIMIT_PCT):
            ratio = "unsettled" if s.ratio is None else f"{s.ratio:.2f}x"
            out.append(f"{s.axis}@{s.t_s:g} {ratio} {s.overshoot_pct:.1f}%")
    return out


def replay(cfg: Config, sc: Scenario, feedforward: np.ndarray, noise_seed: int) -> list[StepMetric]:
    """The steps of one model trial that runs ``feedforward`` (n_outer, 2) rad/s² under ``noise_seed``."""
    angles, _ = simulate(sc, model_start(sc, noise_seed, cfg.trial.initial_angles_rad), feedforward)
    n = len(angles)
    return trial_steps(cfg, sc.t_s[:n], angles, sc.raw_reference[:n])


def parse_set(items: list[str]) -> dict:
    """``KEY=VALUE`` pairs (VALUE in YAML) as settings for :func:`trms_rt.config.with_settings`."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set {item!r}: give KEY=VALUE, e.g. --set settle_plan.bias_memory=0.8")
        out[key] = yaml.safe_load(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms_two_dof_two_period.yaml")
    ap.add_argument("--seed", type=int, default=22, help="noise seed of the learning run (default 22)")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--from-trial", type=int, default=4, help="first trial whose μ is replayed (default 4)")
    ap.add_argument("--noise-seeds", type=int, default=8, help="replays of each μ (default 8)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a config setting (repeatable)")
    ap.add_argument("--show-plans", action="store_true", help="print each settle plan's log line")
    args = ap.parse_args()
    if args.trials < 1 or args.noise_seeds < 1:
        ap.error("--trials and --noise-seeds: at least 1")
    if args.show_plans:
        logging.basicConfig(level=logging.WARNING, format="    %(message)s")
        logging.getLogger("trms_rt.runtime.trials").setLevel(logging.INFO)
    else:
        logging.disable(logging.WARNING)  # homing's warning is the same for every trial
    cfg = load_config(args.config)
    settings = parse_set(args.set)
    if settings:
        cfg = with_settings(cfg, settings)
    sc = make_scenario(cfg)
    used: list[np.ndarray] = []
    print(f"{args.config} {settings or ''}: seed {args.seed}, {args.trials} trials")
    with planning.planner_for(cfg) as planner:
        for r in iterate_trials(
            cfg,
            args.trials,
            seed=args.seed,
            planner=planner,
            on_record=lambda k, rec: used.append(rec.feedforward[:: sc.per_outer].copy()),
        ):
            print(f"  trial {r.trial:2d}: misses {misses(list(r.steps)) or 'none'}", flush=True)
    print(f"replays under noise seeds {REPLAY_SEED_BASE}-{REPLAY_SEED_BASE + args.noise_seeds - 1}:")
    for k, feedforward in enumerate(used, 1):
        if k < args.from_trial:
            continue
        per_seed = [misses(replay(cfg, sc, feedforward, REPLAY_SEED_BASE + s)) for s in range(args.noise_seeds)]
        every = set.intersection(*({m.split()[0] for m in seed} for seed in per_seed))  # axis@t
        counts = [len(m) for m in per_seed]
        print(
            f"  μ of trial {k:2d}: missed steps per noise seed {counts}; "
            f"missed under every seed: {sorted(every) or 'none'}",
            flush=True,
        )


if __name__ == "__main__":
    main()
