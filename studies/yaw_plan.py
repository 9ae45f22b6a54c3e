"""How fast could yaw make the t = 15 s step with the tail alone, the main rotor as learned?

Runs --trials offline trials of the config (learning in between), takes the last trial's main-rotor
voltage as given, and searches the tail voltage (one value per --piece-s, within ±voltage_limit_V)
that brings yaw into its 2 % band by --target-s after the step and keeps it there, on the full
plant model (scipy.optimize.least_squares). Prints the settling time of that plan against the
step's bound, next to the trial's own, and what the plan asks of the tail: how long it sits at each
voltage limit and how fast the tail's speed changes, against the configured speed-rate limits.

    python studies/yaw_plan.py [-c config/trms.yaml] [--trials 10] [--target-s 2.6 3.3]
"""

from __future__ import annotations

import argparse
import time

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np
from scipy.optimize import least_squares

from trms_rt.config import load_config
from trms_rt.control.model import derive_parameters
from trms_rt.runtime.trials import iterate_trials
from trms_rt.sim.plant import PlantState, advance


def settle_s(y: np.ndarray, target: float, band: float, ts: float) -> float:
    """Time after the window's start from which |y − target| stays within ``band``."""
    out = np.flatnonzero(np.abs(y - target) > band)
    return 0.0 if len(out) == 0 else (out[-1] + 1) * ts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--step-s", type=float, default=15.0, help="time of the yaw step (default 15)")
    ap.add_argument("--window-s", type=float, default=6.0, help="planned window after the step (default 6)")
    ap.add_argument("--piece-s", type=float, default=0.1, help="tail voltage held per piece (default 0.1)")
    ap.add_argument("--target-s", type=float, nargs="+", default=[2.6, 3.3], help="in the band from here on")
    args = ap.parse_args()
    cfg = load_config(args.config)
    p = derive_parameters(cfg.plant)
    ts = cfg.control.sample_time_s
    substeps = max(1, round(cfg.plant.integration_rate_hz * ts))
    records = []
    for _ in iterate_trials(cfg, args.trials, on_record=lambda k, rec: records.append(rec)):
        pass
    rec = records[-1]
    i0 = round(args.step_s / ts)
    n = round(args.window_s / ts)
    per = max(1, round(args.piece_s / ts))
    target = float(rec.reference_rad[i0 + 1, 0])
    bound = next((b.bound_s for b in cfg.trial.step_bounds if b.axis == "yaw" and b.t_s == args.step_s), float("nan"))
    band = cfg.trial.settle_band * abs(target - float(rec.reference_rad[i0 - 1, 0]))
    v_lim = cfg.control.actuator.voltage_limit_V
    s0 = PlantState(*rec.angles_rad[i0], *rec.rates_rad_s[i0], *rec.rotor_speed_rad_s[i0], 0.0, 0.0, args.step_s)
    u_main = rec.command[i0 : i0 + n, 1]

    def simulate(pieces: np.ndarray) -> np.ndarray:
        u_tail = np.repeat(pieces, per)[:n]
        s, prev, out = s0, (float(u_tail[0]), float(u_main[0])), []
        for k in range(n):
            cmd = (float(u_tail[k]), float(u_main[k]))
            s = advance(p, s, prev, cmd, ts / substeps, substeps, 1)
            prev = cmd
            out.append((s.yaw, s.omega_tail))
        return np.array(out)

    own = settle_s(rec.angles_rad[i0 + 1 : i0 + 1 + n, 0], target, band, ts)
    print(f"{args.config}, trial {len(records)}: yaw step at {args.step_s:g} s to {target:+.2f} rad, bound {bound:g} s")
    print(f"  the trial itself: settles in {own:.2f} s ({own / bound:.2f}x)")
    limits = cfg.control.actuator
    print(
        f"  configured tail speed-rate limits: {limits.speed_rate_limit_rad_s2[0]:g} rad/s² falling, "
        f"{limits.speed_rise_rate_limit_rad_s2[0]:g} rising"
    )
    m = -(-n // per)
    guess = np.where(np.arange(m) * per * ts < 2.0, -v_lim, v_lim) * np.sign(target - s0.yaw)
    for t_in in args.target_s:
        k_in = round(t_in / ts)
        weight = (np.arange(n) >= k_in).astype(float)

        def residual(v: np.ndarray, weight: np.ndarray = weight) -> np.ndarray:
            y = simulate(v)[:, 0]
            return np.concatenate([weight * (y - target) / (band / 3), 0.02 * np.diff(v)])

        t0 = time.perf_counter()
        sol = least_squares(residual, guess, bounds=(-v_lim, v_lim), diff_step=1e-3, max_nfev=40)
        run = simulate(sol.x)
        st = settle_s(run[:, 0], target, band, ts)
        wdot = np.abs(np.diff(run[:, 1])) / ts
        at_neg = np.sum(sol.x <= -0.98 * v_lim) * per * ts
        at_pos = np.sum(sol.x >= 0.98 * v_lim) * per * ts
        print(
            f"  plan for the band by {t_in:g} s: settles in {st:.2f} s ({st / bound:.2f}x); tail at -{v_lim:g} V "
            f"{at_neg:.1f} s, at +{v_lim:g} V {at_pos:.1f} s; tail |dω/dt| p50 {np.median(wdot):.0f}, max "
            f"{wdot.max():.0f} rad/s²; tail speed {run[:, 1].min():.0f}..{run[:, 1].max():.0f} rad/s "
            f"({time.perf_counter() - t0:.0f} s)"
        )


if __name__ == "__main__":
    main()
