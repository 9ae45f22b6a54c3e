"""The backend interface: one ``read() → update() → write()`` per control cycle."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter

from trms_rt.signals import Sample


class IoBackend(ABC):
    """A source of measurements and a sink of motor commands."""

    @abstractmethod
    def begin_trial(self, pose_rad: tuple[float, float] | None, trial: int) -> None:
        """Prepare a trial that starts at rest at ``pose_rad`` (an emulated rig is reset; a real one is not);
        None: the trial continues from the rig's current state (``trial.start: continue``)."""

    @abstractmethod
    def read(self, cycle: int) -> Sample:
        """Start control cycle ``cycle`` and return its measurement."""

    @abstractmethod
    def write(self, cycle: int, command: tuple[float, float]) -> None:
        """Apply ``command`` ([tail, main] V, or torques for an ideal-torque plant) for this cycle."""

    def idle(self, cycle: int) -> None:
        """Hold the outputs at 0 between trials (a bus node is told it is disarmed, so it does not time out)."""
        self.write(cycle, (0.0, 0.0))

    @property
    def fault(self) -> str | None:
        """Why the I/O side is no longer trustworthy (node rebooted, heartbeat lost), or None.

        A fault stays until :meth:`clear_fault` (an explicit re-arm by the operator).
        """
        return None

    def clear_fault(self) -> None:
        """Explicit re-arm after a fault."""

    @property
    def stats(self) -> Counter[str]:
        """Counts of what the I/O side saw (frame classifications, send failures); none without a bus."""
        return Counter()

    def problems(self) -> dict[str, int]:
        """The :attr:`stats` that are not a normal frame (``…:ok``, ``…:initial``), for a summary line."""
        return {k: v for k, v in self.stats.items() if not k.endswith((":ok", ":initial"))}

    @property
    def e2e_states(self) -> dict[str, str]:
        """E2E window state per received frame kind (``ctl status``, ``bus_stats``); none without a bus."""
        return {}

    @property
    def measurements_valid(self) -> bool:
        """Whether the measurement path is trustworthy enough to arm (a bus: every frame kind's E2E window valid)."""
        return True

    @property
    def realtime(self) -> bool:
        """True if the plant runs on the wall clock (the loop must pace the cycles)."""
        return False

    def close(self) -> None:
        """Release the backend (zero outputs first where it drives hardware)."""

    def __enter__(self) -> IoBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
