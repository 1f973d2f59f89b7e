"""A drivetrain whose trajectory changes when its output is read between setting the input and the step.

As seen on Dymola 2023x exports: reading the output after ``fmi2SetReal`` and before ``fmi2DoStep`` makes the
FMU handle the new input at once (an event iteration) and re-initialise its integrator, which shifts the next
step.  Here the read returns the right value, then kicks the speed by the input change times 0.3 h / J.  Reads
after the step (before the next input is set) change nothing.  The drivetrain J w' = T - b w (J = 0.2,
b = 1, torque T held over the step) is integrated exactly per step.
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class PerturbingRead(Fmi2Slave):
    description = "Drivetrain whose output read before doStep changes its trajectory"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.1)
        self.torque = 0.0
        self.w = 0.0
        self.torque_at_step = 0.0  # the input the last step ran with
        self.register_variable(Real("torque", causality=Fmi2Causality.input))
        self.register_variable(Real("speed", causality=Fmi2Causality.output, getter=self.read_speed))

    def read_speed(self):
        value = self.w
        if self.torque != self.torque_at_step:  # read after a new input was set: handled as an event now
            self.w += 0.3 * (self.torque - self.torque_at_step) * 0.1 / 0.2
            self.torque_at_step = self.torque
        return value

    def do_step(self, current_time, step_size):
        a = math.exp(-step_size / 0.2)
        self.w = a * self.w + (1.0 - a) * self.torque
        self.torque_at_step = self.torque
        return True
