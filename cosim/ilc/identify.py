"""Identify the lifted plant from the FMU itself, and check the paper's assumptions.

Relative degree first: a probe of three trials reads ``y(t)`` at the start of each step
(after ``u(t)`` is set, so a direct feedthrough shows) for an impulse at ``t = 0``; the
first Markov parameter ``g_i = (y_imp(i) - omega(i)) / amplitude`` that stands out of the
plant's noise floor gives the relative degree ``d`` (``g_0`` is the feedthrough ``D``,
``g_i = C A^(i-1) Bu``).  The lifted vectors are then aligned on it (:class:`AlignedPlant`):
``u_k = [u(0), ..., u(N-1)]`` and ``y_k = [y(d), ..., y(N-1+d)]``, so ``e(t+d, k)`` updates
``u(t, k)`` and ``H[i, j] = g_(d+i-j)`` has the non-zero ``g_d`` on its diagonal.  The
paper's case is ``d = 1`` (``y_k = [y(1), ..., y(N)]``, ``H[0, 0] = C Bu``).

The amplitude is given, or chosen (``"auto"``, :mod:`smcilc.cosim.ilc.amplitude`): from the input's
declared nominal, range and start, grown tenfold until the probe's response stands ``1 / NOISE_FRACTION``
times above the measured noise floor, shrunk tenfold while the superposition test fails.

In that alignment, a trial with u = 0 and zero disturbance gives the free response
``omega``; an impulse of size ``amplitude`` at sample 0 gives the Markov parameters
``h = (y(amplitude e_0) - omega) / amplitude``.  Further trials check the model:

- an impulse shifted to sample ``N // 2`` must give ``h`` delayed (time invariance,
  causality);
- two identical random trials (Assumption 1, repeatability), superposition of two
  random inputs at the amplitude and at a tenth of it, and the prediction ``H u + omega``
  of a random input (linearity).

A plant that passes (linear and time invariant) gets the structured
:class:`~smcilc.cosim.ilc.lifted.ToeplitzOperator` from these ``3 + 10`` trials.  Any other plant
gets a dense H from ``N`` impulse trials (``3 + N + 8`` trials in all), column
``H[:, j] = (y(amplitude e_j) - omega) / amplitude``, refused with an
:class:`~smcilc.cosim.errors.InputError` above the dense-memory ceiling
(:func:`smcilc.cosim.ilc.lifted.check_dense_memory`).  Every threshold scales with the measured
noise floor (:mod:`smcilc.cosim.ilc.noise`: repeatability, the superposition residual at the smaller
amplitude, rounding of the output's variation, and for model exchange the solver's tolerance).

Two more comparisons guard against an FMU the tool reads wrongly:

- **reads that perturb**: the probe's start-of-step trial must equal the same impulse read only at the end
  of each step (``y(t)`` read at the start of step ``t`` versus at the end of step ``t - 1``, corrected by
  the feedthrough ``g_0``); a difference beyond the floor means a read between setting the inputs and the
  step changes the trajectory (seen on Dymola exports): the Markov parameters from ``g_1`` on are then taken
  from end-of-step trials only (``g_0`` from the probes' first sample, read before any step);
- **stepping self-check**: the first end-of-step impulse trial against a plain fmpy stepping of a fresh
  instance (``plant.plain_trial``: default arguments, reads at the end only), which shares none of the
  adapter's restart, rollback flag or trial loop.  A difference is recorded and warned about.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.amplitude import AUTO, MAX_GROWTH, MAX_SHRINK, InputRange
from smcilc.cosim.ilc.lifted import (
    DenseOperator,
    LiftedOperator,
    ToeplitzOperator,
    as_lifted_operator,
    check_dense_memory,
)
from smcilc.cosim.ilc.noise import (
    NOISE_FRACTION,
    SECOND_AMPLITUDE_RATIO,
    NoiseFloor,
    OutputRange,
    rounding,
    solver_error,
    superposition_noise,
)

STRUCTURES = ("auto", "toeplitz", "dense")
"""``lifted_model`` choices: auto (Toeplitz when the plant is linear and time invariant), or forced."""

SAFETY = 2.0
"""Margin of every threshold over the worst-case effect of the noise floor."""
PROBE_TRIALS = 3
"""Trials of the relative-degree probe (free response twice, one impulse)."""
BLOCK_TRIALS = 10
"""Trials that identify and check a Toeplitz H (free response, impulse, shifted impulse, 4 random at the
amplitude, 3 at the second amplitude); one fewer for N = 1 (no shifted impulse)."""


class TrialPlant(Protocol):
    """What identification and campaigns need of a plant: one trial from the initial state."""

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0,
              sample: str = "end") -> np.ndarray:
        """Apply ``u(0..N-1)`` (and ``tau``) from the initial state; return ``y(1..N)`` (``sample="end"``,
        read after each step) or ``y(0..N-1)`` (``sample="start"``, read after the inputs are set).

        ``k`` names the trial in error messages: a campaign trial number, or a label such as
        ``"identification trial 3 of 16"``.

        A plant may also offer ``plain_trial(u, tau) -> y(1..N)``: the same trial stepped independently
        (a fresh instance, plain fmpy calls), for the stepping self-check.
        """
        ...


class NoResponseError(InputError):
    """The chosen output does not respond to the chosen input within the trial (beyond the noise floor).

    ``constant`` is True when the output was bit-identical to the free response at every amplitude tried.
    """

    def __init__(self, message: str, constant: bool = False) -> None:
        super().__init__(message)
        self.constant = constant


@dataclass(frozen=True)
class RelativeDegree:
    """Result of the relative-degree probe.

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
    amplitude : float
        The impulse of ``markov`` (the last one tried).
    tried : tuple of (float, float, float)
        ``(amplitude, largest |y - omega|, noise floor)`` of every impulse probed.
    floor : NoiseFloor
        The probe's floor and its terms.
    free, impulse : ndarray, shape (N + 1,)
        The start-of-step free response and impulse trial at ``amplitude``.
    """

    degree: int | None
    markov: np.ndarray
    threshold: float
    noise: float
    amplitude: float = 1.0
    tried: tuple = ()
    floor: NoiseFloor = field(default_factory=NoiseFloor)
    free: np.ndarray | None = None
    impulse: np.ndarray | None = None

    @property
    def largest_below(self) -> float:
        """Largest ``|g_i|`` for ``i < degree`` (0 for ``degree = 0``): what was judged noise."""
        below = self.markov[: self.degree if self.degree is not None else self.markov.size]
        return float(np.max(np.abs(below))) if below.size else 0.0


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

    def raw_trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0) -> np.ndarray:
        """The whole trial behind :meth:`trial`: ``y(d..N-1+d)`` for ``d = 0``, ``y(1..N+lag)`` otherwise."""
        u = np.asarray(u, dtype=float)
        if tau is not None and np.asarray(tau).shape != (self.run_length(u.size),):
            raise ValueError(f"tau must have {self.run_length(u.size)} samples (the horizon {u.size} plus "
                             f"{self.lag} for relative degree {self.degree}), got shape {np.asarray(tau).shape}")
        if self.degree == 0:
            return self.plant.trial(u, tau, k, sample="start")
        if self.lag == 0:
            return self.plant.trial(u, tau, k)
        return self.plant.trial(np.concatenate([u, np.zeros(self.lag)]), tau, k)

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0) -> np.ndarray:
        """Run ``u(0..N-1)`` (``tau`` of :meth:`run_length` samples, zeros when None); return ``y(d..N-1+d)``."""
        return self.raw_trial(u, tau, k)[self.lag:]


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
        Per-sample noise ``eps`` of a trial's output (:class:`~smcilc.cosim.ilc.noise.NoiseFloor`).
    solver_tolerance : float or None
        Relative tolerance of the solver the tool integrates the plant with (model exchange), used for the floor.
    superposition_threshold, prediction_threshold : float
        Largest relative errors the noise floor explains (``SAFETY`` times the worst case).
    causality_threshold, toeplitz_threshold : float
        The same for ``causality_error`` and ``toeplitz_error``.
    markov_below_degree : float
        Largest ``|g_i|``, ``i < d``, of the relative-degree probe (judged noise).
    markov_threshold : float
        Significance threshold on ``|g_i|`` at the final noise floor.
    declared_feedthrough : bool or None
        What the FMU's ModelStructure declares: the output depends directly on the input (True), not
        (False), or nothing declared (None).
    feedthrough_note : str
        Empty when the declaration agrees with the measured relative degree (or is absent), else what
        differs; the measured ``d`` is used.
    amplitude_source : str
        How ``amplitude`` was chosen (explicit, or the automatic choice and why).
    amplitudes_tried : tuple of float
        Every impulse amplitude the probe and the shrinking tried, in order.
    superposition_error_low : float
        The superposition error at the second amplitude ``amplitude / SECOND_AMPLITUDE_RATIO``.
    noise : dict
        The noise floor's terms (:meth:`NoiseFloor.to_dict`) and a sentence saying what set it.
    reads : dict
        The start-of-step versus end-of-step comparison: ``perturb`` (True, False, or None when not made),
        ``max_abs_difference``, ``allowance``, ``note``.
    stepping_check : dict
        The stepping self-check: ``status`` (``"agrees"``, ``"differs"`` or ``"not run"``),
        ``max_abs_difference``, ``allowance``, ``note``.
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
    amplitude_source: str = "explicit"
    amplitudes_tried: tuple = ()
    superposition_error_low: float = math.nan
    noise: dict = field(default_factory=dict)
    reads: dict = field(default_factory=dict)
    stepping_check: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "H", as_lifted_operator(self.H))  # a dense array given by a caller is wrapped
        object.__setattr__(self, "structure", self.H.kind)
        object.__setattr__(self, "amplitudes_tried", tuple(float(a) for a in self.amplitudes_tried))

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

    @property
    def stepping_warning(self) -> str:
        """The one-line warning of a stepping self-check that differs ('' otherwise)."""
        check = self.stepping_check
        if check.get("status") != "differs":
            return ""
        return (f"stepping self-check: identification's first trial differs from a fresh instance stepped by plain "
                f"fmpy by {check['max_abs_difference']:.3g} (allowed {check['allowance']:.3g}): the plant the "
                f"tool sees is not the FMU's; {check['note']}")

    def summary(self) -> dict:
        """JSON-able checks (without the matrices); the keys are documented in the README."""
        d = self.relative_degree
        return {
            "N": int(self.H.n), "structure": self.structure, "structure_reason": self.structure_reason,
            "H_bytes": int(self.H.nbytes), "shift_sample": self.shift, "amplitude": self.amplitude,
            "amplitude_source": self.amplitude_source, "amplitudes_tried": list(self.amplitudes_tried),
            "relative_degree": d, "alignment": f"u(t) -> y(t+{d}): y_k = [y({d}), ..., y(N-1+{d})]",
            "first_markov": self.h0, "markov_below_degree_max_abs": self.markov_below_degree,
            "markov_threshold": self.markov_threshold, "declared_feedthrough": self.declared_feedthrough,
            "feedthrough_note": self.feedthrough_note, "noise_floor": self.noise_floor, "noise": self.noise,
            "solver_tolerance": self.solver_tolerance, "repeatability_max_abs": self.repeatability,
            "repeatable": self.repeatable, "superposition_rel_error": self.superposition_error,
            "superposition_rel_error_low_amplitude": self.superposition_error_low,
            "superposition_threshold": self.superposition_threshold,
            "prediction_rel_error": self.prediction_error, "prediction_threshold": self.prediction_threshold,
            "causality_rel_error": self.causality_error, "causality_threshold": self.causality_threshold,
            "toeplitz_rel_error": self.toeplitz_error, "toeplitz_threshold": self.toeplitz_threshold,
            "linear": self.linear, "time_invariant": self.time_invariant,
            "H_label": "linear" if self.linear else (
                f"local linearisation: impulse responses of amplitude {self.amplitude:g} around u = 0"),
            "reads": self.reads, "stepping_check": self.stepping_check, "stepping_warning": self.stepping_warning,
            "trials": self.trials,
        }


def _rel(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def _rel_bound(bound: float, den: np.ndarray) -> float:
    """A per-sample bound as a relative error of the same 2-norm as :func:`_rel`, times ``SAFETY``."""
    d = float(np.linalg.norm(den))
    return SAFETY * bound * math.sqrt(den.size) / d if d > 0 else math.inf


def _largest(v: np.ndarray) -> float:
    return float(np.max(np.abs(v), initial=0.0))


def _feedthrough_note(declared: bool | None, degree: int, g0: float, threshold: float) -> str:
    """What differs between a ModelStructure declaration and the measured relative degree ('' if nothing)."""
    if declared is True and degree != 0:
        return (f"ModelStructure declares that the output depends directly on the input, but y(t) did not move with "
                f"u(t) beyond the noise (|g_0| = {abs(g0):.3g} <= {threshold:.3g}): relative degree "
                f"{degree} measured and used")
    if declared is False and degree == 0:
        return (f"ModelStructure declares no direct dependency of the output on the input, but y(t) moved with u(t) "
                f"(g_0 = {g0:.3g} > {threshold:.3g}): relative degree 0 measured and used")
    return ""


class _Session:
    """The trials of one identification: labels, the output's range and the identical-trial differences."""

    def __init__(self, plant: TrialPlant, n: int, tolerance: float | None, total: int) -> None:
        self.plant, self.n, self.tolerance = plant, n, tolerance
        self.done, self.total = 0, total
        self.output = OutputRange()
        self.pairs: list[float] = []

    def label(self) -> str:
        self.done += 1
        self.total = max(self.total, self.done)
        return f"identification trial {self.done} of {self.total}"

    def plan(self, more: int) -> None:
        """``more`` trials beyond the current plan are needed."""
        self.total = max(self.total, self.done) + more

    def run(self, u: np.ndarray, sample: str = "end") -> np.ndarray:
        return self.output.observe(self.plant.trial(u, np.zeros(u.size), k=self.label(), sample=sample))

    def aligned(self, aligned: AlignedPlant, u: np.ndarray) -> np.ndarray:
        """The raw trial behind an aligned one (``y(1..N+lag)``, or ``y(0..N-1)`` for d = 0)."""
        return self.output.observe(aligned.raw_trial(u, np.zeros(aligned.run_length(u.size)), k=self.label()))

    def repeat(self, a: np.ndarray, b: np.ndarray) -> None:
        self.pairs.append(_largest(a - b))

    def floor(self, response: float, superposition: tuple[float, str] = (0.0, "")) -> NoiseFloor:
        return NoiseFloor(repeatability=max(self.pairs, default=0.0), superposition=superposition[0],
                          rounding=rounding(self.output.variation, self.output.peak),
                          solver=solver_error(self.tolerance, response), repeats=len(self.pairs),
                          variation=self.output.variation, peak=self.output.peak, note=superposition[1])


