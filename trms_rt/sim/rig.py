"""The simulated rig: plant, actuation delay and sensor noise, one trial at a time.

What the in-process ``sim`` backend and the emulated I/O node (:mod:`trms_rt.emulator`) share, so
an offline run and a lockstep HIL run see the same plant, the same noise sequence and the same
delay. The integration itself is the pure :func:`trms_rt.sim.plant.advance`; this class only holds
the state between calls (no I/O, no clock: real time is passed in).
"""

from __future__ import annotations

import collections
import math
import weakref
from typing import TYPE_CHECKING

import numpy as np

from trms_rt.config import Config
from trms_rt.control.model import derive_parameters
from trms_rt.errors import PlantDiverged
from trms_rt.signals import Measurement
from trms_rt.sim.plant import PlantState, advance, angle_resolution_rad, measure, rest_state

if TYPE_CHECKING:
    from trms_rt.sim.fmu import FmuPlant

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
        delay = round(cfg.plant.sensing.actuation_delay_s * cfg.plant.integration_rate_hz)
        # a delay of d whole periods and r substeps: period k runs on the commands of k-d-1, then k-d
        self.delay_periods, self.delay_substeps = divmod(delay, self.substeps)
        self.actuation_delay_s = delay * self.dt_s
        self.measurement_delay_periods = round(cfg.plant.sensing.measurement_delay_s / ts)
        self.tacho_bias = tuple(cfg.plant.sensing.tacho_bias_rad_s)
        self.dead_zone_V = tuple(cfg.plant.motor_dead_zone_V) if cfg.plant.actuator == "rotor" else (0.0, 0.0)
        self.resolution_rad = angle_resolution_rad(cfg.plant)
        self.ideal = cfg.plant.actuator == "ideal_torque"
        self.rng = np.random.default_rng(cfg.plant.seed if seed is None else seed)
        s = cfg.plant.sensing
        self.sigma = np.array([s.angle_noise_rad, s.angle_noise_rad, s.tacho_noise_rad_s, s.tacho_noise_rad_s])
        self.n_samples = round(cfg.trial.duration_s / ts) + 1
        self.fmu: FmuPlant | None = None
        if cfg.plant.fmu.file:  # the lab's own model as the dynamics; the sensing below acts on it alike
            from trms_rt.sim.fmu import FmuPlant

            self.fmu = FmuPlant(cfg.plant.fmu, self.dt_s)
            self._free_fmu = weakref.finalize(self, self.fmu.close)  # whoever drops the rig frees the instance
            # not at interpreter exit: an FMU that embeds Python (pythonfmu) corrupts the heap when freed then
            self._free_fmu.atexit = False
        self.state: PlantState = rest_state(*cfg.trial.initial_angles_rad)
        if self.fmu is not None:
            self.state = self.fmu.reset(cfg.trial.initial_angles_rad)
        self.noise: list[list[float]] = []
        self.k = 0  # samples taken in this trial
        self.cmd: Command = (0.0, 0.0)
        self._applied: collections.deque[Command] = collections.deque()  # commands of the last periods, newest last
        self._sampled: collections.deque[PlantState] = collections.deque()  # states of the last samples (delay)
        self._pending: collections.deque[tuple[float, Command]] = collections.deque()  # real time: (due s, command)
        self.wall_s: float | None = None  # real time: how far the integration has come, s
        self._clear()

    def _clear(self) -> None:
        self.cmd = (0.0, 0.0)
        self._applied = collections.deque([(0.0, 0.0)] * (self.delay_periods + 2), maxlen=self.delay_periods + 2)
        self._sampled = collections.deque(maxlen=self.measurement_delay_periods + 1)
        self._pending.clear()

    def reset(self, pose_rad: tuple[float, float] | None, wall_s: float | None = None) -> None:
        """Start a trial at rest at ``pose_rad`` (None: go on from the current state); draws its noise."""
        self.state = rest_state(*pose_rad) if pose_rad is not None else self.state._replace(t=0.0)
        if self.fmu is not None and pose_rad is not None:
            self.state = self.fmu.reset(pose_rad)
        self.noise = (self.rng.standard_normal((self.n_samples, 4)) * self.sigma).tolist()
        self.k = 0
        self._clear()
        self.wall_s = wall_s

    def step(self) -> Measurement:
        """Lockstep: one control period under the held command (none before a trial's first sample), then sample."""
        if self.k > 0:
            a = self._applied
            a.append(self.cmd)
            d = self.delay_periods
            self.state = self._advanced(a[-2 - d], a[-1 - d], self.substeps, self.delay_substeps)
        return self.sample()

    def _advanced(self, first: Command, then: Command, substeps: int, switch: int) -> PlantState:
        """:func:`advance` from the current state; :class:`PlantDiverged` when it leaves the finite numbers."""
        if self.fmu is not None:
            return self.fmu.advance(first, then, substeps, switch)._replace(t=self.state.t + substeps * self.dt_s)
        try:
            state = advance(self.params, self.state, first, then, self.dt_s, substeps, switch, self.ideal)
        except (ValueError, OverflowError):  # cos(inf), exp overflow: the same divergence, caught one substep on
            state = self.state._replace(yaw=math.nan)
        if not math.isfinite(sum(state)):
            raise PlantDiverged(
                f"the simulated rig diverged by {self.state.t + substeps * self.dt_s:.3g} s into the trial "
                "(its state is no longer finite): "
                "the plant parameters (plant.*) do not describe a rig that plant.integration_rate_hz "
                f"{1.0 / self.dt_s:g} Hz can integrate; compare them with `trms-rt show-config` or fit them to "
                "the rig with `trms-rt identify`"
            )
        return state

    def run_until(self, wall_s: float) -> None:
        """Real time: integrate up to ``wall_s`` (whole substeps), each command from its delayed start on."""
        if self.wall_s is None:
            self.wall_s = wall_s
            return
        while self._pending and self._pending[0][0] <= wall_s:
            due, command = self._pending.popleft()
            self._integrate(due)
            self.cmd = command
        self._integrate(wall_s)

    def _integrate(self, wall_s: float) -> None:
        assert self.wall_s is not None
        n = int((wall_s - self.wall_s) / self.dt_s)
        if n > 0:
            self.state = self._advanced(self.cmd, self.cmd, n, 0)
            self.wall_s += n * self.dt_s

    def sample(self) -> Measurement:
        """The sensors now (the trial's next noise sample), reporting the rig as it was
        ``plant.sensing.measurement_delay_s`` ago."""
        noise = self.noise[self.k % len(self.noise)] if self.noise else (0.0, 0.0, 0.0, 0.0)  # homing: more samples
        self.k += 1
        self._sampled.append(self.state)
        m = measure(self._sampled[0], self.resolution_rad, noise)
        if self.tacho_bias[0] or self.tacho_bias[1]:
            m = m._replace(omega_tail=m.omega_tail + self.tacho_bias[0], omega_main=m.omega_main + self.tacho_bias[1])
        return m

    def apply(self, command: Command, wall_s: float | None = None) -> None:
        """Hold ``command`` from the next period on (lockstep) or from ``wall_s`` + the actuation delay (real time).

        A motor dead zone takes ``plant.motor_dead_zone_V`` off each voltage (nothing below it).
        """
        dz = self.dead_zone_V
        if dz[0] or dz[1]:
            command = (_dead_zone(command[0], dz[0]), _dead_zone(command[1], dz[1]))
        if wall_s is None:
            self.cmd = command
        else:
            self.run_until(wall_s)
            self._pending.append((wall_s + self.actuation_delay_s, command))

    def copy(self) -> SimulatedRig:
        """An independent copy mid-trial, to run on from here (the trial's noise draws are shared: read only).

        Not of an FMU rig: an FMU's state is its own (the planner plans on the built-in model).
        """
        if self.fmu is not None:
            raise TypeError("an FMU rig cannot be copied: plan on the built-in model (trms_rt.sim.fmu.builtin)")
        out = SimulatedRig.__new__(SimulatedRig)
        out.__dict__.update(self.__dict__)
        out._applied = self._applied.copy()
        out._sampled = self._sampled.copy()
        out._pending = self._pending.copy()
        return out

    def close(self) -> None:
        """Free the FMU instance, if the dynamics are one."""
        if self.fmu is not None:
            self._free_fmu()
            self.fmu = None

    def zero(self) -> None:
        """Outputs to 0 V at once, the delayed commands included (a node's timeout or e-stop)."""
        n = len(self._applied)
        self._applied.extend([(0.0, 0.0)] * n)
        self.cmd = (0.0, 0.0)
        self._pending.clear()


def _dead_zone(u: float, width: float) -> float:
    return math.copysign(max(abs(u) - width, 0.0), u) if width else u
