"""The service's states and how a trial ends early: the vocabulary session, trials and ``ctl status`` share; pure."""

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


class SessionState(enum.StrEnum):
    """What the service is doing (``ctl status`` ``state``; a string in JSON)."""

    STARTING = "starting"
    IDLE = "idle"  # disarmed, bus alive, waiting for `ctl trials N`
    TRIAL = "trial"
    PAUSE = "pause"  # between the trials of a batch (0 V, the learning update)
    FAULT = "fault"  # disarmed, trials refused until `ctl rearm`
    STOPPING = "stopping"
