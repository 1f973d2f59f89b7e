"""A third-party FMI 2.0 co-simulation plant made with pythonfmu: a mass driven by a force, sampled fast.

m x'' = F, output the position x.  Each step of h is integrated exactly (zero-order hold): the first Markov
parameter is h^2 / (2 m) = 5e-5, the relative degree 2 in continuous time.  No state get/set.
"""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class DoubleIntegrator(Fmi2Slave):
    author = "smcilc tests"
    description = "Mass driven by a force: m x'' = F"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.5, step_size=0.01)
        self.force = 0.0
        self.position = 0.0
        self.velocity = 0.0
        self.mass = 1.0
        self.register_variable(Real("force", causality=Fmi2Causality.input, description="Force [N]"))
        self.register_variable(Real("position", causality=Fmi2Causality.output, description="Position [m]"))
        self.register_variable(Real("velocity", causality=Fmi2Causality.local))
        self.register_variable(Real("mass", causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))

    def exit_initialization_mode(self):
        self.position = 0.0
        self.velocity = 0.0

    def do_step(self, current_time, step_size):
        a = self.force / self.mass
        self.position += step_size * self.velocity + 0.5 * step_size**2 * a
        self.velocity += step_size * a
        return True
