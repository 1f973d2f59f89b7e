"""A pythonfmu3 FMU that declares both co-simulation and model exchange.

dx/dt = (u - x) / T; the co-simulation doStep uses ONE explicit Euler step (so it differs visibly
from an accurate model-exchange integration of the same equation).
"""

from pythonfmu3 import (
    CoSimulation,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Variability,
    ModelExchange,
)


class BothKinds(Fmi3SlaveBase, ModelExchange, CoSimulation):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.1)
        self.time = 0.0
        self.u = 0.0
        self.x = 0.0
        self.derx = 0.0
        self.T = 0.5
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.0,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("x", causality=Fmi3Causality.output, start=0.0,
                                       variability=Fmi3Variability.continuous, initial=Fmi3Initial.exact))
        self.register_variable(Float64("derx", causality=Fmi3Causality.local, variability=Fmi3Variability.continuous,
                                       derivative=2))
        self.register_variable(Float64("T", causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                       start=0.5))

    def get_continuous_state_derivatives(self):
        self.derx = (self.u - self.x) / self.T
        return [self.derx]

    def do_step(self, current_time, step_size):
        self.x += step_size * (self.u - self.x) / self.T
        self.time = current_time + step_size
        return True
