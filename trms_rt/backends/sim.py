"""``sim`` backend: the plant model in-process (what ``trms-rt simulate`` uses)."""

from __future__ import annotations

import time

import numpy as np

from trms_rt.backends.base import IoBackend, Sample
from trms_rt.config import Config
from trms_rt.model import derive_parameters
from trms_rt.plant import PlantState, advance, angle_resolution_rad, measure, rest_state


class SimBackend(IoBackend):
    """Plant integrated at ``plant.integration_rate_hz`` under a zero-order hold, with sensor noise.

    The noise for a trial is drawn at ``begin_trial`` from one generator seeded with
    ``plant.seed`` (or ``seed``), so the HIL emulator reproduces it exactly.
    """

    def __init__(self, cfg: Config, seed: int | None = None):
        self.cfg = cfg
        self.params = derive_parameters(cfg.plant)
        ts = cfg.control.sample_time_s
        self.dt = 1.0 / cfg.plant.integration_rate_hz
        self.substeps = round(cfg.plant.integration_rate_hz * ts)
        self.delay = round(cfg.plant.sensing.actuation_delay_s * cfg.plant.integration_rate_hz)
        self.resolution = angle_resolution_rad(cfg.plant)
        self.ideal = cfg.plant.actuator == "ideal_torque"
        self.rng = np.random.default_rng(cfg.plant.seed if seed is None else seed)
        sens = cfg.plant.sensing
        self.sigma = np.array([sens.angle_noise_rad, sens.angle_noise_rad, sens.tacho_noise_rad_s, sens.tacho_noise_rad_s])
        self.n_samples = round(cfg.trial.duration_s / ts) + 1
        self.state: PlantState = rest_state(*cfg.trial.initial_angles_rad)
        self.noise: list = []
        self.k = 0
        self.prev = (0.0, 0.0)
        self.cmd = (0.0, 0.0)

    def begin_trial(self, pose_rad: tuple[float, float] | None, trial: int) -> None:
        if pose_rad is not None:
            self.state = rest_state(*pose_rad)
        else:
            self.state = self.state._replace(t=0.0)
        self.noise = (self.rng.standard_normal((self.n_samples, 4)) * self.sigma).tolist()
        self.k = 0
        self.prev = self.cmd = (0.0, 0.0)

    def read(self, cycle: int) -> Sample:
        if self.k > 0:
            self.state = advance(self.params, self.state, self.prev, self.cmd, self.dt, self.substeps, self.delay,
                                 self.ideal)
            self.prev = self.cmd
        # before the first trial (a real-time run's warm-up) there is no trial noise drawn yet, and
        # drawing some here would shift the seeded noise the HIL emulator reproduces
        noise = self.noise[min(self.k, len(self.noise) - 1)] if self.noise else (0.0, 0.0, 0.0, 0.0)
        m = measure(self.state, self.resolution, noise)
        self.k += 1
        now = time.monotonic_ns()
        return Sample(m, True, "ok", now, now)

    def write(self, cycle: int, command: tuple[float, float]) -> None:
        self.cmd = command
