"""The identification experiment's reference: held poses reached by ramps; pure.

The controller holds each pose in closed loop (its supervision, limits and logging as in any
trial), so the rig is excited safely: the rotors change speed at every move, the main rotor holds
the beam at several pitch angles (thrust against gravity), and every yaw move uses both rotors'
reactions. :func:`trms_rt.offline.identify.fit_rig` fits on the log of such a run.
"""

from __future__ import annotations

import numpy as np


def excitation_reference(
    duration_s: float,
    start_rad: tuple[float, float],
    amplitude_rad: tuple[float, float],
    hold_s: float = 5.0,
    ramp_s: float = 2.5,
    settle_s: float = 6.0,
    seed: int = 0,
) -> np.ndarray:
    """Rows (t_s, yaw_rad, pitch_rad) of a pose sequence: ramp ``ramp_s``, hold ``hold_s``, repeat.

    The start pose is held for ``settle_s`` first (the rotors spin up from rest). Poses are drawn
    uniformly within ±``amplitude_rad`` [yaw, pitch] (seeded), each axis moving at least a third
    of its amplitude from the last pose so every move excites; the last pose is held to
    ``duration_s``.
    """
    rng = np.random.default_rng(seed)
    t = min(settle_s, duration_s)
    rows = [(0.0, float(start_rad[0]), float(start_rad[1])), (t, float(start_rad[0]), float(start_rad[1]))]
    pose = np.asarray(start_rad, dtype=float)
    amp = np.asarray(amplitude_rad, dtype=float)
    while t + ramp_s < duration_s:
        nxt = rng.uniform(-amp, amp)
        for a in range(2):
            if amp[a] > 0 and abs(nxt[a] - pose[a]) < amp[a] / 3:
                nxt[a] = -np.sign(pose[a] or 1.0) * amp[a] * rng.uniform(0.5, 1.0)
        t += ramp_s
        rows.append((t, float(nxt[0]), float(nxt[1])))
        hold_end = min(duration_s, t + hold_s)
        rows.append((hold_end, float(nxt[0]), float(nxt[1])))
        t, pose = hold_end, nxt
    if rows[-1][0] < duration_s:
        rows.append((duration_s, rows[-1][1], rows[-1][2]))
    return np.asarray(rows, dtype=float)
