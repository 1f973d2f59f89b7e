"""The noise floor of a plant's trials: measured from the trials, and what it was measured from.

The per-sample noise ``eps`` that every identification threshold scales with is the largest of:

- **repeatability**: the largest difference between two identical trials (Assumption 1);
- **superposition**: the superposition residual ``y(b(u1+u2)) - y(b u1) - y(b u2) + omega`` measured at a second,
  :data:`SECOND_AMPLITUDE_RATIO` times smaller amplitude ``b``, scaled up to the identification amplitude ``a``
  (numerical noise grows at most in proportion to the response: a variable-step solver inside a co-simulation
  FMU), per trial (``/ 4``: four trials).  Counted only while it stays within :data:`NOISE_FRACTION` of the
  response at ``b``: a residual that large is not noise but a nonlinearity, for the linearity test to judge;
- **rounding**: :data:`ROUNDING` times the output's *variation* during the trials (the dynamics are computed in
  the size of the variation) plus :data:`OFFSET_ULPS` units in the last place of its largest magnitude (an
  offset, 288 K, is added once: its rounding does not accumulate over the steps);
- **solver**: only where the tool itself integrates the FMU (model exchange): :data:`SOLVER_ERROR_FACTOR` times
  the solver's relative tolerance times the response's size (not the output's offset).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROUNDING = 1e4 * float(np.finfo(float).eps)
"""Rounding of a trial's output relative to its variation (a few thousand ulps: N-step recursions)."""
OFFSET_ULPS = 16.0
"""Rounding of a trial's output in units in the last place of its largest magnitude (the offset)."""
SOLVER_ERROR_FACTOR = 10.0
"""Global error of a variable-step solver the tool runs, as this multiple of its relative tolerance."""
NOISE_FRACTION = 1e-3
"""Largest share of the response a superposition residual may have to count as noise; also the share of the
response the noise floor may have for an automatic identification amplitude (the response must stand
``1 / NOISE_FRACTION`` times above it)."""
SECOND_AMPLITUDE_RATIO = 10.0
"""The superposition residual is measured again at the identification amplitude divided by this."""
TERMS = ("repeatability", "superposition", "rounding", "solver")


class OutputRange:
    """The largest magnitude and the variation (max - min) of every trial output observed."""

    def __init__(self) -> None:
        self.peak, self.low, self.high = 0.0, np.inf, -np.inf

    def observe(self, y: np.ndarray) -> np.ndarray:
        """Record ``y`` (returned unchanged)."""
        if y.size:
            self.peak = max(self.peak, float(np.max(np.abs(y))))
            self.low, self.high = min(self.low, float(np.min(y))), max(self.high, float(np.max(y)))
        return y

    @property
    def variation(self) -> float:
        return max(self.high - self.low, 0.0)


def rounding(variation: float, peak: float) -> float:
    """Rounding floor of an output varying by ``variation`` with magnitudes up to ``peak``."""
    return ROUNDING * variation + OFFSET_ULPS * float(np.spacing(peak))


def solver_error(tolerance: float | None, response: float) -> float:
    """The error a solver of relative ``tolerance`` run by the tool may leave on a response of that size."""
    return SOLVER_ERROR_FACTOR * float(tolerance) * response if tolerance else 0.0


def superposition_noise(residual: np.ndarray, response: np.ndarray, ratio: float) -> tuple[float, str]:
    """Per-trial noise at the identification amplitude from the superposition residual at ``1 / ratio`` of it.

    Returns the term (0 when the residual is too large to be noise) and what was concluded.
    """
    worst, size = float(np.max(np.abs(residual), initial=0.0)), float(np.max(np.abs(response), initial=0.0))
    if worst == 0.0:
        return 0.0, f"superposition residual at 1/{ratio:g} of the amplitude: 0"
    share = worst / size if size > 0 else np.inf
    if share > NOISE_FRACTION:
        return 0.0, (f"superposition residual at 1/{ratio:g} of the amplitude {worst:.3g} = {share:.3g} of its "
                     f"response: too large for noise (> {NOISE_FRACTION:g}), left to the linearity test")
    return ratio * worst / 4.0, (f"superposition residual at 1/{ratio:g} of the amplitude {worst:.3g} "
                                 f"({share:.3g} of its response), scaled x{ratio:g} to the amplitude, per trial")


@dataclass(frozen=True)
class NoiseFloor:
    """The measured noise floor and its terms (module docstring).

    Attributes
    ----------
    repeatability, superposition, rounding, solver : float
        The terms; ``value`` is their maximum.
    repeats : int
        Pairs of identical trials compared for ``repeatability``.
    variation, peak : float
        The output's variation and largest magnitude during the trials (for ``rounding``).
    note : str
        What the superposition measurement concluded ('' when it was not made).
    """

    repeatability: float = 0.0
    superposition: float = 0.0
    rounding: float = 0.0
    solver: float = 0.0
    repeats: int = 0
    variation: float = 0.0
    peak: float = 0.0
    note: str = ""

    @property
    def value(self) -> float:
        return max(self.repeatability, self.superposition, self.rounding, self.solver)

    @property
    def source(self) -> str:
        """The term that sets the floor."""
        return max(TERMS, key=lambda t: getattr(self, t))

    def describe(self) -> str:
        """One phrase: the floor and what it was measured from."""
        text = {"repeatability": f"the largest difference between identical trials ({self.repeats} pairs)",
                "superposition": "the superposition residual at a smaller amplitude (numerical noise of the FMU)",
                "rounding": f"rounding of an output varying by {self.variation:.3g} with |y| up to {self.peak:.3g}",
                "solver": "the tolerance of the solver integrating the FMU, times the response"}[self.source]
        return (f"{self.value:.3g}, from {text}; repeatability {self.repeatability:.3g} over {self.repeats} "
                f"pair(s) of identical trials")

    def to_dict(self) -> dict:
        return {"value": self.value, "source": self.source, "repeatability": self.repeatability,
                "superposition": self.superposition, "rounding": self.rounding, "solver": self.solver,
                "identical_pairs": self.repeats, "output_variation": self.variation, "output_peak": self.peak,
                "superposition_note": self.note}
