"""A pythonfmu plant whose reset does NOT restore the initial state (a bug seen in real exports).

The temperature is carried in a process-wide dict that fmi2Reset (which re-creates the Python
object) does not clear; only terminate() does.  So restart by reset resumes from the last trial,
while terminate + re-instantiation starts afresh.
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real

CARRY = {}


class DriftyHeater(Fmi2Slave):
    description = "Heated block whose reset keeps the temperature"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.1)
        self.power = 0.0
        self.temperature = CARRY.get("temperature", 20.0)
        self.register_variable(Real("power", causality=Fmi2Causality.input))
        self.register_variable(Real("temperature", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        a = math.exp(-0.75 * step_size)
        self.temperature = 20.0 + self.power / 1.5 + a * (self.temperature - 20.0 - self.power / 1.5)
        CARRY["temperature"] = self.temperature
        return True

    def terminate(self):
        CARRY.clear()
