"""Identify the lifted plant from the FMU itself, and check the paper's assumptions.

Relative degree first: a probe of three trials reads ``y(t)`` at the start of each step
(after ``u(t)`` is set, so a direct feedthrough shows) for an impulse at ``t = 0``; the
first Markov parameter ``g_i = (y_imp(i) - omega(i)) / amplitude`` that stands out of the
plant's noise floor gives the relative degree ``d`` (``g_0`` is the feedthrough ``D``,
``g_i = C A^(i-1) Bu``).  The lifted vectors are then aligned on it (:class:`AlignedPlant`):
``u_k = [u(0), ..., u(N-1)]`` and ``y_k = [y(d), ..., y(N-1+d)]``, so ``e(t+d, k)`` updates
``u(t, k)`` and ``H[i, j] = g_(d+i-j)`` has the non-zero ``g_d`` on its diagonal.  The
paper's case is ``d = 1`` (``y_k = [y(1), ..., y(N)]``, ``H[0, 0] = C Bu``).

In that alignment, a trial with u = 0 and zero disturbance gives the free response
``omega``; an impulse of size ``amplitude`` at sample 0 gives the Markov parameters
``h = (y(amplitude e_0) - omega) / amplitude``.  Further trials check the model:

- an impulse shifted to sample ``N // 2`` must give ``h`` delayed (time invariance,
  causality);
- two identical random trials (Assumption 1, repeatability), superposition of two
  random inputs, and the prediction ``H u + omega`` of a random input (linearity).

A plant that passes (linear and time invariant) gets the structured
:class:`~smcilc.cosim.ilc.lifted.ToeplitzOperator` from these ``3 + 7`` trials.  Any other plant
gets a dense H from ``N`` impulse trials (``3 + N + 5`` trials in all), column
``H[:, j] = (y(amplitude e_j) - omega) / amplitude``, refused with an
:class:`~smcilc.cosim.errors.InputError` above the dense-memory ceiling
(:func:`smcilc.cosim.ilc.lifted.check_dense_memory`).  Every threshold scales with the measured
noise floor (:func:`noise_floor`): the repeatability, the solver tolerance and the rounding
of the outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.lifted import (
    DenseOperator,
    LiftedOperator,
    ToeplitzOperator,
    as_lifted_operator,
    check_dense_memory,
)

STRUCTURES = ("auto", "toeplitz", "dense")
"""``lifted_model`` choices: auto (Toeplitz when the plant is linear and time invariant), or forced."""

ROUNDING = 1e4 * float(np.finfo(float).eps)
"""Rounding floor of a trial's output relative to its size (a few thousand ulps: N-step recursions)."""
SOLVER_ERROR_FACTOR = 10.0
"""Global error of an FMU's variable-step solver taken as this multiple of its relative tolerance."""
SAFETY = 2.0
"""Margin of every threshold over the worst-case effect of the noise floor."""
PROBE_TRIALS = 3
"""Trials of the relative-degree probe (free response twice, one impulse)."""


