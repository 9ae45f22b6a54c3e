"""``sim`` backend: the plant model in-process (what ``trms-rt simulate`` uses)."""

from __future__ import annotations

import time

from trms_rt.backends.base import IoBackend
from trms_rt.config import Config
from trms_rt.signals import Sample
from trms_rt.sim.rig import SimulatedRig


class SimBackend(IoBackend):
    """The :class:`~trms_rt.sim.rig.SimulatedRig` stepped once per cycle (the emulated node steps the same rig)."""

    def __init__(self, cfg: Config, seed: int | None = None):
        self.cfg = cfg
        self.rig = SimulatedRig(cfg, seed)

    @property
    def state(self):
        """The rig's plant state (tests, benches)."""
        return self.rig.state

    def begin_trial(self, pose_rad: tuple[float, float] | None, trial: int) -> None:
        self.rig.reset(pose_rad)

    def read(self, cycle: int) -> Sample:
        m = self.rig.step()
        now = time.monotonic_ns()
        return Sample(m, True, "ok", now, now)

    def write(self, cycle: int, command: tuple[float, float]) -> None:
        self.rig.apply(command)

    def close(self) -> None:
        self.rig.close()