def _probe(s: _Session, amplitude: float, auto: bool, span: InputRange) -> RelativeDegree:
    """Start-of-step probe: free response twice, then impulses grown (auto) until the response stands out."""
    zeros = np.zeros(s.n + 1)
    free = s.run(zeros, "start")
    s.repeat(free, s.run(zeros, "start"))
    tried: list[tuple[float, float, float]] = []
    runs: list[tuple[float, np.ndarray, NoiseFloor]] = []
    a = amplitude
    while True:
        impulse = zeros.copy()
        impulse[0] = a
        y = s.run(impulse, "start")
        response = _largest(y - free)
        floor = s.floor(response)
        tried.append((a, response, floor.value))
        runs.append((a, y, floor))
        if len(tried) >= 2 and response > 0 and tried[-2][1] > 0:
            ratio, before = response / floor.value, tried[-2][1] / tried[-2][2]
            if ratio < 2.0 * before:  # the floor grows with the response (a solver): a larger impulse does not help
                a, y, floor = runs[-2]
                break
        if not auto or response * NOISE_FRACTION >= floor.value or len(tried) > MAX_GROWTH:
            break
        bigger = span.grown(a)
        if bigger is None:
            break
        s.plan(1)
        a = bigger
    markov = (y - free) / a
    threshold = SAFETY * 2.0 * floor.value / a
    hits = np.flatnonzero(np.abs(markov) > threshold)
    return RelativeDegree(degree=int(hits[0]) if hits.size else None, markov=markov, threshold=threshold,
                          noise=floor.value, amplitude=a, tried=tuple(tried), floor=floor, free=free, impulse=y)


