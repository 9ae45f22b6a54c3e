"""The simulated rig: plant, actuation delay and sensor noise, one trial at a time.

What the in-process ``sim`` backend and the emulated I/O node (:mod:`trms_rt.emulator`) share, so
an offline run and a lockstep HIL run see the same plant, the same noise sequence and the same
delay. The integration itself is the pure :func:`trms_rt.plant.advance`; this class only holds
the state between calls (no I/O, no clock: real time is passed in).
"""

from __future__ import annotations

import numpy as np

from trms_rt.config import Config
from trms_rt.model import derive_parameters
from trms_rt.plant import Measurement, PlantState, advance, angle_resolution_rad, measure, rest_state

Command = tuple[float, float]  # [tail, main] V (torques N·m for an ideal-torque plant)


class SimulatedRig:
    """The TRMS at ``plant.integration_rate_hz`` under a zero-order hold, with quantised, noisy sensors.

    The noise of a trial is drawn at :meth:`reset` from one generator seeded with ``plant.seed``
    (or ``seed``); before the first reset the sensors are noise-free.
    """

    def __init__(self, cfg: Config, seed: int | None = None) -> None:
        self.params = derive_parameters(cfg.plant)  # the "true" rig: robustness scales included
        ts = cfg.control.sample_time_s
        self.dt_s = 1.0 / cfg.plant.integration_rate_hz
        self.substeps = round(cfg.plant.integration_rate_hz * ts)
        self.delay_substeps = round(cfg.plant.sensing.actuation_delay_s * cfg.plant.integration_rate_hz)
        self.resolution_rad = angle_resolution_rad(cfg.plant)
        self.ideal = cfg.plant.actuator == "ideal_torque"
        self.rng = np.random.default_rng(cfg.plant.seed if seed is None else seed)
        s = cfg.plant.sensing
        self.sigma = np.array([s.angle_noise_rad, s.angle_noise_rad, s.tacho_noise_rad_s, s.tacho_noise_rad_s])
        self.n_samples = round(cfg.trial.duration_s / ts) + 1
        self.state: PlantState = rest_state(*cfg.trial.initial_angles_rad)
        self.noise: list[list[float]] = []
        self.k = 0  # samples taken in this trial
        self.prev: Command = (0.0, 0.0)
        self.cmd: Command = (0.0, 0.0)
        self.wall_s: float | None = None  # real time: how far the integration has come, s

    def reset(self, pose_rad: tuple[float, float] | None, wall_s: float | None = None) -> None:
        """Start a trial at rest at ``pose_rad`` (None: go on from the current state); draws its noise."""
        self.state = rest_state(*pose_rad) if pose_rad is not None else self.state._replace(t=0.0)
        self.noise = (self.rng.standard_normal((self.n_samples, 4)) * self.sigma).tolist()
        self.k = 0
        self.prev = self.cmd = (0.0, 0.0)
        self.wall_s = wall_s

    def step(self) -> Measurement:
        """Lockstep: one control period under the held command (none before a trial's first sample), then sample."""
        if self.k > 0:
            self.state = advance(self.params, self.state, self.prev, self.cmd, self.dt_s, self.substeps,
                                 self.delay_substeps, self.ideal)
            self.prev = self.cmd
        return self.sample()

    def run_until(self, wall_s: float) -> None:
        """Real time: integrate up to ``wall_s`` under the held command (whole substeps)."""
        if self.wall_s is None:
            self.wall_s = wall_s
            return
        n = int((wall_s - self.wall_s) / self.dt_s)
        if n > 0:
            self.state = advance(self.params, self.state, self.cmd, self.cmd, self.dt_s, n, 0, self.ideal)
            self.wall_s += n * self.dt_s

    def sample(self) -> Measurement:
        """The sensors now (the trial's next noise sample)."""
        noise = self.noise[min(self.k, len(self.noise) - 1)] if self.noise else (0.0, 0.0, 0.0, 0.0)
        self.k += 1
        return measure(self.state, self.resolution_rad, noise)

    def apply(self, command: Command) -> None:
        """Hold ``command`` from now on (the previous one still acts for the actuation delay)."""
        self.cmd = command

    def zero(self) -> None:
        """Outputs to 0 V at once, the delayed command included (a node's timeout or e-stop)."""
        self.prev = self.cmd = (0.0, 0.0)
