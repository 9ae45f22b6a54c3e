"""How far noise alone moves yaw in a hold: the same trial under different noise seeds.

Trial 1 of a run has the same feedforward μ for every seed (learning has not started), and the
simulated rig's only random input is its tachometer noise (``plant.sensing.tacho_noise_rad_s``;
angle noise 0 in the shipped configs). So the spread of yaw across seeds over a hold is what the
noise does through the inner loop. For each yaw disturbance-filter corner
(``control.estimator.disturbance_filter_hz`` yaw, given with ``--yaw-filter-hz``) and each hold
window, prints the largest deviation of one seed from the mean over seeds and its standard
deviation, next to the settling band of a 0.8 rad step. Settle planning is off (trial 1 has no
plan before it anyway).

    python studies/hold_noise.py [-c config/trms_two_dof_two_period.yaml] [--seeds 8]
                                     [--yaw-filter-hz 0.1003 0.05] [--hold 20 29.5 --hold 50 59.5]
"""

from __future__ import annotations

import argparse
import logging

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.config import Config, load_config, with_settings
from trms_rt.runtime.trials import iterate_trials

STEP_RAD = 0.8


def hold_yaw(cfg: Config, seed: int, holds: list[tuple[float, float]]) -> list[np.ndarray]:
    """Yaw (rad) of trial 1 over each hold window, one array per window."""
    records = []
    for _ in iterate_trials(cfg, 1, seed=seed, on_record=lambda k, rec: records.append(rec)):
        pass
    rec = records[-1]
    t = rec.t_s[: len(rec.angles_rad)]
    return [rec.angles_rad[(t >= lo) & (t < hi), 0] for lo, hi in holds]


def with_yaw_filter(cfg: Config, hz: float) -> Config:
    """``cfg`` with the yaw φ̂ filter at ``hz`` and no settle planning."""
    pitch_hz = cfg.control.estimator.disturbance_filter_hz[1]
    return with_settings(cfg, {"control.estimator.disturbance_filter_hz": [hz, pitch_hz], "settle_plan.after_trial": 0})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms_two_dof_two_period.yaml")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument(
        "--yaw-filter-hz", type=float, nargs="+", help="corners (default: the config's value and half of it)"
    )
    ap.add_argument(
        "--hold",
        type=float,
        nargs=2,
        action="append",
        metavar=("FROM_S", "TO_S"),
        help="hold windows (default 20-29.5, 50-59.5 s)",
    )
    args = ap.parse_args()
    if args.seeds < 2:
        ap.error("--seeds: a spread needs at least 2 seeds")
    logging.disable(logging.WARNING)  # homing's warning is the same for every seed
    cfg = load_config(args.config)
    holds = [tuple(h) for h in args.hold] if args.hold else [(20.0, 29.5), (50.0, 59.5)]
    holds = [(lo, min(hi, cfg.trial.duration_s)) for lo, hi in holds if lo < cfg.trial.duration_s]
    own = cfg.control.estimator.disturbance_filter_hz[0]
    band_mrad = cfg.trial.settle_band * STEP_RAD * 1e3
    print(f"{args.config}: {args.seeds} seeds, trial 1; band of a {STEP_RAD} rad step ±{band_mrad:.1f} mrad")
    for hz in args.yaw_filter_hz or [own, own / 2]:
        per_seed = [hold_yaw(with_yaw_filter(cfg, hz), s, holds) for s in range(args.seeds)]
        for i, (lo, hi) in enumerate(holds):
            lengths = {len(p[i]) for p in per_seed}
            if len(lengths) > 1:
                print(f"  yaw filter {hz:g} Hz, hold {lo:g}-{hi:g} s: a trial ended early (aborted); no spread")
                continue
            y = np.array([p[i] for p in per_seed])
            dev = y - y.mean(axis=0)
            print(
                f"  yaw filter {hz:g} Hz, hold {lo:g}-{hi:g} s: largest deviation {np.abs(dev).max() * 1e3:5.1f} mrad, "
                f"sd {dev.std() * 1e3:4.2f} mrad, mean yaw {y.mean():+.3f} rad"
            )


if __name__ == "__main__":
    main()