def _no_response(s: _Session, probe: RelativeDegree, span: InputRange, auto: bool, how: str) -> NoResponseError:
    """The refusal, with what was tried and what to do next; an output identical at two amplitudes is constant."""
    n, tried = s.n, list(probe.tried)
    if len(tried) < 2:  # "constant whatever the input" needs a second amplitude
        a = probe.amplitude
        second = a * 10.0 if a * 10.0 <= span.ceiling else a / 10.0
        impulse = np.zeros(n + 1)
        impulse[0] = second
        s.plan(1)
        y = s.run(impulse, "start")
        tried.append((second, _largest(y - probe.free), s.floor(_largest(y - probe.free)).value))
    amplitudes = " and ".join(f"{a:g}" for a, _, _ in tried) if len(tried) <= 3 else \
        f"{tried[0][0]:g} to {tried[-1][0]:g} ({len(tried)} amplitudes)"
    if all(r == 0.0 for _, r, _ in tried):
        free = probe.free
        level = f" (y = {free[0]:.6g} throughout)" if np.all(free == free[0]) else ""
        return NoResponseError(
            f"the output is the same whatever the input: impulses of {amplitudes} at t = 0 leave y(0..{n}) "
            f"bit-identical to the free response{level}; choose an output that depends on the input, or a longer "
            f"horizon if its response starts after y({n})", constant=True)
    steps = []
    if auto:
        a, response, floor_value = max(tried, key=lambda t: t[1] / t[2] if t[2] > 0 else math.inf)
        if span.grown(tried[-1][0]) is None:
            steps.append(f"the declared range {span.describe_range()} allows no larger impulse")
        else:
            steps.append("a larger identification_amplitude")
    else:
        a, response, floor_value = tried[0]
        bigger = [t for t in tried[1:] if t[0] > a and t[1] > SAFETY * 2.0 * t[2]]
        steps.append(f"identification_amplitude = {bigger[0][0]:g} (that impulse stands out of the noise)" if bigger
                     else f"a larger identification_amplitude (or \"auto\"), within the declared range "
                          f"{span.describe_range()}")
    steps += ["another output", f"a longer horizon (a response that starts after y({n}) is not seen)"]
    return NoResponseError(
        f"the output does not respond to the input within the trial: impulses of {amplitudes} at t = 0 ({how}) "
        f"move y(0..{n}) by at most {response:.3g} (at amplitude {a:g}), within the noise floor's reach "
        f"({SAFETY * 2.0 * floor_value:.3g} = {SAFETY:g} x 2 x the floor {probe.floor.describe()}); "
        f"next: {'; or '.join(steps)}")


