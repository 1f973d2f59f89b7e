"""An output that is constant whatever the input: a sensor signal left at its default by the exporter."""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class ConstantOutput(Fmi2Slave):
    description = "Heater whose exported sensor output is stuck at its default"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.1)
        self.power = 0.0
        self.temperature = 20.0
        self.sensor = 5.0
        self.register_variable(Real("power", causality=Fmi2Causality.input))
        self.register_variable(Real("sensor", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.temperature += step_size * (self.power - 0.5 * (self.temperature - 20.0))
        return True
