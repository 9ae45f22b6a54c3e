"""What a trial's cycles are wired to: the backend, the log, the real-time loop and the supervisor.

:class:`TrialIo` is passed as one object through the trial, homing and the safe stop, instead of
four parameters each; :class:`CycleSink` is what the loop needs of a recorder (the MCAP
``Recorder``, the live view, a test's memory recorder all are one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from trms_rt.backends.base import IoBackend
from trms_rt.logs.recorder import LoggedCycle
from trms_rt.runtime.loop import FixedRateLoop
from trms_rt.runtime.stops import StopKind, StopRequest

# called once per cycle with (cycle, error [yaw, pitch] rad); -1 = idle cycle; a reason stops the trial safely
Supervisor = Callable[[int, tuple[float, float]], "StopRequest | None"]


class CycleSink(Protocol):
    """Where the loop records: one call per cycle (an enqueue, never I/O), and the run's other records."""

    def cycle(self, log_time_ns: int, values: LoggedCycle) -> None: ...

    def trial_summary(self, log_time_ns: int, summary: dict[str, Any]) -> None: ...

    def feedforward(self, log_time_ns: int, trial: int, period_s: float, mu: Any) -> None: ...

    def event(self, log_time_ns: int, name: str, **detail: Any) -> None: ...

    @property
    def failed(self) -> bool: ...

    @property
    def error(self) -> str | None: ...


@dataclass(frozen=True)
class TrialIo:
    """The backend a trial runs on and, optionally, its log, its pacing loop (real time) and its supervisor.

    Without ``loop`` the cycles run as fast as the backend answers (offline, lockstep); ``supervise``
    is called after each command is written and its request ends the trial as its kind says.
    """

    backend: IoBackend
    recorder: CycleSink | None = None
    loop: FixedRateLoop | None = None
    supervise: Supervisor | None = None

    def requested_stop(self, cycle: int, error_rad: tuple[float, float]) -> StopRequest | None:
        """The supervisor's request for this cycle, else the loop's (a signal, a deadline), else None."""
        req = self.supervise(cycle, error_rad) if self.supervise is not None else None
        if req is None and self.loop is not None and self.loop.stop_requested:
            req = StopRequest(StopKind.SAFE_STOP, self.loop.stop_requested)
        return req
