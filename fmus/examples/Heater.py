"""A third-party FMI 2.0 co-simulation plant made with pythonfmu: a heated block (first order).

C dT/dt = P - G (T - T_ambient); each step of h is integrated exactly in `substeps` pieces, so the
plant is linear (affine) in the input power P.  No state get/set (pythonfmu's default).
"""

import math

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String


class Heater(Fmi2Slave):
    author = "smcilc tests"
    description = "Heated block: C dT/dt = P - G (T - T_ambient)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=0.1)
        self.power = 0.0
        self.temperature = 20.0
        self.heat_flow = 0.0
        self.capacity = 2.0
        self.conductance = 1.5
        self.ambient = 20.0
        self.substeps = 4
        self.enabled = True
        self.label = "block"
        self.register_variable(Real("power", causality=Fmi2Causality.input, description="Heater power"))
        self.register_variable(Real("temperature", causality=Fmi2Causality.output, description="Block temperature"))
        self.register_variable(Real("heat_flow", causality=Fmi2Causality.local))
        for name in ("capacity", "conductance", "ambient"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Integer("substeps", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(Boolean("enabled", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
        self.register_variable(String("label", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.temperature = self.ambient

    def do_step(self, current_time, step_size):
        dt = step_size / self.substeps
        a = math.exp(-self.conductance / self.capacity * dt)
        power = self.power if self.enabled else 0.0
        for _ in range(self.substeps):
            self.temperature = self.ambient + power / self.conductance + a * (
                self.temperature - self.ambient - power / self.conductance)
        self.heat_flow = self.conductance * (self.temperature - self.ambient)
        return True
