"""A third-party FMI 3.0 co-simulation plant made with pythonfmu3: an axis commanded in velocity units.

A positioning axis whose drive takes a velocity command in m/s and reports the position in mm:
dp/dt = 1000 v, integrated exactly per step (an integrator: the Markov parameters do not decay).  No state
get/set.
"""

from pythonfmu3 import DefaultExperiment, Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability


class VelocityAxis(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Axis: velocity command [m/s] in, position [mm] out"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.05, step_size=0.001)
        self.time = 0.0
        self.velocity = 0.0
        self.position = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("velocity", causality=Fmi3Causality.input,
                                       variability=Fmi3Variability.continuous, start=0.0, unit="m/s"))
        self.register_variable(Float64("position", causality=Fmi3Causality.output,
                                       variability=Fmi3Variability.continuous, unit="mm"))

    def exit_initialization_mode(self):
        self.position = 0.0

    def do_step(self, current_time, step_size):
        self.position += 1000.0 * step_size * self.velocity
        self.time = current_time + step_size
        return True
