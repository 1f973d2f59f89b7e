"""Identify the lifted plant from the FMU itself, and check the paper's assumptions.

Relative degree first: a probe of three trials reads ``y(t)`` at the start of each step
(after ``u(t)`` is set, so a direct feedthrough shows) for an impulse at ``t = 0``; the
first Markov parameter ``g_i = (y_imp(i) - omega(i)) / amplitude`` that stands out of the
plant's noise floor gives the relative degree ``d`` (``g_0`` is the feedthrough ``D``,
``g_i = C A^(i-1) Bu``).  The lifted vectors are then aligned on it (:class:`AlignedPlant`):
``u_k = [u(0), ..., u(N-1)]`` and ``y_k = [y(d), ..., y(N-1+d)]``, so ``e(t+d, k)`` updates
``u(t, k)`` and ``H[i, j] = g_(d+i-j)`` has the non-zero ``g_d`` on its diagonal.  The
paper's case is ``d = 1`` (``y_k = [y(1), ..., y(N)]``, ``H[0, 0] = C Bu``).

Impulse trials with zero disturbance then give the free response ``omega`` (u = 0) and
each column ``H[:, j] = (y(amplitude e_j) - omega) / amplitude``.  Four further trials
check Assumption 1 (trial-to-trial repeatability) and how linear the plant is
(superposition and the prediction ``H u + omega`` of a random input).  Every threshold
scales with the measured noise floor (:func:`noise_floor`): the repeatability, the
solver tolerance and the rounding of the outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.errors import InputError
from cosim.ilc.lifted import lifted_matrix

ROUNDING = 1e4 * float(np.finfo(float).eps)
"""Rounding floor of a trial's output relative to its size (a few thousand ulps: N-step recursions)."""
SOLVER_ERROR_FACTOR = 10.0
"""Global error of an FMU's variable-step solver taken as this multiple of its relative tolerance."""
SAFETY = 2.0
"""Margin of every threshold over the worst-case effect of the noise floor."""


class TrialPlant(Protocol):
    """What identification and campaigns need of a plant: one trial from the initial state."""

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int = 0, sample: str = "end") -> np.ndarray:
        """Apply ``u(0..N-1)`` (and ``tau``) from the initial state; return ``y(1..N)`` (``sample="end"``,
        read after each step) or ``y(0..N-1)`` (``sample="start"``, read after the inputs are set)."""
        ...


class NoResponseError(InputError):
    """The chosen output does not respond to the chosen input within the trial (beyond the noise floor)."""


def noise_floor(repeatability: float, tolerance: float | None, scale: float) -> float:
    """Per-sample noise ``eps`` of one trial's output.

    ``max(repeatability, SOLVER_ERROR_FACTOR * tolerance * scale, ROUNDING * scale)``: the
    largest trial-to-trial difference measured, the error a solver with relative tolerance
    ``tolerance`` may leave on outputs of size ``scale``, and their rounding.
    """
    solver = SOLVER_ERROR_FACTOR * float(tolerance) * scale if tolerance else 0.0
    return max(float(repeatability), solver, ROUNDING * scale)


@dataclass(frozen=True)
class RelativeDegree:
    """Result of :func:`probe_relative_degree`.

    Attributes
    ----------
    degree : int or None
        First index ``i`` with ``|g_i| > threshold``; None when no Markov parameter is.
    markov : ndarray, shape (N + 1,)
        ``g_0, ..., g_N`` from an impulse at ``t = 0`` (``g_0`` the feedthrough).
    threshold : float
        ``SAFETY * 2 eps / amplitude``: the largest ``|g_i|`` the noise floor can explain.
    noise : float
        Noise floor ``eps`` of the probe trials.
    trials : int
        FMU trials used (3).
    """

    degree: int | None
    markov: np.ndarray
    threshold: float
    noise: float
    trials: int = 3

    @property
    def largest_below(self) -> float:
        """Largest ``|g_i|`` for ``i < degree`` (0 for ``degree = 0``): what was judged noise."""
        below = self.markov[: self.degree if self.degree is not None else self.markov.size]
        return float(np.max(np.abs(below))) if below.size else 0.0


