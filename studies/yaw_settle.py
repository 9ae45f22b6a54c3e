"""Is there a yaw μ that settles the t = 15 s step within 1.5x, with this controller? And can a trial-
to-trial law find it?

Runs ``--trials`` offline trials of the config (learning in between, seed 0) and takes the yaw μ of
the last one. Then changes that μ in pieces of ``--piece-s`` over ``--window-s`` and minimises, on the
emulated closed loop (plant, controller, rate limits, noise), a settling objective: yaw against
the learning reference during the move (weight 0.3), yaw against its final value from
``--settle-s`` after the step (weight 8), pitch against its learning reference (weight 3) and the
change itself (0.02). Levenberg–Marquardt with a central-difference Jacobian (2 simulations per
piece), ``--iterations`` times; each iterate's yaw@15 / pitch@15 ratios are printed, and the result is
rerun on other noise seeds.

``--steps 15 30`` judges several yaw steps (each held at its final value until the next); the
60 s scenario needs a window over both.

``--learn-seeds N`` then tests a trial-to-trial law built on that: the Jacobian of the first
iteration, frozen, in a damped Gauss–Newton update x += −(JᵀJ + λI)⁻¹ Jᵀ r(measured trial) for
``--learn-trials`` trials after the usual ``--trials``, on seeds 1..N (pitch keeps its μ).

    python studies/yaw_settle.py [-c config/trms_two_dof.yaml] [--iterations 4] [--learn-seeds 4]
"""

from __future__ import annotations

import argparse
import time
from multiprocessing import Pool

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.backends.sim import SimBackend
from trms_rt.config import load_config
from trms_rt.runtime.trials import iterate_trials

W_MOVE, W_HOLD, W_PITCH, W_CHANGE = 0.3, 8.0, 3.0, 0.02
FD_STEP = 0.1  # rad/s² per piece for the central differences

ARGS: argparse.Namespace
MU_BASE: np.ndarray


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms_two_dof.yaml")
    ap.add_argument("--trials", type=int, default=10, help="ordinary trials before (default 10)")
    ap.add_argument("--window-s", type=float, nargs=2, default=[12.0, 21.0], help="where μ may change (s)")
    ap.add_argument("--piece-s", type=float, default=0.2, help="μ held per parameter (default 0.2 s)")
    ap.add_argument("--settle-s", type=float, default=3.0, help="yaw at its final value this long after a step (s)")
    ap.add_argument("--steps", type=float, nargs="+", default=[15.0], help="the yaw steps judged (s; default 15)")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--learn-seeds", type=int, default=0, help="test the frozen-Jacobian law on seeds 1..N")
    ap.add_argument("--learn-trials", type=int, default=8)
    ap.add_argument("--damping", type=float, default=150.0, help="λ of the frozen-Jacobian law")
    return ap.parse_args()


def setup(args: argparse.Namespace) -> None:
    global ARGS, MU_BASE
    ARGS = args
    cfg = load_config(args.config)
    states: list[np.ndarray] = []
    list(iterate_trials(cfg, args.trials, seed=0, on_learned=lambda k, s: states.append(s.feedforward.copy())))
    MU_BASE = states[-2]  # the μ the last trial ran with


def layout() -> tuple[int, int, int]:
    """(first outer sample, samples per piece, pieces)."""
    cfg = load_config(ARGS.config)
    period = cfg.ilc.period_s
    first, last = (round(t / period) for t in ARGS.window_s)
    per = max(1, round(ARGS.piece_s / period))
    return first, per, (last - first) // per


def with_change(mu: np.ndarray, x: np.ndarray) -> np.ndarray:
    first, per, n = layout()
    out = mu.copy()
    out[first : first + n * per, 0] += np.repeat(x, per)
    return out


def residuals(rec, x: np.ndarray) -> np.ndarray:
    t = rec.t_s[: len(rec.angles_rad)]
    yaw, pitch = rec.angles_rad[:, 0], rec.angles_rad[:, 1]
    ref = rec.learning_reference_rad
    end = ARGS.window_s[1] + 1.0
    both = (t >= ARGS.window_s[0]) & (t < end)
    hold = np.zeros_like(both)
    final = np.zeros_like(yaw)
    for k, step in enumerate(ARGS.steps):  # from settle_s after a step until the next one, at its final value
        until = ARGS.steps[k + 1] if k + 1 < len(ARGS.steps) else end
        m = (t >= step + ARGS.settle_s) & (t < until)
        hold |= m
        final[m] = rec.reference_rad[np.searchsorted(t, step) + 1, 0]
    move = both & ~hold
    return np.concatenate(
        [
            W_MOVE * (yaw[move] - ref[move, 0]),
            W_HOLD * (yaw[hold] - final[hold]),
            W_PITCH * (pitch[both] - ref[both, 1]),
            W_CHANGE * x,
        ]
    )


