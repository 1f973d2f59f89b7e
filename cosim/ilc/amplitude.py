"""The identification amplitude: given, or chosen from the input's declared scale and the plant's response.

``identification_amplitude = "auto"`` (the default) starts from what the model description says about the
control input (:class:`InputRange`): its ``nominal``, else the magnitude of its start value, else 1, and no
larger than the declared range allows.  Identification then grows the impulse tenfold (at most
:data:`MAX_GROWTH` times, within the range) until the response stands :data:`~smcilc.cosim.ilc.noise.NOISE_FRACTION`
``** -1`` times above the measured noise floor, and shrinks it tenfold (at most :data:`MAX_SHRINK` times) while
the superposition test fails and the response stays that far above the floor.  An amplitude given as a number
is used as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AUTO = "auto"
GROWTH = 10.0
"""Factor between successive amplitudes tried."""
MAX_GROWTH = 6
"""Largest number of tenfold increases from the starting amplitude (a million)."""
MAX_SHRINK = 2
"""Largest number of tenfold decreases tried while the superposition test fails."""


@dataclass(frozen=True)
class InputRange:
    """What the model description declares about the control input's scale.

    Attributes
    ----------
    name : str
        The input's name, for messages.
    nominal, min, max : float or None
        Declared attributes (None: not declared).
    start : float or None
        The start value (the scenario's start value if it sets one).
    unit : str or None
    """

    name: str = "u"
    nominal: float | None = None
    min: float | None = None
    max: float | None = None
    start: float | None = None
    unit: str | None = None

    @classmethod
    def from_mapping(cls, attributes: dict | None) -> InputRange:
        """From a plant's ``input_attributes`` (missing keys: not declared)."""
        known = {k: v for k, v in (attributes or {}).items() if k in ("name", "nominal", "min", "max", "start", "unit")}
        return cls(**known)

    @property
    def ceiling(self) -> float:
        """The largest impulse the declared range allows: the distance from 0 to the nearer declared bound.

        A bound at 0 (an input that is only positive, or only negative) does not limit it; inf when no
        bound is declared.
        """
        bounds = [abs(b) for b in (self.min, self.max) if b is not None and b != 0.0]
        return min(bounds) if bounds else math.inf

    def describe_range(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = "inf" if self.max is None else f"{self.max:g}"
        return f"[{lo}, {hi}]" + (f" {self.unit}" if self.unit else "")

    def initial(self) -> tuple[float, str]:
        """The starting amplitude and where it came from."""
        if self.nominal is not None and self.nominal != 0.0:
            a, why = abs(self.nominal), f"the declared nominal of {self.name!r}"
        elif self.start is not None and self.start != 0.0:
            a, why = abs(self.start), f"the magnitude of the start value of {self.name!r}"
        else:
            a, why = 1.0, f"1 ({self.name!r} declares no nominal and starts at 0)"
        if a > self.ceiling:
            a, why = self.ceiling, f"{why}, limited to the declared range {self.describe_range()}"
        return a, why

    def grown(self, amplitude: float) -> float | None:
        """The next larger amplitude within the range (None when the range is exhausted)."""
        ceiling = self.ceiling
        if amplitude >= ceiling:
            return None
        return min(amplitude * GROWTH, ceiling)
