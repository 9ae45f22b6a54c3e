"""Reference trajectories: square (section IV), sine, smoothed steps, CSV; pure.

The *feasible* reference (docs/design.md §5) replaces every jump of the raw
reference by a quintic (minimum-jerk) transition and blends from the start
pose into the reference; learning tracks it while errors are still reported
against the raw reference.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from trms_rt.config import ReferenceConfig
from trms_rt.errors import ConfigError

JUMP_RAD_PER_SAMPLE = 0.05  # a change larger than this in one sample is a step, not a slope


def quintic(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1] (clipped outside)."""
    s = np.clip(s, 0.0, 1.0)
    return np.asarray(s**3 * (10.0 - 15.0 * s + 6.0 * s * s), dtype=float)


def ramped_step(s: np.ndarray, accel: float, decel: float) -> np.ndarray:
    """A step 0 → 1 over s ∈ [0, 1] whose speed rises over ``accel``, holds, and falls over ``decel``.

    The speed ramps are quintics, so the acceleration is continuous. At the same duration the
    peak speed is 1 / (1 − (accel + decel) / 2) of the mean, where the quintic's is 1.875: for an
    axis whose speed is what limits it (yaw: friction against the weak reverse tail), the same
    step asks for less speed. Requires accel, decel > 0 and accel + decel ≤ 1.
    """
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)

    def ramp_area(x: np.ndarray) -> np.ndarray:  # ∫ quintic from 0 to x
        return np.asarray(x**4 * (2.5 - 3.0 * x + x * x), dtype=float)

    total = 1.0 - 0.5 * (accel + decel)
    p = np.where(s < accel, accel * ramp_area(s / accel), 0.5 * accel + (s - accel))
    p = np.where(s > 1.0 - decel, total - decel * ramp_area((1.0 - s) / decel), p)
    return np.asarray(p / total, dtype=float)


def transition(s: np.ndarray, accel: float = 0.0, decel: float = 0.0) -> np.ndarray:
    """One axis' step shape on s ∈ [0, 1]: the quintic, or :func:`ramped_step` when both fractions are > 0."""
    return ramped_step(s, accel, decel) if accel > 0 and decel > 0 else quintic(s)


MAX_CSV_BYTES = 64 << 20


def _is_header(row: list[str]) -> bool:
    """A header row that names the columns in the order they are read: time, yaw, pitch."""
    names = [f.strip().lower() for f in row]
    return len(names) == 3 and names[0].startswith("t") and "yaw" in names[1] and "pitch" in names[2]