def trial(x: np.ndarray, seed: int = 0, backend=None, mu: np.ndarray | None = None):
    cfg = load_config(ARGS.config)
    recs: list = []
    ff = with_change(MU_BASE if mu is None else mu, x)
    result = next(
        iterate_trials(cfg, 1, seed=seed, backend=backend, feedforward=ff, on_record=lambda k, r: recs.append(r))
    )
    return result, recs[0]


def cost_vector(x: np.ndarray) -> np.ndarray:
    return residuals(trial(x)[1], x)


def jacobian_column(job: tuple[np.ndarray, int]) -> np.ndarray:
    x, j = job
    e = np.zeros_like(x)
    e[j] = FD_STEP
    return (cost_vector(x + e) - cost_vector(x - e)) / (2 * FD_STEP)


def ratios(result) -> str:
    parts = []
    for s in result.steps:
        if s.t_s in ARGS.steps:
            r = f"{s.ratio:.2f}x" if s.ratio is not None else "never"
            parts.append(f"{s.axis}@{s.t_s:g} {r} ({s.overshoot_pct:.1f} %)")
    return ", ".join(parts)


def learn(seed: int) -> tuple[int, list[str]]:
    cfg = load_config(ARGS.config)
    states: list[np.ndarray] = []
    list(iterate_trials(cfg, ARGS.trials, seed=seed, on_learned=lambda k, s: states.append(s.feedforward.copy())))
    base = states[-1]
    backend = SimBackend(cfg, seed + 1000)
    x = np.zeros(layout()[2])
    out = []
    for _ in range(ARGS.learn_trials):
        result, rec = trial(x, backend=backend, mu=base)
        out.append(ratios(result))
        x = x + GAIN @ residuals(rec, x)
    return seed, out


GAIN: np.ndarray


def main() -> None:
    global GAIN
    args = parse()
    setup(args)
    n = layout()[2]
    x = np.zeros(n)
    r = cost_vector(x)
    print(f"{args.config}: trial {args.trials}'s yaw μ, {n} pieces of {args.piece_s:g} s over {args.window_s} s")
    print(f"start: cost {0.5 * r @ r:.4g}; {ratios(trial(x)[0])}", flush=True)
    lam = 1.0
    first_jac = None
    with Pool(2, initializer=setup, initargs=(args,)) as pool:
        for it in range(args.iterations):
            t0 = time.time()
            jac = np.column_stack(pool.map(jacobian_column, [(x, j) for j in range(n)]))
            first_jac = jac if first_jac is None else first_jac
            grad = jac.T @ r
            for _ in range(8):
                step = -np.linalg.solve(jac.T @ jac + lam * np.eye(n), grad)
                r_new = cost_vector(x + step)
                if r_new @ r_new < r @ r:
                    x, r, lam = x + step, r_new, max(lam / 3, 1e-3)
                    break
                lam *= 4
            print(
                f"iteration {it + 1}: cost {0.5 * r @ r:.4g}, λ {lam:.3g}, {time.time() - t0:.0f} s; "
                f"{ratios(trial(x)[0])}",
                flush=True,
            )
        for seed in (1, 2, 3):
            print(f"  the same μ, noise seed {seed}: {ratios(trial(x, seed=seed)[0])}")
        print("change of μ per piece (rad/s²):", np.array2string(np.round(x, 3), max_line_width=100))
        if args.learn_seeds and first_jac is not None:
            GAIN = -np.linalg.solve(first_jac.T @ first_jac + args.damping * np.eye(n), first_jac.T)
            print(
                f"\nfrozen-Jacobian law (λ {args.damping:g}), trials {args.trials + 1}..{args.trials + args.learn_trials}:"
            )
            with Pool(2, initializer=_learn_setup, initargs=(args, GAIN)) as lp:
                for seed, out in lp.imap(learn, range(1, args.learn_seeds + 1)):
                    print(
                        f"  seed {seed}: "
                        + " | ".join(o.replace("yaw@15 ", "y ").replace("pitch@15 ", "p ") for o in out)
                    )


def _learn_setup(args: argparse.Namespace, gain: np.ndarray) -> None:
    global GAIN
    setup(args)
    GAIN = gain


if __name__ == "__main__":
    main()
