"""A third-party FMI 3.0 model-exchange plant made with pythonfmu3, with a time and a state event.

dx/dt = (g u + d - x) / T, with the input gain g = 1 before t_switch and 2 after (a time event), and
the time constant T halved once x rises through `threshold` (a state event; the default threshold
is never reached, so the plant is linear).  Output x.
"""

from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Variability,
    ModelExchange,
)
from pythonfmu3.modelexchange import Fmi3UpdateDiscreteStatesResult


class SwitchedLag(Fmi3SlaveBase, ModelExchange):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "First-order lag with a gain switch (time event) and a threshold (state event)"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.1)
        self.time = 0.0
        self.u = 0.0
        self.d = 0.0
        self.x = 0.0
        self.derx = 0.0
        self.T = 0.4
        self.t_switch = 1.05
        self.threshold = 1e9
        self.z = 0.0
        self.fast = False
        self.switched = False
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.0,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("d", causality=Fmi3Causality.input, start=0.0,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("x", causality=Fmi3Causality.output, start=0.0,
                                       variability=Fmi3Variability.continuous, initial=Fmi3Initial.exact))
        self.register_variable(Float64("derx", causality=Fmi3Causality.local, variability=Fmi3Variability.continuous,
                                       derivative=3))
        for name, start in (("T", 0.4), ("t_switch", 1.05), ("threshold", 1e9)):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                           start=start))
        self.register_variable(Float64("z", causality=Fmi3Causality.local, variability=Fmi3Variability.continuous),
                               has_event_indicator=True)
        self.register_variable(Boolean("fast", causality=Fmi3Causality.local, variability=Fmi3Variability.discrete))
        self.register_variable(Boolean("switched", causality=Fmi3Causality.local,
                                       variability=Fmi3Variability.discrete))

    def get_continuous_state_derivatives(self):
        gain = 2.0 if self.switched else 1.0
        tc = self.T / 2 if self.fast else self.T
        self.derx = (gain * self.u + self.d - self.x) / tc
        return [self.derx]

    def get_event_indicators(self):
        self.z = self.x - self.threshold
        return [self.z]

    def update_discrete_states(self):
        self.switched = self.time >= self.t_switch - 1e-12
        self.fast = self.fast or self.x >= self.threshold - 1e-12
        return Fmi3UpdateDiscreteStatesResult(nextEventTimeDefined=not self.switched, nextEventTime=self.t_switch)
