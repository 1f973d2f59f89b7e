"""A piston driven by a pressure difference in Pa (declared nominal 1e4), with its own variable-step solver.

tau x' = (A / k) dp - x with A / k = 1e-7 m/Pa and tau = 0.02 s: an impulse of 1 Pa moves the piston by
about 4e-8 m.  The FMU integrates each step with its own adaptive Bogacki-Shampine 3(2) solver (rtol 1e-6,
atol 1e-9), whose error depends on the trajectory: repeated trials are bit-identical, yet superposition holds
only to the solver's error -- far above rounding, a floor only the trials themselves can measure.  The position
sensor resolves 0.1 nm, from a rest position of 0.05 m: the output is quantised, so at an impulse of 1 Pa
superposition fails by a few 1e-3, and at 0.1 Pa by a few per cent.  FMI 3.0 co-simulation (pythonfmu3).
"""

from pythonfmu3 import DefaultExperiment, Float64, Fmi3Causality, Fmi3Slave, Fmi3Variability


def integrate(f, t, t_end, x, rtol=1e-6, atol=1e-9):
    """x(t_end) of x' = f(x) by Bogacki-Shampine 3(2) with step-size control (scalar x)."""
    h, k1 = (t_end - t) / 4.0, f(x)
    while t_end - t > 1e-12 * t_end:
        h = min(h, t_end - t)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.75 * h * k2)
        new = x + h * (2.0 * k1 + 3.0 * k2 + 4.0 * k3) / 9.0
        k4 = f(new)
        error = abs(h * (-5.0 * k1 / 72.0 + k2 / 12.0 + k3 / 9.0 - k4 / 8.0)) / (atol + rtol * max(abs(x), abs(new)))
        if error <= 1.0:
            t, x, k1 = t + h, new, k4
        h *= min(5.0, max(0.2, 0.9 * error ** (-1.0 / 3.0))) if error > 0 else 5.0
    return x


class RangedFloat64(Float64):
    """A Float64 that also writes declared nominal / min / max attributes (pythonfmu3 0.3 writes start only)."""

    def __init__(self, name, attributes=None, **kwargs):
        super().__init__(name, **kwargs)
        self.attributes = attributes or {}

    def to_xml(self):
        node = super().to_xml()
        for key, value in self.attributes.items():
            node.set(key, f"{value:.16g}")
        return node


class PressureActuator(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Pressure-driven piston with an internal variable-step solver"
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.2, step_size=0.01)
        self.time = 0.0
        self.dp = 0.0
        self.x = 0.0
        self.position = 0.05
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(RangedFloat64("dp", causality=Fmi3Causality.input, start=0.0, unit="Pa",
                                             variability=Fmi3Variability.continuous,
                                             attributes={"nominal": 1e4, "min": -5e4, "max": 5e4}))
        self.register_variable(Float64("position", causality=Fmi3Causality.output, unit="m",
                                       variability=Fmi3Variability.continuous))

    def do_step(self, current_time, step_size):
        dp = self.dp
        self.x = integrate(lambda x: (1e-7 * dp - x) / 0.02, current_time, current_time + step_size, self.x)
        self.position = 0.05 + round(self.x / 1e-10) * 1e-10
        return True
