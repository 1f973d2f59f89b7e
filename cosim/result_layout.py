"""The layout of a campaign's results: its metric columns and the shape of each signal, from its scenario.

A SISO campaign has the columns :data:`METRIC_COLUMNS` and signal rows of N samples.  A plant with several
channels (m inputs, p outputs) adds one RMS column per output, ``rms_1 .. rms_p`` (in the order of
``plant.output``; ``rms`` is then the RMS over every output and sample), and its signal rows gain a channel axis:
``u`` (N, m), ``y``, ``e``, ``theta_hat``, ``theta``, ``omega`` (N, p), ``tau`` (N,) -- so ``signals.npz`` holds
(K, N, m) and (K, N, p) arrays, and ``y_d`` (N, p).
"""

from __future__ import annotations

from dataclasses import dataclass

METRIC_COLUMNS = ("iteration", "rms", "max_abs_error", "phase", "delta_v", "observer_rms_error")
SIGNALS = ("u", "y", "e", "tau", "theta_hat", "theta", "omega")
"""Per trial, N samples each (kept unless --metrics-only)."""

__all__ = ["METRIC_COLUMNS", "SIGNALS", "ResultLayout", "output_rms_column"]


def output_rms_column(i: int) -> str:
    """The metric column of output i (0-based) of a plant with several channels: ``rms_<i + 1>``."""
    return f"rms_{i + 1}"


@dataclass(frozen=True)
class ResultLayout:
    """Metric columns and signal shapes of one campaign.

    Attributes
    ----------
    n : int
        Trial length N.
    inputs, outputs : int
        m and p; a SISO campaign has ``mimo`` False and 1-d signal rows.
    mimo : bool
    """

    n: int
    inputs: int = 1
    outputs: int = 1
    mimo: bool = False

    @classmethod
    def of(cls, scenario) -> ResultLayout:
        """The layout of a :class:`~smcilc.cosim.scenario.Scenario`'s campaign."""
        plant = scenario.plant
        return cls(n=scenario.horizon, inputs=len(plant.inputs), outputs=len(plant.outputs), mimo=plant.mimo)

    @property
    def metric_columns(self) -> tuple[str, ...]:
        """Every column of ``metrics.csv``, in order."""
        return METRIC_COLUMNS + (tuple(output_rms_column(i) for i in range(self.outputs)) if self.mimo else ())

    def signal_shape(self, name: str) -> tuple[int, ...]:
        """The shape of one trial's row of signal ``name``."""
        if not self.mimo or name == "tau":
            return (self.n,)
        return (self.n, self.inputs if name == "u" else self.outputs)

    def row_size(self, name: str) -> int:
        """Values in one trial's row of ``name``."""
        size = 1
        for d in self.signal_shape(name):
            size *= d
        return size
