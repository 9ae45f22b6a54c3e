"""Shared fixtures: the shipped config, derived parameters, and config builders."""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis.configuration import set_hypothesis_home_dir

from trms_rt.config import Config, PlantConfig, load_config, validate
from trms_rt.control.model import TrmsParameters, derive_parameters

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "config" / "trms.yaml"


def _cache_home() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "trms-rt"


# Hypothesis keeps its examples and its caches outside the checkout (its default is ./.hypothesis)
set_hypothesis_home_dir(str(_cache_home() / "hypothesis"))


@pytest.fixture(scope="session")
def shipped_config_path() -> Path:
    return SHIPPED


@pytest.fixture(scope="session")
def shipped_config() -> Config:
    return load_config(SHIPPED)


@pytest.fixture(scope="session")
def params() -> TrmsParameters:
    return derive_parameters(PlantConfig())


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _deep_merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


@pytest.fixture
def make_config() -> Callable[..., Config]:
    """Build a validated Config from the shipped file with nested overrides."""
    base = yaml.safe_load(SHIPPED.read_text())

    def build(overrides: dict[str, Any] | None = None) -> Config:
        cfg, errors = validate(_deep_merge(base, overrides or {}))
        assert not errors, errors
        return cfg

    return build


@pytest.fixture
def config_file(tmp_path) -> Callable[..., Path]:
    """Write the shipped file with nested overrides to ``tmp_path`` (its DBC by absolute path); returns the path."""
    base = yaml.safe_load(SHIPPED.read_text())
    base["bus"]["dbc_file"] = str(SHIPPED.parent / base["bus"]["dbc_file"])

    def build(overrides: dict[str, Any] | None = None, name: str = "cfg.yaml") -> Path:
        p = tmp_path / name
        p.write_text(yaml.safe_dump(_deep_merge(base, overrides or {})))
        return p

    return build


def pytest_collection_modifyitems(config, items):
    """Every test under tests/hil is marked ``hil`` (and ``slow``): ``-m 'not hil'`` runs the rest."""
    for item in items:
        if "/tests/hil/" in str(item.path):
            item.add_marker(pytest.mark.hil)
            item.add_marker(pytest.mark.slow)


class MemoryRecorder:
    """A Recorder stand-in for offline trials: cycles as (t_ns, LoggedCycle), events as (name, detail)."""

    def __init__(self) -> None:
        self.cycles: list = []
        self.events: list[tuple[str, dict]] = []
        self.failed, self.error = False, None

    def cycle(self, t_ns, c) -> None:
        self.cycles.append((t_ns, c))

    def event(self, t_ns, name, **detail) -> None:
        self.events.append((name, detail))

    def trial_summary(self, *a) -> None:
        pass

    def feedforward(self, *a) -> None:
        pass


@pytest.fixture
def memory_recorder() -> type[MemoryRecorder]:
    """The class of :class:`MemoryRecorder`; call it for a fresh one per run."""
    return MemoryRecorder
