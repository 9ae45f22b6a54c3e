"""Fault injection for the emulated I/O node: which fault applies to which frame at which cycle."""

from __future__ import annotations

import numpy as np

from trms_rt.config import FaultConfig

FRAME_KINDS = {
    "angles": ("MEAS_ANGLES",),
    "rotor": ("MEAS_ROTOR",),
    "heartbeat": ("HB_IONODE",),
    "measurements": ("MEAS_ANGLES", "MEAS_ROTOR"),
}


def parse_fault(text: str) -> FaultConfig:
    """``KIND[:FRAME[:AT_CYCLE[:COUNT[:EVERY]]]]`` from the command line, e.g. ``drop:angles:200:3``."""
    from trms_rt.config import validate
    from trms_rt.errors import ConfigError

    parts = text.split(":")
    keys = ["kind", "frame", "at_cycle", "count", "every"]
    if len(parts) > len(keys):
        raise ConfigError(f"--fault {text[:60]!r}: {len(parts)} fields; the form is KIND:FRAME:AT:COUNT:EVERY")
    raw: dict = {}
    for k, v in zip(keys, parts):
        raw[k] = v if k in ("kind", "frame") or not (v.lstrip("-").isdigit() and len(v) < 19) else int(v)
    cfg, errors = validate({"emulator": {"faults": [raw]}})
    if errors:
        raise ConfigError(f"--fault {text[:60]!r}: " + "; ".join(errors) + "; form KIND:FRAME:AT:COUNT:EVERY")
    return cfg.emulator.faults[0]


# whole-node faults, judged once per SYNC
SYNC_LEVEL_KINDS = ("silence", "reboot", "deaf", "reject_next", "early_timeout", "no_boot_latch", "counter_lax")


class FaultInjector:
    """Decides, per cycle and frame, which configured faults are active."""

    def __init__(self, faults: tuple[FaultConfig, ...], seed: int = 0):
        self.faults = faults
        self.rng = np.random.default_rng(seed)
        self.injected: dict[str, int] = {}

    def active(self, cycle: int, frame: str) -> list[FaultConfig]:
        """Faults that hit ``frame`` (a DBC frame name) at SYNC cycle ``cycle``."""
        out = []
        for f in self.faults:
            if frame not in FRAME_KINDS[f.frame] and f.kind not in SYNC_LEVEL_KINDS:
                continue
            if f.probability > 0:
                hit = self.rng.random() < f.probability
            else:
                d = cycle - f.at_cycle
                hit = d >= 0 and ((d % f.every) < f.count if f.every else d < f.count)
            if hit:
                out.append(f)
                self.injected[f.kind] = self.injected.get(f.kind, 0) + 1
        return out