def probe_relative_degree(plant: TrialPlant, n_samples: int, amplitude: float = 1.0,
                          tolerance: float | None = None) -> RelativeDegree:
    """Relative degree ``d`` from an impulse at ``t = 0``, read at the start of each step.

    Three trials of ``N + 1`` samples (free response twice, impulse once) give the Markov
    parameters ``g_0..g_N`` and the noise floor; ``d`` is the first ``i`` with
    ``|g_i| > SAFETY * 2 eps / amplitude``.

    Parameters
    ----------
    plant : TrialPlant
        The plant; must support ``sample="start"``.
    n_samples : int
        Trial length N (a response later than ``y(N)`` cannot be learned in the trial).
    amplitude : float
        Impulse size.
    tolerance : float, optional
        Relative tolerance of the plant's solver, if it integrates with one.
    """
    zeros = np.zeros(n_samples + 1)
    impulse = zeros.copy()
    impulse[0] = amplitude
    omega = plant.trial(zeros, zeros, k=-1, sample="start")
    omega_again = plant.trial(zeros, zeros, k=-1, sample="start")
    y = plant.trial(impulse, zeros, k=-1, sample="start")
    scale = float(max(np.max(np.abs(omega)), np.max(np.abs(y))))
    eps = noise_floor(float(np.max(np.abs(omega - omega_again))), tolerance, scale)
    markov = (y - omega) / amplitude
    threshold = SAFETY * 2.0 * eps / amplitude
    hits = np.flatnonzero(np.abs(markov) > threshold)
    return RelativeDegree(degree=int(hits[0]) if hits.size else None, markov=markov, threshold=threshold, noise=eps)


class AlignedPlant:
    """A plant's trials in the lifted alignment of relative degree ``d``.

    :meth:`trial` maps ``u(0..N-1)`` to ``y(d..N-1+d)``: for ``d = 0`` the output is read at the
    start of each step (the feedthrough instant), for ``d >= 1`` at the end, the trial running
    ``d - 1`` samples past the horizon with ``u = 0`` there (they do not reach ``y(d..N-1+d)``).

    Parameters
    ----------
    plant : TrialPlant
        The plant.
    degree : int
        Relative degree ``d >= 0``.
    """

    def __init__(self, plant: TrialPlant, degree: int) -> None:
        if degree < 0:
            raise ValueError(f"relative degree must be >= 0, got {degree}")
        self.plant = plant
        self.degree = int(degree)
        self.lag = max(self.degree - 1, 0)

    def run_length(self, n_samples: int) -> int:
        """Samples a trial runs on the plant for a horizon of ``n_samples`` (``N + max(d - 1, 0)``);
        a disturbance ``tau`` covers all of them."""
        return n_samples + self.lag

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int = 0) -> np.ndarray:
        """Run ``u(0..N-1)`` (``tau`` of :meth:`run_length` samples, zeros when None); return ``y(d..N-1+d)``."""
        u = np.asarray(u, dtype=float)
        if tau is not None and np.asarray(tau).shape != (self.run_length(u.size),):
            raise ValueError(f"tau must have {self.run_length(u.size)} samples (the horizon {u.size} plus "
                             f"{self.lag} for relative degree {self.degree}), got shape {np.asarray(tau).shape}")
        if self.degree == 0:
            return self.plant.trial(u, tau, k, sample="start")
        if self.lag == 0:
            return self.plant.trial(u, tau, k)
        return self.plant.trial(np.concatenate([u, np.zeros(self.lag)]), tau, k)[self.lag:]