@dataclass
class _Block:
    """The trials of a Toeplitz identification at one amplitude (and its tenth)."""

    aligned: AlignedPlant
    amplitude: float
    omega_raw: np.ndarray
    omega: np.ndarray
    impulse_raw: np.ndarray
    h: np.ndarray
    shifted: np.ndarray
    u1: np.ndarray
    y1: np.ndarray
    y12: np.ndarray
    residual: np.ndarray
    residual_low: np.ndarray
    response_low: np.ndarray
    response: float


def _block(s: _Session, degree: int, a: float, draws: np.ndarray, omega_raw: np.ndarray | None) -> _Block:
    """Free response (unless known), impulse, shifted impulse, superposition at ``a`` and ``a / 10``."""
    n, shift = s.n, s.n // 2
    aligned = AlignedPlant(s.plant, degree)
    lag = aligned.lag
    if omega_raw is None:
        omega_raw = s.aligned(aligned, np.zeros(n))
    omega = omega_raw[lag:]

    def impulse(j: int) -> tuple[np.ndarray, np.ndarray]:
        u = np.zeros(n)
        u[j] = a
        raw = s.aligned(aligned, u)
        return raw, (raw[lag:] - omega) / a

    impulse_raw, h = impulse(0)
    shifted_raw, shifted = impulse(shift) if shift else (impulse_raw, h)
    u1, u2 = a * draws
    y1 = s.aligned(aligned, u1)[lag:]
    s.repeat(y1, s.aligned(aligned, u1)[lag:])
    y2 = s.aligned(aligned, u2)[lag:]
    y12 = s.aligned(aligned, u1 + u2)[lag:]
    b = a / SECOND_AMPLITUDE_RATIO
    y1b, y2b, y12b = (s.aligned(aligned, b * v)[lag:] for v in (draws[0], draws[1], draws[0] + draws[1]))
    response = max(_largest(v - omega) for v in (impulse_raw[lag:], shifted_raw[lag:], y1, y2, y12))
    return _Block(aligned=aligned, amplitude=a, omega_raw=omega_raw, omega=omega, impulse_raw=impulse_raw, h=h,
                  shifted=shifted, u1=u1, y1=y1, y12=y12, residual=y12 - y1 - y2 + omega,
                  residual_low=y12b - y1b - y2b + omega, response_low=y12b - omega, response=response)


