"""Backend registry and the sim backend."""

import pytest

from trms_rt.backends import BACKENDS, backend_class
from trms_rt.backends.sim import SimBackend
from trms_rt.config import Config
from trms_rt.errors import ConfigError


def test_unknown_backend_lists_valid_ones():
    with pytest.raises(ConfigError, match="valid backends: can, sim"):
        backend_class("dspace")


def test_registry_imports_lazily():
    assert backend_class("sim") is SimBackend
    assert set(BACKENDS) == {"sim", "can"}


def test_sim_backend_zero_order_hold():
    b = SimBackend(Config())
    b.begin_trial((0.0, 0.0), 1)
    m0 = b.read(0).measurement
    for i in range(100):
        b.write(i, (0.0, 2.0))
        s = b.read(i + 1)
    assert s.fresh and s.status == "ok"
    assert s.measurement.omega_main > 100 > m0.omega_main  # the main rotor spun up under 2 V


def test_sim_backend_noise_is_reproducible():
    a, b = SimBackend(Config(), seed=5), SimBackend(Config(), seed=5)
    for be in (a, b):
        be.begin_trial((0.1, 0.1), 1)
    assert [a.read(i).measurement for i in range(3)] == [b.read(i).measurement for i in range(3)]