class TrialPlant(Protocol):
    """What identification and campaigns need of a plant: one trial from the initial state."""

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0,
              sample: str = "end") -> np.ndarray:
        """Apply ``u(0..N-1)`` (and ``tau``) from the initial state; return ``y(1..N)`` (``sample="end"``,
        read after each step) or ``y(0..N-1)`` (``sample="start"``, read after the inputs are set).

        ``k`` names the trial in error messages: a campaign trial number, or a label such as
        ``"identification trial 3 of 16"``.
        """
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
    """

    degree: int | None
    markov: np.ndarray
    threshold: float
    noise: float

    @property
    def largest_below(self) -> float:
        """Largest ``|g_i|`` for ``i < degree`` (0 for ``degree = 0``): what was judged noise."""
        below = self.markov[: self.degree if self.degree is not None else self.markov.size]
        return float(np.max(np.abs(below))) if below.size else 0.0


def probe_relative_degree(plant: TrialPlant, n_samples: int, amplitude: float = 1.0,
                          tolerance: float | None = None, labels: tuple[str, str, str] | None = None
                          ) -> RelativeDegree:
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
    labels : tuple of str, optional
        Names of the three trials in error messages.
    """
    zeros = np.zeros(n_samples + 1)
    impulse = zeros.copy()
    impulse[0] = amplitude
    names = labels or ("relative-degree probe 1 of 3", "relative-degree probe 2 of 3", "relative-degree probe 3 of 3")
    omega = plant.trial(zeros, zeros, k=names[0], sample="start")
    omega_again = plant.trial(zeros, zeros, k=names[1], sample="start")
    y = plant.trial(impulse, zeros, k=names[2], sample="start")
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

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0) -> np.ndarray:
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
    H : LiftedOperator
        Identified lifted matrix ``y_k = H u_k + omega`` in the alignment of ``relative_degree``:
        a :class:`~smcilc.cosim.ilc.lifted.ToeplitzOperator` (first column only) or a
        :class:`~smcilc.cosim.ilc.lifted.DenseOperator`; ``H @ v`` applies it.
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
        Largest response before its impulse, relative to ``max |H|``: above the diagonal of a
        dense H, before sample ``shift`` of the shifted impulse for a Toeplitz one.
    toeplitz_error : float
        Time invariance, relative to ``max |H|``: the largest deviation of a dense H from the
        Toeplitz matrix of its first column, or of the shifted impulse's response from ``h``
        delayed.
    trials : int
        FMU trials used.
    structure : str
        ``"toeplitz"`` or ``"dense"``, the kind of ``H`` (set from ``H``; a dense array is wrapped).
    structure_reason : str
        Why that structure was chosen.
    shift : int
        Sample of the shifted impulse (0 when N = 1).
    relative_degree : int
        ``d``: ``e(t + d)`` is aligned with ``u(t)``.
    noise_floor : float
        Per-sample noise ``eps`` of a trial's output (:func:`noise_floor`).
    solver_tolerance : float or None
        Relative tolerance of the plant's solver used for the noise floor.
    superposition_threshold, prediction_threshold : float
        Largest relative errors the noise floor explains (``SAFETY`` times the worst case).
    causality_threshold, toeplitz_threshold : float
        The same for ``causality_error`` and ``toeplitz_error``.
    markov_below_degree : float
        Largest ``|g_i|``, ``i < d``, of the relative-degree probe (judged noise).
    markov_threshold : float
        Significance threshold on ``|g_i|`` of the probe.
    declared_feedthrough : bool or None
        What the FMU's ModelStructure declares: the output depends directly on the input (True), not
        (False), or nothing declared (None).
    feedthrough_note : str
        Empty when the declaration agrees with the measured relative degree (or is absent), else what
        differs; the measured ``d`` is used.
    """

    H: LiftedOperator
    free_response: np.ndarray
    amplitude: float
    h0: float
    repeatability: float
    superposition_error: float
    prediction_error: float
    causality_error: float
    toeplitz_error: float
    trials: int
    structure: str = "dense"
    structure_reason: str = ""
    shift: int = 0
    relative_degree: int = 1
    noise_floor: float = 0.0
    solver_tolerance: float | None = None
    superposition_threshold: float = 0.0
    prediction_threshold: float = 0.0
    causality_threshold: float = 0.0
    toeplitz_threshold: float = 0.0
    markov_below_degree: float = 0.0
    markov_threshold: float = 0.0
    declared_feedthrough: bool | None = None
    feedthrough_note: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "H", as_lifted_operator(self.H))  # a dense array given by a caller is wrapped
        object.__setattr__(self, "structure", self.H.kind)

    @property
    def repeatable(self) -> bool:
        """Assumption 1: identical trials give identical outputs."""
        return self.repeatability == 0.0

    @property
    def linear(self) -> bool:
        """True when superposition and prediction hold to within the noise floor (a linear plant)."""
        return (self.superposition_error <= self.superposition_threshold
                and self.prediction_error <= self.prediction_threshold)

    @property
    def time_invariant(self) -> bool:
        """True when shifted impulses give shifted responses (and nothing before them) to within the noise floor."""
        return self.toeplitz_error <= self.toeplitz_threshold and self.causality_error <= self.causality_threshold

    def summary(self) -> dict:
        """JSON-able checks (without the matrices); the keys are documented in the README."""
        d = self.relative_degree
        return {
            "N": int(self.H.n), "structure": self.structure, "structure_reason": self.structure_reason,
            "H_bytes": int(self.H.nbytes), "shift_sample": self.shift, "amplitude": self.amplitude,
            "relative_degree": d, "alignment": f"u(t) -> y(t+{d}): y_k = [y({d}), ..., y(N-1+{d})]",
            "first_markov": self.h0, "markov_below_degree_max_abs": self.markov_below_degree,
            "markov_threshold": self.markov_threshold, "declared_feedthrough": self.declared_feedthrough,
            "feedthrough_note": self.feedthrough_note, "noise_floor": self.noise_floor,
            "solver_tolerance": self.solver_tolerance, "repeatability_max_abs": self.repeatability,
            "repeatable": self.repeatable, "superposition_rel_error": self.superposition_error,
            "superposition_threshold": self.superposition_threshold,
            "prediction_rel_error": self.prediction_error, "prediction_threshold": self.prediction_threshold,
            "causality_rel_error": self.causality_error, "causality_threshold": self.causality_threshold,
            "toeplitz_rel_error": self.toeplitz_error, "toeplitz_threshold": self.toeplitz_threshold,
            "linear": self.linear, "time_invariant": self.time_invariant,
            "H_label": "linear" if self.linear else (
                f"local linearisation: impulse responses of amplitude {self.amplitude:g} around u = 0"),
            "trials": self.trials,
        }


def _rel(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def _rel_bound(bound: float, den: np.ndarray) -> float:
    """A per-sample bound as a relative error of the same 2-norm as :func:`_rel`, times ``SAFETY``."""
    d = float(np.linalg.norm(den))
    return SAFETY * bound * math.sqrt(den.size) / d if d > 0 else math.inf


def _feedthrough_note(declared: bool | None, probe: RelativeDegree) -> str:
    """What differs between a ModelStructure declaration and the measured relative degree ('' if nothing)."""
    g0, threshold = float(probe.markov[0]), probe.threshold
    if declared is True and probe.degree != 0:
        return (f"ModelStructure declares that the output depends directly on the input, but y(t) did not move with "
                f"u(t) beyond the noise (|g_0| = {abs(g0):.3g} <= {threshold:.3g}): relative degree "
                f"{probe.degree} measured and used")
    if declared is False and probe.degree == 0:
        return (f"ModelStructure declares no direct dependency of the output on the input, but y(t) moved with u(t) "
                f"(g_0 = {g0:.3g} > {threshold:.3g}): relative degree 0 measured and used")
    return ""


def identify(plant: TrialPlant, n_samples: int, amplitude: float = 1.0, seed: int = 0,
             structure: str = "auto", tolerance: float | None = None,
             declared_feedthrough: bool | None = None) -> Identification:
    """Identify the relative degree, ``H`` and the free response of an FMU (10 trials if LTI, else ``N + 8``).

    Parameters
    ----------
    plant : TrialPlant
        The plant, e.g. an FMU opened by :class:`smcilc.cosim.fmi.plant.FmuPlant`.
    n_samples : int
        Trial length N.
    amplitude : float
        Impulse and test-input size; choose it in the plant's operating range
        (for a nonlinear plant H is the response to impulses of this size).
    seed : int
        Seed of the random test inputs.
    structure : {"auto", "toeplitz", "dense"}
        ``"auto"``: Toeplitz when the plant is linear and time invariant, dense otherwise;
        ``"toeplitz"`` keeps the first impulse response whatever the checks say (an LTI
        approximation; the checks are still recorded); ``"dense"`` always identifies every column.
    tolerance : float, optional
        Relative tolerance of the plant's solver (raises the noise floor).
    declared_feedthrough : bool, optional
        The ModelStructure's declaration (``FmuInfo.feedthrough``), checked against the measured degree.

    Raises
    ------
    NoResponseError
        If the output does not respond to the input within ``N + 1`` samples.
    InputError
        If a dense H is needed and exceeds the dense-memory ceiling (before any impulse trial
        beyond the first two is run).
    """
    if n_samples < 1:
        raise ValueError(f"trial length must be >= 1, got {n_samples}")
    if not amplitude > 0:
        raise ValueError(f"identification amplitude must be > 0, got {amplitude}")
    if structure not in STRUCTURES:
        raise ValueError(f"lifted model structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    if structure == "dense":
        check_dense_memory(n_samples, "lifted_model = 'dense'")
    n = n_samples
    shift = n // 2
    dense_trials, lti_trials = PROBE_TRIALS + n + 5, PROBE_TRIALS + (7 if shift else 6)
    plan = {"done": 0, "total": dense_trials if structure == "dense" else lti_trials}

    def label() -> str:
        plan["done"] += 1
        return f"identification trial {plan['done']} of {plan['total']}"

    probe = probe_relative_degree(plant, n, amplitude, tolerance, labels=(label(), label(), label()))
    if probe.degree is None:
        raise NoResponseError(
            f"the output does not respond to the input within the trial: after an impulse of {amplitude:g} at t = 0 "
            f"the largest change of y(0..{n}) is {probe.largest_below * amplitude:.3g}, within the noise "
            f"floor ({probe.threshold * amplitude:.3g})")
    aligned = AlignedPlant(plant, probe.degree)
    zeros_run = np.zeros(aligned.run_length(n))

    def run(u: np.ndarray) -> np.ndarray:
        return aligned.trial(u, zeros_run, k=label())

    zeros = np.zeros(n)
    omega = run(zeros)

    def impulse_response(j: int) -> np.ndarray:
        impulse = np.zeros(n)
        impulse[j] = amplitude
        y = run(impulse)
        scale[0] = max(scale[0], float(np.max(np.abs(y))))
        return (y - omega) / amplitude

    scale = [float(np.max(np.abs(omega)))]  # largest |y| of the trials, for the noise floor
    h = impulse_response(0)
    shifted = impulse_response(shift) if shift else h
    rng = np.random.default_rng(seed)
    u1, u2 = amplitude * rng.standard_normal((2, n))
    y1 = run(u1)
    y1_again = run(u1)
    y2 = run(u2)
    y12 = run(u1 + u2)
    repeatability = float(np.max(np.abs(y1 - y1_again)))
    y_max = max(scale[0], *(float(np.max(np.abs(v))) for v in (y1, y2, y12)))
    eps = max(noise_floor(repeatability, tolerance, y_max), probe.noise)
    superposition = _rel(y12 - y1 - y2 + omega, y12 - omega)
    superposition_threshold = _rel_bound(4.0 * eps, y12 - omega)  # four trials, each off by at most eps
    h_max = float(np.max(np.abs(np.concatenate([h, shifted])))) or 1.0
    causality = float(np.max(np.abs(shifted[:shift]), initial=0.0)) / h_max
    toeplitz = float(np.max(np.abs(shifted[shift:] - h[: n - shift]))) / h_max
    # an impulse response is off by 2 eps / amplitude (two trials), a difference of two by twice that
    causality_threshold, toeplitz_threshold = (SAFETY * c * eps / (amplitude * h_max) for c in (2.0, 4.0))
    lti = (superposition <= superposition_threshold and causality <= causality_threshold
           and toeplitz <= toeplitz_threshold)
    if structure == "toeplitz" or (structure == "auto" and lti):
        H: LiftedOperator = ToeplitzOperator(h)
        trials = lti_trials
        reason = ("linear and time invariant: Markov parameters from one impulse" if lti else
                  "lifted_model = 'toeplitz' (forced): the first impulse response as an LTI approximation")
    else:
        failed = "linearity" if superposition > superposition_threshold else "time-invariance"
        checks = (f"superposition error {superposition:.2g}, shifted-impulse error {toeplitz:.2g}, "
                  f"response before the impulse {causality:.2g}")
        reason = ("lifted_model = 'dense'" if structure == "dense" else
                  f"{failed} test failed ({checks}): every column from an impulse")
        check_dense_memory(n, f"the plant failed the {failed} test ({checks}), so H",
                           remedy="set [plant] lifted_model = \"toeplitz\" to use its impulse response as an "
                           "LTI approximation")
        plan["total"] = dense_trials
        columns = np.empty((n, n))
        columns[:, 0] = h
        columns[:, shift] = shifted
        for j in range(1, n):
            if j != shift:
                columns[:, j] = impulse_response(j)
        H = DenseOperator(columns, copy=False)
        h_max = H.max_abs() or 1.0
        causality = toeplitz = 0.0
        for j in range(1, n):  # column by column: no second N x N temporary
            causality = max(causality, float(np.max(np.abs(columns[:j, j]))))
            toeplitz = max(toeplitz, float(np.max(np.abs(columns[j:, j] - h[: n - j]))))
        causality, toeplitz = causality / h_max, toeplitz / h_max
        eps = max(eps, noise_floor(repeatability, tolerance, scale[0]))
        causality_threshold, toeplitz_threshold = (SAFETY * c * eps / (amplitude * h_max) for c in (2.0, 4.0))
        trials = dense_trials
    return Identification(
        H=H, free_response=omega, amplitude=float(amplitude), h0=float(h[0]), repeatability=repeatability,
        superposition_error=superposition, prediction_error=_rel(y1 - (H @ u1 + omega), y1 - omega),
        causality_error=causality, toeplitz_error=toeplitz, trials=trials, structure_reason=reason, shift=shift,
        relative_degree=probe.degree, noise_floor=eps, solver_tolerance=tolerance,
        superposition_threshold=superposition_threshold,
        # y1 and omega off by eps, and each column of H by 2 eps / amplitude times |u1_j|
        prediction_threshold=_rel_bound(2.0 * eps * (1.0 + float(np.sum(np.abs(u1))) / amplitude), y1 - omega),
        causality_threshold=causality_threshold, toeplitz_threshold=toeplitz_threshold,
        markov_below_degree=probe.largest_below, markov_threshold=probe.threshold,
        declared_feedthrough=declared_feedthrough, feedthrough_note=_feedthrough_note(declared_feedthrough, probe),
    )
