"""Which limit binds on the yaw step at 15 s (issue 2): measured on the last of N trials.

Prints the tail's torque range, how the yaw move is driven (tail impulse vs the main rotor's
reaction impulse, reverse-voltage saturation), and during the hold at −0.4 rad the yaw error
against the 2 % band next to the main rotor's reaction torque and the Coulomb friction band.

    python studies/yaw_limits.py [-c config/trms.yaml] [--trials 10]
"""

from __future__ import annotations

import argparse
import math

import _tree  # noqa: F401  (this checkout's trms_rt first)
import numpy as np

from trms_rt.config import load_config
from trms_rt.control.model import derive_parameters, steady_speed_rad_s, thrust_N
from trms_rt.runtime.trials import iterate_trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-c", "--config", default="config/trms.yaml")
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    cfg = load_config(args.config)
    p = derive_parameters(cfg.plant)
    records = []
    for _ in iterate_trials(cfg, args.trials, on_record=lambda k, rec: records.append(rec)):
        pass
    rec = records[-1]
    n = len(rec.command)
    t, yaw, pitch = rec.t_s[:n], rec.angles_rad[:n, 0], rec.angles_rad[:n, 1]
    w_tail, w_main = rec.rotor_speed_rad_s[:, 0], rec.rotor_speed_rad_s[:, 1]
    tr = p.tail
    tail_torque = np.array(
        [p.l_t * thrust_N(w, tr.thrust_pos, tr.thrust_neg) * math.cos(q) for w, q in zip(w_tail, pitch)]
    )
    # the tachometer noise (1 rad/s at 100 Hz) would dominate a raw difference: 0.15 s average first
    w_main_smooth = np.convolve(w_main, np.ones(15) / 15, mode="same")
    reaction = p.k_m * np.gradient(w_main_smooth, t) * np.cos(pitch)
    w_max = steady_speed_rad_s(tr, cfg.control.actuator.voltage_limit_V)
    fwd = p.l_t * thrust_N(w_max, tr.thrust_pos, tr.thrust_neg)
    rev = p.l_t * thrust_N(-w_max, tr.thrust_pos, tr.thrust_neg)
    move, hold = (t >= 15) & (t < 19), (t >= 22) & (t < 30)
    v_lim = cfg.control.actuator.voltage_limit_V
    band = cfg.trial.settle_band * 0.8
    print(f"trial {len(records)} of {args.config}")
    print(
        f"tail torque at ±{v_lim:g} V: {fwd:+.4f} / {rev:+.4f} N·m ({fwd / -rev:.1f}× weaker in reverse); "
        f"yaw viscous friction {p.fric_yaw_visc:g} N·m·s/rad uses all of the reverse torque at "
        f"{-rev / p.fric_yaw_visc:.2f} rad/s"
    )
    rate = np.gradient(yaw, t)
    print(
        f"move 15-19 s: tail at −{v_lim:g} V in {100 * np.mean(rec.command[move, 0] <= -v_lim + 0.01):.0f} % of samples; "
        f"yaw impulse from the tail {np.trapezoid(tail_torque[move], t[move]):+.4f} N·m·s, from the main rotor's "
        f"reaction {np.trapezoid(reaction[move], t[move]):+.4f} N·m·s; friction at the peak yaw rate "
        f"{np.max(np.abs(rate[move])) * p.fric_yaw_visc:.4f} N·m"
    )
    err = yaw[hold] + 0.4
    print(
        f"hold 22-30 s: yaw error rms {np.sqrt(np.mean(err**2)):.4f} max {np.max(np.abs(err)):.4f} rad "
        f"(2 % band ±{band:.3f}); main-rotor reaction rms {np.sqrt(np.mean(reaction[hold] ** 2)):.4f} N·m; "
        f"tail torque {np.mean(tail_torque[hold]):+.5f} ± {np.std(tail_torque[hold]):.5f} N·m; Coulomb band "
        f"±{p.fric_yaw_coul:.4f} N·m; main speed std {np.std(w_main[hold]):.1f} rad/s; pitch error rms "
        f"{np.sqrt(np.mean((pitch[hold] + 0.4) ** 2)):.4f} rad"
    )


if __name__ == "__main__":
    main()
