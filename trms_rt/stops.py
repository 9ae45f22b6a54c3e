"""How a trial ends early: the stop kinds and the request that crosses session → trials; pure."""

from __future__ import annotations

import enum
from typing import NamedTuple


class StopKind(enum.StrEnum):
    """Why a trial ended before its time (``TrialRecord.stop``; a string in JSON and logs)."""

    LIMIT = "limit"  # soft angle limit or running-error bound: safe stop
    FAULT = "fault"  # bus, node or NaN: 0 V at once, disarmed until re-armed
    E_STOP = "e_stop"  # operator e-stop: 0 V at once
    SAFE_STOP = "safe_stop"  # ctl stop, a signal, the overrun policy, a log failure: ramp to 0 V

    @property
    def immediate(self) -> bool:
        """Outputs go to 0 V at once instead of ramping."""
        return self in (StopKind.FAULT, StopKind.E_STOP)

    @property
    def ends_run(self) -> bool:
        """No further trial of the batch runs (a limit stop only ends its own trial)."""
        return self is not StopKind.LIMIT


class StopRequest(NamedTuple):
    """A request to end the running trial, from the supervisor or the loop's overrun policy."""

    kind: StopKind
    reason: str  # for people: what asked, e.g. "stop requested (trms-rt ctl stop)"
