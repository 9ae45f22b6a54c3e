"""The built-in TRMS plant as an FMI 3.0 co-simulation FMU (pythonfmu3), for the tests: see TrmsPlant.py."""

from pythonfmu3 import Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability


class TrmsPlant3(Fmi3Slave):
    author = "trms-rt tests"
    description = "the built-in TRMS plant as an FMI 3.0 FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.u_tail = 0.0
        self.u_main = 0.0
        self.yaw = 0.0
        self.pitch = 0.0
        self.omega_tail = 0.0
        self.omega_main = 0.0
        self.yaw0 = 0.0
        self.pitch0 = 0.0
        self.register_variable(
            Float64("time", causality=Fmi3Causality.independent, variability=Fmi3Variability.continuous)
        )
        for name in ("u_tail", "u_main"):
            self.register_variable(Float64(name, causality=Fmi3Causality.input, start=0.0))
        for name in ("yaw", "pitch", "omega_tail", "omega_main"):
            self.register_variable(Float64(name, causality=Fmi3Causality.output))
        for name in ("yaw0", "pitch0"):
            self.register_variable(
                Float64(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable, start=0.0)
            )
        self._state = None

    def exit_initialization_mode(self):
        from trms_rt.config import validate
        from trms_rt.control.model import derive_parameters
        from trms_rt.sim.plant import rest_state

        self._params = derive_parameters(validate({})[0].plant)
        self._state = rest_state(self.yaw0, self.pitch0)
        self._publish()

    def do_step(self, current_time, step_size):
        from trms_rt.sim.plant import advance

        n = max(1, round(step_size / 0.001))
        u = (self.u_tail, self.u_main)
        self._state = advance(self._params, self._state, u, u, step_size / n, n, 0, False)
        self._publish()
        return True

    def _publish(self):
        s = self._state
        self.yaw, self.pitch, self.omega_tail, self.omega_main = s.yaw, s.pitch, s.omega_tail, s.omega_main
