"""A third-party FMI 3.0 co-simulation plant made with pythonfmu3, with array variables.

Two tanks in cascade; input array inflow[2] (1: pump, 2: leak/disturbance), output array level[2].
A_i dh_i/dt = q_in,i - h_i / R_i, integrated exactly per step (linear).  Parameters of several FMI 3
types.  No state get/set (pythonfmu3's default).

The array variables get explicit setters: pythonfmu3 0.3.4's default array setter calls
``np.reshape(v, newshape=...)``, a keyword numpy 2.4 no longer accepts (the FMU then fails with a
Fatal status on the first set).
"""

import math

import numpy as np
from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Dimension,
    Float64,
    Fmi3Causality,
    Fmi3Slave,
    Fmi3Variability,
    Int32,
    Int64,
    String,
    UInt64,
)


class Tank3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Two tanks in cascade"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=0.25)
        self.time = 0.0
        self.inflow = np.zeros(2)
        self.level = np.zeros(2)
        self.area = np.array([1.0, 2.0])
        self.resistance = 0.8
        self.substeps = 2
        self.serial = 7
        self.mask = 3
        self.open_valve = True
        self.label = "cascade"
        two = [Dimension(start="2")]
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("inflow", causality=Fmi3Causality.input, variability=Fmi3Variability.continuous,
                                       start=[0.0, 0.0], dimensions=two, setter=self._setter("inflow")))
        self.register_variable(Float64("level", causality=Fmi3Causality.output, variability=Fmi3Variability.continuous,
                                       dimensions=two))
        self.register_variable(Float64("area", causality=Fmi3Causality.parameter, variability=Fmi3Variability.tunable,
                                       start=[1.0, 2.0], dimensions=two, setter=self._setter("area")))
        self.register_variable(Float64("resistance", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable, start=0.8))
        self.register_variable(Int32("substeps", causality=Fmi3Causality.parameter,
                                     variability=Fmi3Variability.tunable, start=2))
        self.register_variable(Int64("serial", causality=Fmi3Causality.parameter,
                                     variability=Fmi3Variability.tunable, start=7))
        self.register_variable(UInt64("mask", causality=Fmi3Causality.parameter,
                                      variability=Fmi3Variability.tunable, start=3))
        self.register_variable(Boolean("open_valve", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable, start=True))
        self.register_variable(String("label", causality=Fmi3Causality.parameter,
                                      variability=Fmi3Variability.tunable, start="cascade"))

    def _setter(self, name):
        def set_array(values):
            getattr(self, name)[:] = np.asarray(values, dtype=float)
        return set_array

    def do_step(self, current_time, step_size):
        dt = step_size / self.substeps
        for _ in range(self.substeps):
            q_in = [self.inflow[0] + self.inflow[1], 0.0]
            for i in range(2):
                tau = self.area[i] * self.resistance
                target = self.resistance * q_in[i]
                self.level[i] = target + math.exp(-dt / tau) * (self.level[i] - target)
                if i == 0 and self.open_valve:
                    q_in[1] = self.level[0] / self.resistance
        return True
