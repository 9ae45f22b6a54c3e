"""The learned feedforward on disk: written atomically with a checksum, resumed only if it fits.

File format (JSON): ``{"format": 1, "config_fingerprint", "trials_learned", "shape", "mu", "sha256"}``
where ``sha256`` is over the canonical JSON of the other keys. Writes go to a temporary
file in the same directory, are fsynced, then renamed over the old one (and the directory
fsynced), so a crash or power cut leaves the old file or the new one, never half of either.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from trms_rt.config import Config
from trms_rt.newfile import temp_beside


def config_fingerprint(cfg: Config) -> str:
    """sha256 of what gives μ its meaning: inner loop, ILC, reference and trial settings (and homing, if on:
    it sets the state each trial starts from; off, it leaves the fingerprints of earlier files as they were;
    ``ilc.q_filter_steps`` likewise only when split)."""
    parts = {name: dataclasses.asdict(getattr(cfg, name)) for name in ("control", "ilc", "reference", "trial")}
    if cfg.ilc.q_filter_steps == "across":  # the filter as it was before the key: earlier files keep their fingerprints
        del parts["ilc"]["q_filter_steps"]
    if cfg.home.max_s > 0:
        parts["home"] = dataclasses.asdict(cfg.home)
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def save_feedforward(path: str | Path, mu: np.ndarray, fingerprint: str, trials_learned: int) -> None:
    """Write μ, (n_outer, 2) rad/s², learned from ``trials_learned`` trials, atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mu = np.asarray(mu, dtype=float)
    body = {
        "format": 1,
        "config_fingerprint": fingerprint,
        "trials_learned": int(trials_learned),
        "shape": list(mu.shape),
        "mu": [[float(a), float(b)] for a, b in mu],
    }
    body["sha256"] = _digest(body)
    tmp = temp_beside(path)
    with open(tmp, "w") as fh:
        json.dump(body, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


MAX_STATE_BYTES = 16 << 20  # a 30 s trial's μ is ~15 kB; far larger is not ours


class Resumed(NamedTuple):
    """What :func:`load_feedforward` found."""

    feedforward: np.ndarray | None  # (n_outer, 2) rad/s², or None: start afresh
    message: str  # one sentence for the operator
    trials_learned: int
    problem: str = ""  # why the file was not resumed, without what happens next ("" = resumed)


def _refuse(path: Path, why: str, move_aside: bool) -> Resumed:
    note = "learning starts afresh"
    if move_aside:
        stamp = time.strftime("%Y%m%dT%H%M%S")
        aside = path.with_name(f"{path.name}.rejected-{stamp}")
        k = 1
        while aside.exists():  # never over an earlier rejected file
            aside = path.with_name(f"{path.name}.rejected-{stamp}-{k}")
            k += 1
        try:
            os.replace(path, aside)
            note = f"moved aside to {aside.name}; learning starts afresh"
        except OSError as exc:
            note = f"could not move it aside ({exc.strerror}); learning starts afresh"
    return Resumed(None, f"saved feedforward {path} {why}: {note}", 0, why)


def _parse_body(raw: bytes, shape: tuple[int, int]) -> tuple[dict | None, str]:
    """The file's body if it has the form of a saved feedforward, else why not."""

    def no_constants(name: str) -> None:
        raise ValueError(f"{name} is not a number JSON allows")

    try:
        body = json.loads(raw.decode("utf-8"), parse_constant=no_constants)
    except UnicodeDecodeError:
        return None, "is not UTF-8 text"
    except RecursionError:
        return None, "is nested too deeply to be a feedforward"
    except ValueError as exc:
        return None, f"is unreadable ({str(exc)[:80]})"
    keys = {"format", "config_fingerprint", "trials_learned", "shape", "mu", "sha256"}
    if not isinstance(body, dict) or set(body) != keys:
        got = sorted(body)[:8] if isinstance(body, dict) else f"a JSON {type(body).__name__}"
        return None, f"is not a feedforward file (expected the keys {sorted(keys)}, found {got})"
    n = body["trials_learned"]
    if (
        body["format"] != 1
        or not isinstance(body["sha256"], str)
        or not isinstance(n, int)
        or isinstance(n, bool)
        or n < 0
    ):
        return None, "has a bad format, checksum or trials_learned field"
    mu = body["mu"]
    if not (
        isinstance(mu, list)
        and all(
            isinstance(r, list)
            and len(r) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
            for r in mu
        )
    ):
        return None, "has a mu that is not a list of [yaw, pitch] number pairs"
    if len(mu) != shape[0]:
        return None, f"has shape ({len(mu)}, 2), expected {tuple(shape)}"
    return body, ""


def load_feedforward(
    path: str | Path,
    fingerprint: str,
    shape: tuple[int, int],
    limit: tuple[float, float] | None = None,
    move_aside: bool = False,
) -> Resumed:
    """The saved μ if it is intact and made for this config, and a sentence saying what happened.

    Parameters
    ----------
    path : path
    fingerprint : str
        :func:`config_fingerprint` of the running config.
    shape : (n_outer, 2)
    limit : (2,) rad/s², optional
        ``ilc.feedforward_limit``: learned μ never exceeds it, so a file that does is refused.
    move_aside : bool
        Rename a refused file to ``<name>.rejected-<time>`` (the service: nothing is lost, and
        it never meets the same bad file at its next start).

    Returns
    -------
    Resumed
        ``feedforward`` None with the reason when there is no file or it is refused for any
        reason: unreadable, not a feedforward, checksum, another config, shape, bounds.
    """
    path = Path(path)
    if not path.exists():
        return Resumed(None, f"no saved feedforward at {path}: learning starts from the initial one", 0, "not found")
    if not path.is_file():
        why = "is not a regular file"
        return Resumed(None, f"saved feedforward {path} {why}: ignored, learning starts afresh", 0, why)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_STATE_BYTES + 1)
    except OSError as exc:
        why = f"cannot be read ({exc.strerror})"
        return Resumed(None, f"saved feedforward {path} {why}: learning starts afresh", 0, why)
    if len(raw) > MAX_STATE_BYTES:
        return _refuse(path, f"is larger than {MAX_STATE_BYTES >> 20} MiB", move_aside)
    body, why = _parse_body(raw, shape)
    if body is None:
        return _refuse(path, why, move_aside)
    digest = body.pop("sha256")
    if digest != _digest(body):
        return _refuse(path, "fails its checksum", move_aside)
    if body["config_fingerprint"] != fingerprint:
        return _refuse(path, "was learned with a different config (control/ilc/reference/trial changed)", move_aside)
    mu = np.asarray(body["mu"], dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(mu)):
        return _refuse(path, "holds non-finite values", move_aside)
    if limit is not None and np.any(np.abs(mu) > np.asarray(limit) * (1 + 1e-9)):
        peak = np.max(np.abs(mu), axis=0)
        return _refuse(
            path,
            f"exceeds ilc.feedforward_limit {list(limit)} (|μ| up to "
            f"{peak[0]:.3g}, {peak[1]:.3g} rad/s²), which learning never does",
            move_aside,
        )
    n = int(body["trials_learned"])
    return Resumed(mu, f"resumed the feedforward learned from {n} trial(s) from {path}", n)
