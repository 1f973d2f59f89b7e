"""A third-party FMI 3.0 co-simulation plant made with pythonfmu3: a non-minimum-phase process.

G(s) = 2 (1 - s) / (s^2 + 3 s + 2): a right-half-plane zero at s = 1, so the step response first moves the
wrong way.  x1' = x2, x2' = -2 x1 - 3 x2 + u, y = 2 x1 - 2 x2; each step is integrated by `substeps`
Runge-Kutta steps with u held (a linear discrete-time plant).  No state get/set.
"""

from pythonfmu3 import DefaultExperiment, Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability, Int32


class NonMinimumPhase(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Non-minimum-phase process 2 (1 - s) / ((s + 1) (s + 2))"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=5.0, step_size=0.1)
        self.time = 0.0
        self.u = 0.0
        self.y = 0.0
        self.x1 = 0.0
        self.x2 = 0.0
        self.substeps = 8
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=0.0))
        self.register_variable(Float64("y", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous))
        for name in ("x1", "x2"):
            self.register_variable(Float64(name, causality=Fmi3Causality.local,
                                           variability=Fmi3Variability.continuous))
        self.register_variable(Int32("substeps", causality=Fmi3Causality.parameter,
                                     variability=Fmi3Variability.tunable, start=8))

    def exit_initialization_mode(self):
        self.x1 = self.x2 = self.y = 0.0

    def _rates(self, x1, x2):
        return x2, -2.0 * x1 - 3.0 * x2 + self.u

    def do_step(self, current_time, step_size):
        h = step_size / self.substeps
        x1, x2 = self.x1, self.x2
        for _ in range(self.substeps):
            k1 = self._rates(x1, x2)
            k2 = self._rates(x1 + h / 2 * k1[0], x2 + h / 2 * k1[1])
            k3 = self._rates(x1 + h / 2 * k2[0], x2 + h / 2 * k2[1])
            k4 = self._rates(x1 + h * k3[0], x2 + h * k3[1])
            x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.x1, self.x2 = x1, x2
        self.y = 2.0 * x1 - 2.0 * x2
        self.time = current_time + step_size
        return True
