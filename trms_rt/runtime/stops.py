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


def measurement_stop(
    fresh: bool,
    status: str,
    missing: int,
    hold: int,
    node_fault: str | None,
    yaw_rad: float,
    pitch_rad: float,
    limits_rad: tuple[float, float],
) -> tuple[int, StopKind | None, str]:
    """What a cycle's measurement says about going on, for a trial's cycles and homing's alike.

    Parameters
    ----------
    fresh, status : bool, str
        The sample was valid this cycle; else why not (``out_of_range``, ``stale``...).
    missing : int
        Cycles in a row without a valid measurement before this one.
    hold : int
        ``bus.measurement_hold_cycles``: how many such cycles are held before a fault.
    node_fault : str or None
        The backend's fault, if any.
    limits_rad : (float, float)
        Soft limits on |yaw| and |pitch|, rad.

    Returns
    -------
    (missing, kind, why)
        The new count of missing cycles, and ``None, ""`` to go on, or the stop's kind and what
        happened (the caller says when).
    """
    missing = 0 if fresh else missing + 1
    if not fresh and status == "out_of_range":
        return missing, StopKind.FAULT, "measurement rejected (out of range or NaN); never used"
    if missing > hold:
        return (
            missing,
            StopKind.FAULT,
            f"{missing} cycles in a row without a valid measurement (last: {status}; bus.measurement_hold_cycles {hold})",
        )
    if node_fault:
        return missing, StopKind.FAULT, node_fault
    if not (abs(yaw_rad) <= limits_rad[0] and abs(pitch_rad) <= limits_rad[1]):  # NaN-safe
        return (
            missing,
            StopKind.LIMIT,
            f"yaw {yaw_rad:.3g} rad, pitch {pitch_rad:.3g} rad (limits ±{limits_rad[0]:g}, ±{limits_rad[1]:g})",
        )
    return missing, None, ""


def stop_message(kind: StopKind, when: str, why: str) -> str:
    """``"fault at t=1.20 s: …"`` / ``"soft limit while homing: …"``: a measurement stop, said once."""
    return f"{'soft limit' if kind is StopKind.LIMIT else 'fault'} {when}: {why}"
