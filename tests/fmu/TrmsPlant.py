"""The built-in TRMS plant (trms_rt.sim.plant.advance) as an FMI 2.0 co-simulation FMU, for the tests.

Built with ``pythonfmu build -f tests/fmu/TrmsPlant.py``: the lab's own model would come from
Simulink or OpenModelica; this one is made from the model it must agree with.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TrmsPlant(Fmi2Slave):
    author = "trms-rt tests"
    description = "the built-in TRMS plant as an FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u_tail = 0.0
        self.u_main = 0.0
        self.yaw = 0.0
        self.pitch = 0.0
        self.omega_tail = 0.0
        self.omega_main = 0.0
        self.yaw0 = 0.0
        self.pitch0 = 0.0
        self.fail_at_s = -1.0  # a step at or after this time fails (the tests' broken model); < 0: never
        self.substep_s = 0.001
        for name in ("u_tail", "u_main"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("yaw", "pitch", "omega_tail", "omega_main"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("yaw0", "pitch0", "fail_at_s", "substep_s"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self._state = None

    def exit_initialization_mode(self):
        from trms_rt.config import validate
        from trms_rt.control.model import derive_parameters
        from trms_rt.sim.plant import rest_state

        self._params = derive_parameters(validate({})[0].plant)  # the shipped defaults' plant
        self._state = rest_state(self.yaw0, self.pitch0)
        self._publish()

    def do_step(self, current_time, step_size):
        from trms_rt.sim.plant import advance

        if 0.0 <= self.fail_at_s <= current_time:
            return False
        n = max(1, round(step_size / self.substep_s))
        u = (self.u_tail, self.u_main)
        self._state = advance(self._params, self._state, u, u, step_size / n, n, 0, False)
        self._publish()
        return True

    def _publish(self):
        s = self._state
        self.yaw, self.pitch, self.omega_tail, self.omega_main = s.yaw, s.pitch, s.omega_tail, s.omega_main
