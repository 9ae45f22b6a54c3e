"""I/O backends: where measurements come from and commands go (python-can style registry).

Names map to ``module:Class`` and are imported lazily, so ``sim`` never imports python-can.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from trms_rt.errors import ConfigError

BACKENDS = {"sim": ("trms_rt.backends.sim", "SimBackend"), "can": ("trms_rt.backends.emulated", "can_node_backend")}


def backend_class(name: str) -> Callable[..., Any]:
    """The backend class (or factory) registered as ``name``: called with the config, it gives the backend.

    Raises
    ------
    ConfigError
        Unknown name; the message lists the valid ones.
    """
    try:
        module, cls = BACKENDS[name]
    except KeyError:
        raise ConfigError(f"backend {name!r} is unknown; valid backends: {', '.join(sorted(BACKENDS))}") from None
    return getattr(importlib.import_module(module), cls)
