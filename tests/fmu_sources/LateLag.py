"""A first-order lag behind a transport delay of 12 samples: the response starts many samples late.

y(t+1) = a y(t) + b u(t - 12), so the relative degree is 13 (the first Markov parameter that is not zero is
g_13 = b).  The delay line is part of the state (reset re-creates the object and clears it).
"""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real

DELAY = 12


class LateLag(Fmi2Slave):
    description = "First-order lag behind a transport delay of 12 samples"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=0.1)
        self.u = 0.0
        self.y = 0.0
        self.line = [0.0] * DELAY
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.line.append(self.u)
        self.y = 0.8 * self.y + 0.5 * self.line.pop(0)
        return True
