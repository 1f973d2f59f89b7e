"""A third-party FMI 2.0 co-simulation plant made with pythonfmu: an actuator that saturates, driving a lag.

The command ``u`` is clipped to the actuator's range [-1, 1], declared as ``min``/``max`` on the input in the
model description (pythonfmu's ``Real`` has no range attributes: :class:`RangedReal` adds them), then drives
a first-order lag sampled exactly: ``y(t+1) = a y(t) + (1 - a) sat(u(t))`` with ``a = 0.8`` (unit DC gain).
Linear inside the range; no state get/set.
"""

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

U_MIN, U_MAX = -1.0, 1.0


class RangedReal(Real):
    """A pythonfmu Real with declared ``min`` and ``max``."""

    def __init__(self, name, low, high, **kwargs):
        super().__init__(name, **kwargs)
        self.low, self.high = low, high

    def to_xml(self):
        parent = super().to_xml()
        real = parent.find("Real")
        real.set("min", f"{self.low:.16g}")
        real.set("max", f"{self.high:.16g}")
        return parent


class SaturatingActuator(Fmi2Slave):
    author = "smcilc tests"
    description = "Saturating actuator [-1, 1] driving a first-order lag"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.5, step_size=0.05)
        self.u = 0.0
        self.y = 0.0
        self.pole = 0.8
        self.register_variable(RangedReal("u", U_MIN, U_MAX, causality=Fmi2Causality.input, start=0.0,
                                          description="Actuator command"))
        self.register_variable(Real("y", causality=Fmi2Causality.output, description="Lag output"))
        self.register_variable(Real("pole", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def exit_initialization_mode(self):
        self.y = 0.0

    def do_step(self, current_time, step_size):
        applied = min(max(self.u, U_MIN), U_MAX)
        self.y = self.pole * self.y + (1.0 - self.pole) * applied
        return True
