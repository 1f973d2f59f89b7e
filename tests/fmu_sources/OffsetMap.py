"""A static map with a large output offset and a small gain, as Dymola exports of atmosphere models have.

temperature = 288.15 - 0.0065 altitude (the standard atmosphere's lapse rate, K and m): offset / gain = 4.4e4.
The output depends directly on the input (relative degree 0).  The model declares a DefaultExperiment tolerance
of 1e-4 (as Dymola writes one) although nothing is integrated, and a range for the altitude input.
"""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class RangedReal(Real):
    """A Real that also writes declared min / max / nominal attributes (pythonfmu 0.7 writes start only)."""

    def __init__(self, name, attributes=None, **kwargs):
        super().__init__(name, **kwargs)
        self.attributes = attributes or {}

    def to_xml(self):
        node = super().to_xml()
        for key, value in self.attributes.items():
            node.find("Real").set(key, f"{value:.16g}")
        return node


class OffsetMap(Fmi2Slave):
    description = "Standard atmosphere: ambient temperature from altitude"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.1, tolerance=1e-4)
        self.altitude = 0.0
        self.register_variable(RangedReal("altitude", causality=Fmi2Causality.input,
                                          attributes={"min": -500.0, "max": 11000.0}))
        self.register_variable(Real("temperature", causality=Fmi2Causality.output,
                                    getter=lambda: 288.15 - 0.0065 * self.altitude))

    def do_step(self, current_time, step_size):
        return True
