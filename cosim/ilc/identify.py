"""Identify the lifted plant from the FMU itself, and check the paper's assumptions.

Impulse trials with zero disturbance give the free response ``omega`` (u = 0)
and each column ``H[:, j] = (y(amplitude e_j) - omega) / amplitude``.  Three
further trials check Assumption 1 (trial-to-trial repeatability), Assumption 3
(relative degree one: ``C Bu = H[0, 0] != 0``) and how linear the plant is
(superposition and the prediction ``H u + omega`` of a random input).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.ilc.lifted import lifted_matrix


class TrialPlant(Protocol):
    """What identification and campaigns need of a plant: one trial from the initial state."""

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0) -> np.ndarray:
        """Apply ``u(0..N-1)`` (and ``tau``) from the initial state; return ``y(1..N)``.

        ``k`` names the trial in error messages: a campaign trial number, or a label such as
        ``"identification trial 3 of 16"``.
        """
        ...


@dataclass(frozen=True)
class Identification:
    """Lifted model identified from impulse trials, with assumption checks.

    Attributes
    ----------
    H : ndarray, shape (N, N)
        Identified lifted matrix (lower triangular for a causal plant).
    free_response : ndarray, shape (N,)
        Output with u = 0 and tau = 0 (``H0 x0`` for a linear plant).
    amplitude : float
        Size of the impulses and test inputs.
    h0 : float
        ``H[0, 0]``, the identified ``C Bu``.
    repeatability : float
        Largest absolute difference between two identical trials (Assumption 1).
    superposition_error : float
        ``||y(u1+u2) - y(u1) - y(u2) + omega|| / ||y(u1+u2) - omega||``.
    prediction_error : float
        ``||y(u) - (H u + omega)|| / ||y(u) - omega||`` for a random input.
    causality_error : float
        Largest entry above the diagonal of H relative to ``max |H|``.
    toeplitz_error : float
        Largest deviation of H from the Toeplitz matrix of its first column,
        relative to ``max |H|`` (time invariance).
    trials : int
        FMU trials used.
    """

    H: np.ndarray
    free_response: np.ndarray
    amplitude: float
    h0: float
    repeatability: float
    superposition_error: float
    prediction_error: float
    causality_error: float
    toeplitz_error: float
    trials: int

    @property
    def relative_degree_one(self) -> bool:
        """Assumption 3: ``C Bu`` is non-zero (relative to the largest Markov parameter)."""
        return abs(self.h0) > 1e-9 * float(np.max(np.abs(self.H)))

    @property
    def repeatable(self) -> bool:
        """Assumption 1: identical trials give identical outputs."""
        return self.repeatability == 0.0

    @property
    def linear(self) -> bool:
        """True when superposition and prediction hold to 1e-9 (a linear plant)."""
        return max(self.superposition_error, self.prediction_error) < 1e-9

    def summary(self) -> dict:
        """JSON-able checks (without the matrices)."""
        return {
            "N": int(self.H.shape[0]), "amplitude": self.amplitude, "h0_CBu": self.h0,
            "relative_degree_one": self.relative_degree_one, "repeatability_max_abs": self.repeatability,
            "repeatable": self.repeatable, "superposition_rel_error": self.superposition_error,
            "prediction_rel_error": self.prediction_error, "causality_rel_error": self.causality_error,
            "toeplitz_rel_error": self.toeplitz_error, "linear": self.linear, "trials": self.trials,
        }


def _rel(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def identify(plant: TrialPlant, n_samples: int, amplitude: float = 1.0, seed: int = 0) -> Identification:
    """Identify ``H`` and the free response of an FMU from ``N + 5`` trials.

    Parameters
    ----------
    plant : TrialPlant
        The plant, e.g. an FMU opened by :class:`cosim.fmi.plant.FmuPlant`.
    n_samples : int
        Trial length N.
    amplitude : float
        Impulse and test-input size; choose it in the plant's operating range
        (for a nonlinear plant H is the response to impulses of this size).
    seed : int
        Seed of the random test inputs.
    """
    if n_samples < 1:
        raise ValueError(f"trial length must be >= 1, got {n_samples}")
    if not amplitude > 0:
        raise ValueError(f"identification amplitude must be > 0, got {amplitude}")
    zeros = np.zeros(n_samples)
    total = n_samples + 5
    count = iter(range(1, total + 1))

    def run(u: np.ndarray) -> np.ndarray:
        return plant.trial(u, zeros, k=f"identification trial {next(count)} of {total}")

    omega = run(zeros)
    H = np.empty((n_samples, n_samples))
    impulse = np.zeros(n_samples)
    for j in range(n_samples):
        impulse[j] = amplitude
        H[:, j] = (run(impulse) - omega) / amplitude
        impulse[j] = 0.0
    rng = np.random.default_rng(seed)
    u1, u2 = amplitude * rng.standard_normal((2, n_samples))
    y1 = run(u1)
    y1_again = run(u1)
    y2 = run(u2)
    y12 = run(u1 + u2)
    scale = float(np.max(np.abs(H))) or 1.0
    toeplitz = lifted_matrix(H[:, 0])
    return Identification(
        H=H, free_response=omega, amplitude=float(amplitude), h0=float(H[0, 0]),
        repeatability=float(np.max(np.abs(y1 - y1_again))),
        superposition_error=_rel(y12 - y1 - y2 + omega, y12 - omega),
        prediction_error=_rel(y1 - (H @ u1 + omega), y1 - omega),
        causality_error=float(np.max(np.abs(np.triu(H, 1)))) / scale,
        toeplitz_error=float(np.max(np.abs(H - toeplitz))) / scale,
        trials=total,
    )