def _superposition(s: _Session, blk: _Block) -> tuple[NoiseFloor, float, float, float]:
    """The floor with its superposition term, the superposition errors at both amplitudes and the threshold.

    Linear when the residual at the amplitude stays within ``SAFETY`` times the worst case of the other
    terms, or grows from the smaller amplitude no faster than in proportion to it (noise): a quadratic or
    cubic nonlinearity grows 100 or 1000 times over a tenfold amplitude.
    """
    ratio = SECOND_AMPLITUDE_RATIO
    floor = s.floor(blk.response, superposition_noise(blk.residual_low, blk.response_low, ratio))
    error, error_low = _rel(blk.residual, blk.y12 - blk.omega), _rel(blk.residual_low, blk.response_low)
    others = max(floor.repeatability, floor.rounding, floor.solver)
    threshold = _rel_bound(4.0 * others, blk.y12 - blk.omega)
    if floor.superposition > 0.0:
        threshold = max(threshold, SAFETY * ratio * _rel(blk.residual_low, blk.y12 - blk.omega))
    return floor, error, error_low, threshold


def _compare_reads(probe: RelativeDegree, impulse_end: np.ndarray, free_end: np.ndarray | None,
                   eps: float) -> dict:
    """Start-of-step probe trials against the same trials read at the end of each step (module docstring)."""
    n = probe.impulse.size - 1
    expected = impulse_end[:n].copy()
    expected[0] -= probe.markov[0] * probe.amplitude  # y(1) at the end of step 0 still holds D u(0)
    diff = _largest(probe.impulse[1:] - expected)
    if free_end is not None:
        diff = max(diff, _largest(probe.free[1:] - free_end[:n]))
    allowance = SAFETY * 4.0 * eps  # two readings off by eps each, and g_0 * amplitude off by 2 eps
    return {"perturb": bool(diff > allowance), "max_abs_difference": diff, "allowance": allowance}


