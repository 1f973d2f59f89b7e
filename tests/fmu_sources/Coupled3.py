"""A third-party FMI 3.0 co-simulation plant with several channels, made with pythonfmu3: array input u[2], array
output y[2].

A discrete-time linear plant, one state update per step: ``x <- A x + B u``, ``y = C x`` (so u(t) reaches y(t+1):
relative degree 1 on every channel pair), with both inputs acting on both outputs (B and C full: the channels are
coupled).  The matrices are public (``MATRICES``) so a test computes the lifted operator on its own.  No state
get/set (pythonfmu3's default).

The array variables get explicit setters (pythonfmu3 0.3.4's default array setter fails under numpy 2.4, as
noted in Tank3.py).
"""

import numpy as np
from pythonfmu3 import DefaultExperiment, Dimension, Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability

MATRICES = {
    "A": [[0.7, 0.2], [-0.1, 0.6]],
    "B": [[1.0, 0.4], [0.3, 0.8]],
    "C": [[1.0, 0.5], [-0.2, 1.0]],
}


class Coupled3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Two coupled channels, discrete-time linear"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.1)
        self.time = 0.0
        self.u = np.zeros(2)
        self.y = np.zeros(2)
        self.x = np.zeros(2)
        two = [Dimension(start="2")]
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=[0.0, 0.0], dimensions=two, setter=self._set_u))
        self.register_variable(Float64("y", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous,
                                       dimensions=two))

    def _set_u(self, values):
        self.u[:] = np.asarray(values, dtype=float)

    def do_step(self, current_time, step_size):
        a, b, c = (np.array(MATRICES[k]) for k in ("A", "B", "C"))
        self.x = a @ self.x + b @ self.u
        self.y[:] = c @ self.x
        return True
