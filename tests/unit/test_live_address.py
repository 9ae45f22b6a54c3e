"""The live view's address parsing and config parameters (no server needed)."""

from __future__ import annotations

import pytest

from trms_rt.config import Config
from trms_rt.logs.live import config_parameters, parse_address


@pytest.mark.parametrize(
    "text, want",
    [
        ("8765", ("127.0.0.1", 8765)),
        ("127.0.0.1:0", ("127.0.0.1", 0)),
        ("localhost:9000", ("localhost", 9000)),
        ("[::1]:8765", ("::1", 8765)),
        (":8765", ("127.0.0.1", 8765)),
    ],
)
def test_addresses(text, want):
    assert parse_address(text) == want


@pytest.mark.parametrize("text", ["", "host:", "host:port", "1:99999", "-1", "x" * 400 + ":1", "1.2.3.4:65536"])
def test_bad_addresses_name_the_form(text):
    with pytest.raises(ValueError, match=r"\[HOST:\]PORT"):
        parse_address(text)


def test_config_parameters_are_flat_plain_values():
    p = config_parameters(Config())
    assert p["control.sample_time_s"] == 0.01 and p["ilc.law"] == "norm_optimal"
    assert p["control.gamma1"] == list(Config().control.gamma1) and p["loop.lock_memory"] is True
    assert all(isinstance(v, (bool, int, float, str, list)) for v in p.values())