def load_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Read a reference CSV with columns t_s, yaw_rad, pitch_rad (header row allowed).

    Returns
    -------
    (t_s (m,), values_rad (m, 2))
    """
    rows: list[tuple[float, float, float]] = []
    try:
        if Path(path).exists() and not Path(path).is_file():
            raise ConfigError(f"reference.csv_file: {path!r} is not a regular file; give a CSV file")
        size = Path(path).stat().st_size
        if size > MAX_CSV_BYTES:
            raise ConfigError(
                f"reference.csv_file: {path!r} is {size >> 20} MiB; a reference is at most "
                f"{MAX_CSV_BYTES >> 20} MiB (a 1 h trial at 1 kHz is ~40 MiB)"
            )
        with Path(path).open(newline="", encoding="utf-8-sig") as fh:
            for n, row in enumerate(csv.reader(fh)):
                while row and not row[-1].strip():  # a trailing separator (spreadsheet exports)
                    row = row[:-1]
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    if len(row) != 3:
                        raise ValueError
                    rows.append((float(row[0]), float(row[1]), float(row[2])))
                except ValueError:
                    if n == 0 and _is_header(row):
                        continue
                    what = "the header" if n == 0 else f"line {n + 1}"
                    raise ConfigError(
                        f"reference.csv_file: {path!r}: {what} is {repr(row)[:60]}; "
                        "expected three numbers t_s,yaw_rad,pitch_rad (a header, if any, names them in that order)"
                    ) from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(
            f"reference.csv_file: {path!r} is not a CSV of numbers ({str(exc)[:80]}); "
            "expected lines t_s,yaw_rad,pitch_rad"
        ) from None
    except OSError as exc:
        raise ConfigError(
            f"reference.csv_file: {path!r} cannot be read ({exc.strerror}); give an existing CSV file"
        ) from None
    if len(rows) < 2:
        raise ConfigError(f"reference.csv_file: {path!r} has {len(rows)} sample(s); needs at least 2")
    data = np.array(rows)
    if np.any(np.diff(data[:, 0]) <= 0) or not np.all(np.isfinite(data)):
        raise ConfigError(f"reference.csv_file: {path!r} needs finite values and strictly increasing t_s")
    return data[:, 0], data[:, 1:]


def _square(c: ReferenceConfig, t: np.ndarray) -> np.ndarray:
    high = np.mod(t, c.period_s) < c.duty * c.period_s
    sign = np.where(high, 1.0, -1.0)[:, None]
    return np.asarray(np.asarray(c.offset_rad) + sign * np.asarray(c.amplitude_rad), dtype=float)


def smooth_jumps(
    t_s: np.ndarray,
    r_rad: np.ndarray,
    transition_s: tuple[float, float],
    accel: tuple[float, float] = (0.0, 0.0),
    decel: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """Replace each jump of ``r_rad`` (n, 2) by a :func:`transition` of ``transition_s`` per axis, from the jump."""
    out = r_rad.copy()
    for a in range(2):
        T = transition_s[a]
        if T <= 0:
            continue
        jumps = np.flatnonzero(np.abs(np.diff(r_rad[:, a])) > JUMP_RAD_PER_SAMPLE) + 1
        for j in jumps:
            lo, hi = r_rad[j - 1, a], r_rad[j, a]
            win = (t_s >= t_s[j]) & (t_s <= t_s[j] + T)
            out[win, a] = lo + (hi - lo) * transition((t_s[win] - t_s[j]) / T, accel[a], decel[a])
    return out


def raw_reference(c: ReferenceConfig, t_s: np.ndarray) -> np.ndarray:
    """The configured reference at times ``t_s`` (n,), rad, shape (n, 2)."""
    t_s = np.asarray(t_s, dtype=float)
    if c.kind == "square":
        return _square(c, t_s)
    if c.kind == "smoothed_square":
        return smooth_jumps(
            t_s, _square(c, t_s), c.transition_s, c.transition_accel_fraction, c.transition_decel_fraction
        )
    if c.kind == "sine":
        phase = np.sin(2 * np.pi * t_s / c.period_s)[:, None]
        return np.asarray(np.asarray(c.offset_rad) + phase * np.asarray(c.amplitude_rad), dtype=float)
    tc, vc = load_csv(c.csv_file)
    step_s = float(t_s[1] - t_s[0]) if len(t_s) > 1 else 0.0
    if len(t_s) and (t_s[0] < tc[0] - 1e-9 or t_s[-1] > tc[-1] + step_s + 1e-9):
        raise ConfigError(
            f"reference.csv_file: {c.csv_file!r} covers t_s {tc[0]:g} to {tc[-1]:g} s and the trial runs "
            f"{t_s[0]:g} to {t_s[-1]:g} s; add rows that cover it (the reference is not held past its ends) "
            "or shorten trial.duration_s"
        )
    return np.column_stack([np.interp(t_s, tc, vc[:, a]) for a in range(2)])


def learning_reference(
    c: ReferenceConfig, t_s: np.ndarray, raw_rad: np.ndarray, start_rad: tuple[float, float]
) -> np.ndarray:
    """What the ILC learns to track: the raw reference, or its feasible version (``learn_on``)."""
    if c.learn_on == "raw":
        return raw_rad
    r = smooth_jumps(t_s, raw_rad, c.transition_s, c.transition_accel_fraction, c.transition_decel_fraction)
    if c.start_transition_s > 0:
        blend = 1.0 - quintic(np.asarray(t_s) / c.start_transition_s)
        r = r + (np.asarray(start_rad) - r[0])[None, :] * blend[:, None]
    return r