@dataclass(frozen=True)
class Identification:
    """Lifted model identified from impulse trials, with assumption checks.

    Attributes
    ----------
    H : ndarray, shape (N, N)
        Identified lifted matrix ``y_k = H u_k + omega`` in the alignment of ``relative_degree``
        (lower triangular for a causal plant).
    free_response : ndarray, shape (N,)
        Output ``y(d..N-1+d)`` with u = 0 and tau = 0 (``H0 x0`` for a linear plant).
    amplitude : float
        Size of the impulses and test inputs.
    h0 : float
        ``H[0, 0]``, the first Markov parameter that stands out of the noise: ``C Bu`` for
        ``d = 1``, the feedthrough ``D`` for ``d = 0``, ``C A^(d-1) Bu`` in general.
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
    relative_degree : int
        ``d``: ``e(t + d)`` is aligned with ``u(t)``.
    noise_floor : float
        Per-sample noise ``eps`` of a trial's output (:func:`noise_floor`).
    solver_tolerance : float or None
        Relative tolerance of the plant's solver used for the noise floor.
    superposition_threshold, prediction_threshold : float
        Largest relative errors the noise floor explains (``SAFETY`` times the worst case);
        the plant is linear when both errors stay below them.
    markov_below_degree : float
        Largest ``|g_i|``, ``i < d``, of the relative-degree probe (judged noise).
    markov_threshold : float
        Significance threshold on ``|g_i|`` of the probe.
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
    relative_degree: int = 1
    noise_floor: float = 0.0
    solver_tolerance: float | None = None
    superposition_threshold: float = 0.0
    prediction_threshold: float = 0.0
    markov_below_degree: float = 0.0
    markov_threshold: float = 0.0

    @property
    def repeatable(self) -> bool:
        """Assumption 1: identical trials give identical outputs."""
        return self.repeatability == 0.0

    @property
    def linear(self) -> bool:
        """True when superposition and prediction hold to within the noise floor (a linear plant)."""
        return (self.superposition_error <= self.superposition_threshold
                and self.prediction_error <= self.prediction_threshold)

    def summary(self) -> dict:
        """JSON-able checks (without the matrices); the keys are documented in the README."""
        d = self.relative_degree
        return {
            "N": int(self.H.shape[0]), "amplitude": self.amplitude, "relative_degree": d,
            "alignment": f"u(t) -> y(t+{d}): y_k = [y({d}), ..., y(N-1+{d})]",
            "first_markov": self.h0, "markov_below_degree_max_abs": self.markov_below_degree,
            "markov_threshold": self.markov_threshold, "noise_floor": self.noise_floor,
            "solver_tolerance": self.solver_tolerance, "repeatability_max_abs": self.repeatability,
            "repeatable": self.repeatable, "superposition_rel_error": self.superposition_error,
            "superposition_threshold": self.superposition_threshold,
            "prediction_rel_error": self.prediction_error, "prediction_threshold": self.prediction_threshold,
            "causality_rel_error": self.causality_error, "toeplitz_rel_error": self.toeplitz_error,
            "linear": self.linear,
            "lifted_model": "linear" if self.linear else (
                f"local linearisation: impulse responses of amplitude {self.amplitude:g} around u = 0"),
            "trials": self.trials,
        }


def _rel(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def _rel_bound(bound: float, den: np.ndarray) -> float:
    """A per-sample bound as a relative error of the same 2-norm as :func:`_rel`."""
    d = float(np.linalg.norm(den))
    return SAFETY * bound * math.sqrt(den.size) / d if d > 0 else math.inf


def identify(plant: TrialPlant, n_samples: int, amplitude: float = 1.0, seed: int = 0,
             tolerance: float | None = None) -> Identification:
    """Identify the relative degree, ``H`` and the free response of an FMU from ``N + 8`` trials.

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
    tolerance : float, optional
        Relative tolerance of the plant's solver (raises the noise floor).

    Raises
    ------
    NoResponseError
        If the output does not respond to the input within ``N + 1`` samples.
    """
    if n_samples < 1:
        raise ValueError(f"trial length must be >= 1, got {n_samples}")
    if not amplitude > 0:
        raise ValueError(f"identification amplitude must be > 0, got {amplitude}")
    probe = probe_relative_degree(plant, n_samples, amplitude, tolerance)
    if probe.degree is None:
        raise NoResponseError(
            f"the output does not respond to the input within the trial: after an impulse of {amplitude:g} at t = 0 "
            f"the largest change of y(0..{n_samples}) is {probe.largest_below * amplitude:.3g}, within the noise "
            f"floor ({probe.threshold * amplitude:.3g})")
    aligned = AlignedPlant(plant, probe.degree)
    zeros = np.zeros(aligned.run_length(n_samples))
    omega = aligned.trial(np.zeros(n_samples), zeros, k=-1)
    H = np.empty((n_samples, n_samples))
    impulse = np.zeros(n_samples)
    scale = float(np.max(np.abs(omega)))
    for j in range(n_samples):
        impulse[j] = amplitude
        y = aligned.trial(impulse, zeros, k=-1)
        scale = max(scale, float(np.max(np.abs(y))))
        H[:, j] = (y - omega) / amplitude
        impulse[j] = 0.0
    rng = np.random.default_rng(seed)
    u1, u2 = amplitude * rng.standard_normal((2, n_samples))
    y1 = aligned.trial(u1, zeros, k=-1)
    y1_again = aligned.trial(u1, zeros, k=-1)
    y2 = aligned.trial(u2, zeros, k=-1)
    y12 = aligned.trial(u1 + u2, zeros, k=-1)
    scale = max(scale, *(float(np.max(np.abs(v))) for v in (y1, y2, y12)))
    repeatability = float(np.max(np.abs(y1 - y1_again)))
    eps = max(noise_floor(repeatability, tolerance, scale), probe.noise)
    h_scale = float(np.max(np.abs(H))) or 1.0
    toeplitz = lifted_matrix(H[:, 0])
    return Identification(
        H=H, free_response=omega, amplitude=float(amplitude), h0=float(H[0, 0]),
        repeatability=repeatability,
        superposition_error=_rel(y12 - y1 - y2 + omega, y12 - omega),
        prediction_error=_rel(y1 - (H @ u1 + omega), y1 - omega),
        causality_error=float(np.max(np.abs(np.triu(H, 1)))) / h_scale,
        toeplitz_error=float(np.max(np.abs(H - toeplitz))) / h_scale,
        trials=n_samples + 5 + probe.trials, relative_degree=probe.degree, noise_floor=eps,
        solver_tolerance=tolerance,
        # four trials, each off by at most eps per sample
        superposition_threshold=_rel_bound(4.0 * eps, y12 - omega),
        # y1 and omega off by eps, and each column of H by 2 eps / amplitude times |u1_j|
        prediction_threshold=_rel_bound(2.0 * eps * (1.0 + float(np.sum(np.abs(u1))) / amplitude), y1 - omega),
        markov_below_degree=probe.largest_below, markov_threshold=probe.threshold,
    )
