"""trms-rt: model-free feedback linearisation and iterative learning control for the TRMS.

The public Python API, for notebooks and scripts (everything else is internal and may move)::

    import trms_rt

    cfg = trms_rt.load_config(["config/trms.yaml", "rig.yaml"])  # layers: later files win
    results = trms_rt.run_trials(cfg, 10, seed=1)                # offline, on the simulated rig
    print([r.as_dict()["rms_rad"] for r in results])  # {yaw, pitch} RMS error per trial, rad
    log = trms_rt.read_log("run.mcap")                           # cycles, summaries, events, problems

The names load on first use, so ``import trms_rt`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from trms_rt._version import __version__

# public name -> (module, attribute)
_API = {
    "load_config": ("trms_rt.config", "load_config"),
    "Config": ("trms_rt.config", "Config"),
    "run_trials": ("trms_rt.api", "run_trials"),
    "read_log": ("trms_rt.logs.logread", "read_log"),
    "iter_log": ("trms_rt.logs.logread", "iter_log"),
    "log_frames": ("trms_rt.offline.export", "log_frames"),
    "TrmsError": ("trms_rt.errors", "TrmsError"),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module 'trms_rt' has no attribute {name!r}")
    module, attribute = _API[name]
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
