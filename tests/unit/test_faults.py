"""Fault specification for the emulator."""

import pytest

from trms_rt.emulator.faults import FaultInjector, parse_fault
from trms_rt.errors import ConfigError


def test_parse_fault():
    f = parse_fault("drop:angles:200:3")
    assert (f.kind, f.frame, f.at_cycle, f.count) == ("drop", "angles", 200, 3)


def test_bad_fault_names_the_fix():
    with pytest.raises(ConfigError, match="kind.*form KIND:FRAME"):
        parse_fault("explode:angles:1")


def test_burst_and_repeat():
    inj = FaultInjector((parse_fault("drop:angles:10:2:100"),))
    hits = [c for c in range(0, 250) if inj.active(c, "MEAS_ANGLES")]
    assert hits == [10, 11, 110, 111, 210, 211]
    assert not inj.active(10, "MEAS_ROTOR")
