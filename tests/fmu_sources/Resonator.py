"""A third-party FMI 2.0 co-simulation plant made with pythonfmu: a lightly damped resonance.

x'' + 2 zeta w x' + w^2 x = w^2 u with zeta = 0.02 and w = 3 pi rad/s (1.5 Hz), output x.  Each step is
integrated by `substeps` classical Runge-Kutta steps with u held: a linear discrete-time plant.
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class Resonator(Fmi2Slave):
    author = "smcilc tests"
    description = "Lightly damped second-order resonance (zeta = 0.02)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.02)
        self.u = 0.0
        self.x = 0.0
        self.v = 0.0
        self.zeta = 0.02
        self.omega = 3.0 * math.pi
        self.substeps = 8
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))
        self.register_variable(Real("v", causality=Fmi2Causality.local))
        for name in ("zeta", "omega"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Integer("substeps", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.x = 0.0
        self.v = 0.0

    def _rates(self, x, v):
        w = self.omega
        return v, w * w * (self.u - x) - 2.0 * self.zeta * w * v

    def do_step(self, current_time, step_size):
        h = step_size / self.substeps
        x, v = self.x, self.v
        for _ in range(self.substeps):
            k1 = self._rates(x, v)
            k2 = self._rates(x + h / 2 * k1[0], v + h / 2 * k1[1])
            k3 = self._rates(x + h / 2 * k2[0], v + h / 2 * k2[1])
            k4 = self._rates(x + h * k3[0], v + h * k3[1])
            x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.x, self.v = x, v
        return True
