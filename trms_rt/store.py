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
from pathlib import Path

import numpy as np

from trms_rt.config import Config

FILENAME = "feedforward.json"


def config_fingerprint(cfg: Config) -> str:
    """sha256 of what gives μ its meaning: inner loop, ILC, reference and trial settings."""
    parts = {name: dataclasses.asdict(getattr(cfg, name)) for name in ("control", "ilc", "reference", "trial")}
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def save_feedforward(path: str | Path, mu: np.ndarray, fingerprint: str, trials_learned: int) -> None:
    """Write μ, (n_outer, 2) rad/s², learned from ``trials_learned`` trials, atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mu = np.asarray(mu, dtype=float)
    body = {"format": 1, "config_fingerprint": fingerprint, "trials_learned": int(trials_learned), "shape": list(mu.shape),
            "mu": [[float(a), float(b)] for a, b in mu]}
    body["sha256"] = _digest(body)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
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


def load_feedforward(path: str | Path, fingerprint: str, shape: tuple[int, int]
                     ) -> tuple[np.ndarray | None, str, int]:
    """The saved μ if it is intact and made for this config, and a sentence saying what happened.

    Returns
    -------
    (mu or None, message, trials_learned)
        ``None`` with the reason (and 0) when there is no file, it is corrupt, or the config differs.
    """
    path = Path(path)
    if not path.is_file():
        return None, f"no saved feedforward at {path}: learning starts from the initial one", 0
    try:
        body = json.loads(path.read_text())
        digest = body.pop("sha256")
    except (OSError, ValueError, KeyError, AttributeError) as exc:
        return None, f"saved feedforward {path} is unreadable ({exc}): ignored, learning starts afresh", 0
    if digest != _digest(body):
        return None, f"saved feedforward {path} fails its checksum: ignored, learning starts afresh", 0
    if body.get("config_fingerprint") != fingerprint:
        return None, (f"saved feedforward {path} was learned with a different config (control/ilc/reference/trial "
                      "changed): ignored, learning starts afresh"), 0
    mu = np.asarray(body["mu"], dtype=float)
    if mu.shape != tuple(shape) or not np.all(np.isfinite(mu)):
        return None, f"saved feedforward {path} has shape {mu.shape}, expected {tuple(shape)}: ignored", 0
    n = int(body["trials_learned"])
    return mu, f"resumed the feedforward learned from {n} trial(s) from {path}", n
