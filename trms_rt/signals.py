"""The records that cross layers each cycle: what the I/O node reports, and what a backend read returns.

They sit below the control law, the simulated rig and the backends, which all speak them; none of
those imports another for them.
"""

from __future__ import annotations

from typing import NamedTuple


class Measurement(NamedTuple):
    """What the I/O node reports: encoder angles (quantised) rad, tachometer speeds rad/s."""

    yaw: float
    pitch: float
    omega_tail: float
    omega_main: float


class Sample(NamedTuple):
    """What a backend read returns for one cycle."""

    measurement: Measurement  # the value the control law may use (held if the fresh one was invalid)
    fresh: bool  # False: no valid new measurement this cycle, the last valid one is repeated
    status: str  # "ok" or why the sample is not fresh (E2E status, timeout)
    received_ns: int = 0  # CLOCK_MONOTONIC when the measurement was complete (0: not measured)
    sampled_ns: int = 0  # CLOCK_MONOTONIC when the node sampled it (SYNC sent; 0: not measured)