def _stepping_check(plant: TrialPlant, u: np.ndarray, y: np.ndarray, eps: float) -> dict:
    """The first end-of-step trial ``y`` (input ``u``) against plain fmpy stepping of a fresh instance."""
    plain = getattr(plant, "plain_trial", None)
    if plain is None:
        return {"status": "not run", "note": "the plant offers no independent stepping (not an FMU co-simulation)"}
    reference = plain(u, np.zeros(u.size))
    if isinstance(reference, str):  # the adapter says why it cannot run one
        return {"status": "not run", "note": reference}
    diff, allowance = _largest(np.asarray(reference) - y), SAFETY * 2.0 * eps
    ok = diff <= allowance
    return {"status": "agrees" if ok else "differs", "max_abs_difference": diff, "allowance": allowance,
            "note": ("the same impulse trial, read at the end of each step, on a fresh instance stepped with default "
                     "arguments" if ok else "check the restart and rollback notes of the plant, or report the FMU")}


def _adjust(s: _Session, span: InputRange, draws: np.ndarray, tried: list[float], how: str, state: tuple
            ) -> tuple:
    """Grow or shrink the amplitude (auto) until the response stands out of the floor and superposition holds.

    A response too close to the floor (whose superposition term is known only now) grows the impulse, and so
    does a superposition residual that grows more slowly than the response from the smaller amplitude
    (absolute noise: quantisation, a solver's absolute tolerance); a residual growing as fast or faster (a
    nonlinearity) shrinks it.  ``state`` and the result are ``(block, floor, sup, sup_low, threshold)`` and
    ``how``; ``tried`` gets every amplitude run.
    """
    blk, floor, sup, sup_low, threshold = state
    grown = shrunk = 0
    cursor = blk
    block_trials = BLOCK_TRIALS - (0 if s.n // 2 else 1) - 1  # the free response is known
    while True:
        standing_ok = _standing(blk, floor) * NOISE_FRACTION >= 1.0
        if standing_ok and sup <= threshold:
            break
        scaling = _rel(blk.residual, blk.residual_low) if np.any(blk.residual_low) else math.inf
        grow = not standing_ok or (scaling < SECOND_AMPLITUDE_RATIO and not shrunk)
        if grow:
            bigger = span.grown(blk.amplitude)
            if bigger is None or grown >= MAX_GROWTH or (not standing_ok and bigger in tried):
                break  # no larger impulse allowed, or the probe found it no better
            s.plan(block_trials)
            candidate = _block(s, blk.aligned.degree, bigger, draws, blk.omega_raw)
            result = (candidate, *_superposition(s, candidate))
            tried.append(bigger)
            grown += 1
            improved = _standing(candidate, result[1]) >= 2.0 * _standing(blk, floor)
            better = improved or (standing_ok and result[2] <= result[4])
            if not better:
                break  # the floor grows with the response: a larger impulse does not help
            blk, floor, sup, sup_low, threshold = result
            cursor = blk
            how += f"; grown to {bigger:g} (" + ("the superposition residual does not grow with the amplitude: noise"
                                                 if standing_ok else "the response too close to the floor") + ")"
            continue
        if shrunk >= MAX_SHRINK or _largest(cursor.response_low) * NOISE_FRACTION < floor.value:
            break  # the response at a tenth would stand too close to the floor
        smaller = cursor.amplitude / SECOND_AMPLITUDE_RATIO
        s.plan(block_trials)
        cursor = _block(s, blk.aligned.degree, smaller, draws, blk.omega_raw)
        result = (cursor, *_superposition(s, cursor))
        tried.append(smaller)
        shrunk += 1
        if result[2] <= result[4]:
            blk, floor, sup, sup_low, threshold = result
            how += f"; shrunk to {smaller:g}, where the superposition test holds"
            break
    if shrunk and sup > threshold:
        how += (f"; the superposition test fails down to {tried[-1]:g} too: H is a local linearisation at "
                f"{blk.amplitude:g}")
    return blk, floor, sup, sup_low, threshold, how


def _standing(blk: _Block, floor: NoiseFloor) -> float:
    """How many times the noise floor the impulse response stands above it."""
    response = _largest(blk.impulse_raw - blk.omega_raw)
    return response / floor.value if floor.value > 0 else math.inf


def _markov_end(probe: RelativeDegree, blk: _Block) -> np.ndarray:
    """``g_0`` from the probe's first sample, ``g_1, g_2, ...`` from the block's end-of-step trials."""
    return np.concatenate([[probe.markov[0]], (blk.impulse_raw - blk.omega_raw) / blk.amplitude])


def identify(plant: TrialPlant, n_samples: int, amplitude: float | str = 1.0, seed: int = 0,
             structure: str = "auto", tolerance: float | None = None, declared_feedthrough: bool | None = None,
             input_range: InputRange | None = None) -> Identification:
    """Identify the relative degree, ``H`` and the free response of an FMU (13 trials if LTI, else ``N + 11``).

    Parameters
    ----------
    plant : TrialPlant
        The plant, e.g. an FMU opened by :class:`smcilc.cosim.fmi.plant.FmuPlant`.
    n_samples : int
        Trial length N.
    amplitude : float or "auto"
        Impulse and test-input size; ``"auto"`` chooses it (:mod:`smcilc.cosim.ilc.amplitude`) from
        ``input_range`` and the measured response (for a nonlinear plant H is the response to impulses
        of this size).
    seed : int
        Seed of the random test inputs.
    structure : {"auto", "toeplitz", "dense"}
        ``"auto"``: Toeplitz when the plant is linear and time invariant, dense otherwise;
        ``"toeplitz"`` keeps the first impulse response whatever the checks say (an LTI
        approximation; the checks are still recorded); ``"dense"`` always identifies every column.
    tolerance : float, optional
        Relative tolerance of the solver the tool integrates the plant with (model exchange only: a
        co-simulation FMU's own solver shows in the measured floor).
    declared_feedthrough : bool, optional
        The ModelStructure's declaration (``FmuInfo.feedthrough``), checked against the measured degree.
    input_range : InputRange, optional
        The control input's declared nominal, range and start (for ``"auto"`` and the messages).

    Raises
    ------
    NoResponseError
        If the output does not respond to the input within ``N + 1`` samples (the message names the
        amplitudes tried, the response, the noise floor and what to try next), or is constant.
    InputError
        If a dense H is needed and exceeds the dense-memory ceiling (before any impulse trial
        beyond the first two is run).
    """
    if n_samples < 1:
        raise ValueError(f"trial length must be >= 1, got {n_samples}")
    auto = isinstance(amplitude, str)
    if auto and amplitude != AUTO:
        raise ValueError(f"identification amplitude must be a number or {AUTO!r}, got {amplitude!r}")
    if not auto and not amplitude > 0:
        raise ValueError(f"identification amplitude must be > 0, got {amplitude}")
    if structure not in STRUCTURES:
        raise ValueError(f"lifted model structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    if structure == "dense":
        check_dense_memory(n_samples, "lifted_model = 'dense'")
    span = input_range or InputRange()
    n = n_samples
    shift = n // 2
    block_trials = BLOCK_TRIALS - (0 if shift else 1)
    s = _Session(plant, n, tolerance, PROBE_TRIALS + block_trials + (n - 2 if structure == "dense" else 0))
    a0, how = span.initial() if auto else (float(amplitude), f"explicit: identification_amplitude = {amplitude:g}")
    probe = _probe(s, a0, auto, span)
    if probe.degree is None:
        raise _no_response(s, probe, span, auto, how)
    if auto:
        how = f"auto: started at {how}" + (f", grown to {probe.amplitude:g}" if len(probe.tried) > 1 else "")
    draws = np.random.default_rng(seed).standard_normal((2, n))
    tried = [t[0] for t in probe.tried]
    degree, a = probe.degree, probe.amplitude
    blk = _block(s, degree, a, draws, None)
    # reads that perturb: the probe's start-of-step trials against end-of-step ones (d = 0 needs one more)
    if degree == 0:
        s.plan(1)
        impulse = np.zeros(n)
        impulse[0] = a
        end_u, end_y, free_end = impulse, s.run(impulse), None
    else:
        end_u = np.zeros(blk.impulse_raw.size)
        end_u[0] = a
        end_y, free_end = blk.impulse_raw, blk.omega_raw
    floor, sup, sup_low, sup_threshold = _superposition(s, blk)
    reads = _compare_reads(probe, end_y, free_end, floor.value)
    stepping = _stepping_check(plant, end_u, end_y, floor.value)
    if auto:
        blk, floor, sup, sup_low, sup_threshold, how = _adjust(s, span, draws, tried, how,
                                                              (blk, floor, sup, sup_low, sup_threshold))
        a = blk.amplitude
        standing = _standing(blk, floor)
        how += f"; response {standing * floor.value:.3g} = {standing:.3g} x the noise floor"
        if standing * NOISE_FRACTION < 1.0:
            how += (f" (less than the {1 / NOISE_FRACTION:g} x wanted: "
                    + ("the declared range allows no larger impulse)" if span.grown(max(tried)) is None else
                       "a larger impulse did not help)"))
    # the final floor decides the relative degree again, on end-of-step reads for d >= 1
    eps = floor.value
    threshold = SAFETY * 2.0 * eps / a
    markov = probe.markov if degree == 0 else _markov_end(probe, blk)
    hits = np.flatnonzero(np.abs(markov) > threshold)
    if not hits.size:
        raise NoResponseError(
            f"the response the probe found (relative degree {degree}, largest |g| {_largest(markov):.3g}) is within "
            f"the final noise floor's reach {threshold:.3g} (floor {floor.describe()}); next: a larger "
            f"identification_amplitude, another output, or a longer horizon")
    if int(hits[0]) != degree:
        degree = int(hits[0])
        s.plan(block_trials)
        blk = _block(s, degree, a, draws, None)
        floor, sup, sup_low, sup_threshold = _superposition(s, blk)
        eps = floor.value
        threshold = SAFETY * 2.0 * eps / a
    reads["note"] = _reads_note(reads, degree, declared_feedthrough)
    omega, h, shifted = blk.omega, blk.h, blk.shifted
    h_max = _largest(np.concatenate([h, shifted])) or 1.0
    causality = _largest(shifted[:shift]) / h_max
    toeplitz = _largest(shifted[shift:] - h[: n - shift]) / h_max
    # an impulse response is off by 2 eps / amplitude (two trials), a difference of two by twice that
    causality_threshold, toeplitz_threshold = (SAFETY * c * eps / (a * h_max) for c in (2.0, 4.0))
    lti = sup <= sup_threshold and causality <= causality_threshold and toeplitz <= toeplitz_threshold
    if structure == "toeplitz" or (structure == "auto" and lti):
        H: LiftedOperator = ToeplitzOperator(h)
        reason = ("linear and time invariant: Markov parameters from one impulse" if lti else
                  "lifted_model = 'toeplitz' (forced): the first impulse response as an LTI approximation")
    else:
        failed = "linearity" if sup > sup_threshold else "time-invariance"
        checks = (f"superposition error {sup:.2g}, shifted-impulse error {toeplitz:.2g}, "
                  f"response before the impulse {causality:.2g}")
        reason = ("lifted_model = 'dense'" if structure == "dense" else
                  f"{failed} test failed ({checks}): every column from an impulse")
        check_dense_memory(n, f"the plant failed the {failed} test ({checks}), so H",
                           remedy="set [plant] lifted_model = \"toeplitz\" to use its impulse response as an "
                           "LTI approximation")
        s.plan(max(n - 2, 0))
        columns = np.empty((n, n))
        columns[:, 0] = h
        columns[:, shift] = shifted
        for j in range(1, n):
            if j != shift:
                u = np.zeros(n)
                u[j] = a
                columns[:, j] = (s.aligned(blk.aligned, u)[blk.aligned.lag:] - omega) / a
        H = DenseOperator(columns, copy=False)
        h_max = H.max_abs() or 1.0
        causality = toeplitz = 0.0
        for j in range(1, n):  # column by column: no second N x N temporary
            causality = max(causality, _largest(columns[:j, j]))
            toeplitz = max(toeplitz, _largest(columns[j:, j] - h[: n - j]))
        causality, toeplitz = causality / h_max, toeplitz / h_max
        floor = s.floor(blk.response, (floor.superposition, floor.note))
        eps = floor.value
        causality_threshold, toeplitz_threshold = (SAFETY * c * eps / (a * h_max) for c in (2.0, 4.0))
    repeatability = floor.repeatability
    below = markov[:degree]
    return Identification(
        H=H, free_response=omega, amplitude=float(a), h0=float(h[0]), repeatability=repeatability,
        superposition_error=sup, prediction_error=_rel(blk.y1 - (H @ blk.u1 + omega), blk.y1 - omega),
        causality_error=causality, toeplitz_error=toeplitz, trials=s.done, structure_reason=reason, shift=shift,
        relative_degree=degree, noise_floor=eps, solver_tolerance=tolerance, superposition_threshold=sup_threshold,
        # y1 and omega off by eps, and each column of H by 2 eps / amplitude times |u1_j|
        prediction_threshold=_rel_bound(2.0 * eps * (1.0 + float(np.sum(np.abs(blk.u1))) / a), blk.y1 - omega),
        causality_threshold=causality_threshold, toeplitz_threshold=toeplitz_threshold,
        markov_below_degree=_largest(below), markov_threshold=threshold,
        declared_feedthrough=declared_feedthrough,
        feedthrough_note=_feedthrough_note(declared_feedthrough, degree, float(markov[0]), threshold),
        amplitude_source=how, amplitudes_tried=tried, superposition_error_low=sup_low,
        noise={**floor.to_dict(), "described": floor.describe()}, reads=reads, stepping_check=stepping,
    )


def _reads_note(reads: dict, degree: int, declared_feedthrough: bool | None) -> str:
    if not reads["perturb"]:
        return "start-of-step and end-of-step reads agree"
    if degree == 0:
        return ("reading y after setting u and before the step changes this FMU's trajectory; relative degree 0 "
                "reads y(t) there in every trial, so the campaign sees the FMU as read that way")
    source = ("the model description excludes a direct feedthrough, so no start-of-step read is needed"
              if declared_feedthrough is False else
              "g_0 from the probes' first sample, read before any step")
    return ("reading y after setting u and before the step changes this FMU's trajectory: the Markov parameters "
            f"from g_1 on come from end-of-step trials only ({source}); campaign trials read at the end")
