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

import numpy as np

from smcilc.cosim.ilc.amplitude import AUTO, InputRange
from smcilc.cosim.ilc.lifted import (
    DenseOperator,
    LiftedOperator,
    ToeplitzOperator,
    as_lifted_operator,
    check_dense_memory,
)
from smcilc.cosim.ilc.noise import NOISE_FRACTION
from smcilc.cosim.ilc.probes import (
    BLOCK_TRIALS,
    PROBE_TRIALS,
    SAFETY,
    AlignedPlant,
    NoResponseError,
    RelativeDegree,
    TrialPlant,
    TrialSession,
    adjust_amplitude,
    compare_reads,
    impulse_block,
    largest_abs,
    markov_end,
    no_response,
    probe_relative_degree,
    relative_bound,
    relative_error,
    standing_ratio,
    stepping_check,
    superposition_check,
)

__all__ = ["STRUCTURES", "AlignedPlant", "Identification", "NoResponseError", "RelativeDegree", "TrialPlant",
           "identify"]

STRUCTURES = ("auto", "toeplitz", "dense")
"""``lifted_model`` choices: auto (Toeplitz when the plant is linear and time invariant), or forced."""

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
    channels : dict
        Empty for a SISO plant.  With several channels (:func:`smcilc.cosim.ilc.channel_identify.identify_channels`):
        ``inputs``, ``outputs`` (names), ``amplitudes`` (per input; ``amplitude`` is then their tuple),
        ``relative_degrees`` (p x m, -1 where an input does not reach an output), ``first_markov_block``
        (``G_d``, p x m), ``pairs`` (per channel pair: relative degree, causality and time-invariance errors and
        thresholds), ``per_output`` (noise floor, superposition error and threshold), ``linear``,
        ``time_invariant``; the scalar fields then hold the worst pair's or output's values.
    """

    H: LiftedOperator
    free_response: np.ndarray
    amplitude: float | tuple[float, ...]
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
    channels: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "H", as_lifted_operator(self.H))  # a dense array given by a caller is wrapped
        object.__setattr__(self, "structure", self.H.kind)
        object.__setattr__(self, "amplitudes_tried", tuple(float(a) for a in self.amplitudes_tried))
        if isinstance(self.amplitude, list):  # several channels, read back from JSON
            object.__setattr__(self, "amplitude", tuple(self.amplitude))

    @property
    def repeatable(self) -> bool:
        """Assumption 1: identical trials give identical outputs."""
        return self.repeatability == 0.0

    @property
    def linear(self) -> bool:
        """True when superposition and prediction hold to within the noise floor (a linear plant); with several
        channels, superposition on every output."""
        superposition = (self.channels["linear"] if self.channels
                         else self.superposition_error <= self.superposition_threshold)
        return superposition and self.prediction_error <= self.prediction_threshold

    @property
    def time_invariant(self) -> bool:
        """True when shifted impulses give shifted responses (and nothing before them) to within the noise floor;
        with several channels, on every channel pair."""
        if self.channels:
            return self.channels["time_invariant"]
        return self.toeplitz_error <= self.toeplitz_threshold and self.causality_error <= self.causality_threshold

    def _amplitude_text(self) -> str:
        if isinstance(self.amplitude, tuple):
            return ", ".join(f"{a:g}" for a in self.amplitude) + " (per input)"
        return f"{self.amplitude:g}"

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
        """JSON-able checks (without the matrices); the keys are documented in docs/identification.md."""
        d = self.relative_degree
        return {
            "N": int(self.H.n), "structure": self.structure, "structure_reason": self.structure_reason,
            "H_bytes": int(self.H.nbytes), "shift_sample": self.shift,
            "amplitude": list(self.amplitude) if isinstance(self.amplitude, tuple) else self.amplitude,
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
                f"local linearisation: impulse responses of amplitude {self._amplitude_text()} around u = 0"),
            "reads": self.reads, "stepping_check": self.stepping_check, "stepping_warning": self.stepping_warning,
            "trials": self.trials, **({"channels": self.channels} if self.channels else {}),
        }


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
    s = TrialSession(plant, n, tolerance, PROBE_TRIALS + block_trials + (n - 2 if structure == "dense" else 0))
    a0, how = span.initial() if auto else (float(amplitude), f"explicit: identification_amplitude = {amplitude:g}")
    probe = probe_relative_degree(s, a0, auto, span)
    if probe.degree is None:
        raise no_response(s, probe, span, auto, how)
    if auto:
        how = f"auto: started at {how}" + (f", grown to {probe.amplitude:g}" if len(probe.tried) > 1 else "")
    draws = np.random.default_rng(seed).standard_normal((2, n))
    tried = [t[0] for t in probe.tried]
    degree, a = probe.degree, probe.amplitude
    blk = impulse_block(s, degree, a, draws, None)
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
    floor, sup, sup_low, sup_threshold = superposition_check(s, blk)
    reads = compare_reads(probe, end_y, free_end, floor.value)
    stepping = stepping_check(plant, end_u, end_y, floor.value)
    if auto:
        blk, floor, sup, sup_low, sup_threshold, how = adjust_amplitude(
            s, span, draws, tried, how, (blk, floor, sup, sup_low, sup_threshold))
        a = blk.amplitude
        standing = standing_ratio(blk, floor)
        how += f"; response {standing * floor.value:.3g} = {standing:.3g} x the noise floor"
        if standing * NOISE_FRACTION < 1.0:
            how += (f" (less than the {1 / NOISE_FRACTION:g} x wanted: "
                    + ("the declared range allows no larger impulse)" if span.grown(max(tried)) is None else
                       "a larger impulse did not help)"))
    # the final floor decides the relative degree again, on end-of-step reads for d >= 1
    eps = floor.value
    threshold = SAFETY * 2.0 * eps / a
    markov = probe.markov if degree == 0 else markov_end(probe, blk)
    if reads["perturb"] and declared_feedthrough is False and degree > 0:
        markov[0] = 0.0  # reads perturb and the description excludes a feedthrough: no start-of-step read is used
    hits = np.flatnonzero(np.abs(markov) > threshold)
    if not hits.size:
        raise NoResponseError(
            f"the response the probe found (relative degree {degree}, largest |g| {largest_abs(markov):.3g}) is within "
            f"the final noise floor's reach {threshold:.3g} (floor {floor.describe()}); next: a larger "
            f"identification_amplitude, another output, or a longer horizon")
    if int(hits[0]) != degree:
        degree = int(hits[0])
        s.plan(block_trials)
        blk = impulse_block(s, degree, a, draws, None)
        floor, sup, sup_low, sup_threshold = superposition_check(s, blk)
        eps = floor.value
        threshold = SAFETY * 2.0 * eps / a
    reads["note"] = _reads_note(reads, degree, declared_feedthrough)
    omega, h, shifted = blk.omega, blk.h, blk.shifted
    h_max = largest_abs(np.concatenate([h, shifted])) or 1.0
    causality = largest_abs(shifted[:shift]) / h_max
    toeplitz = largest_abs(shifted[shift:] - h[: n - shift]) / h_max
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
            causality = max(causality, largest_abs(columns[:j, j]))
            toeplitz = max(toeplitz, largest_abs(columns[j:, j] - h[: n - j]))
        causality, toeplitz = causality / h_max, toeplitz / h_max
        floor = s.floor(blk.response, (floor.superposition, floor.note))
        eps = floor.value
        causality_threshold, toeplitz_threshold = (SAFETY * c * eps / (a * h_max) for c in (2.0, 4.0))
    repeatability = floor.repeatability
    below = markov[:degree]
    return Identification(
        H=H, free_response=omega, amplitude=float(a), h0=float(h[0]), repeatability=repeatability,
        superposition_error=sup, prediction_error=relative_error(blk.y1 - (H @ blk.u1 + omega), blk.y1 - omega),
        causality_error=causality, toeplitz_error=toeplitz, trials=s.done, structure_reason=reason, shift=shift,
        relative_degree=degree, noise_floor=eps, solver_tolerance=tolerance, superposition_threshold=sup_threshold,
        # y1 and omega off by eps, and each column of H by 2 eps / amplitude times |u1_j|
        prediction_threshold=relative_bound(2.0 * eps * (1.0 + float(np.sum(np.abs(blk.u1))) / a), blk.y1 - omega),
        causality_threshold=causality_threshold, toeplitz_threshold=toeplitz_threshold,
        markov_below_degree=largest_abs(below), markov_threshold=threshold,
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
    source = ("the model description excludes a direct feedthrough: g_0 = 0 by that declaration, no start-of-step "
              "read is used" if declared_feedthrough is False else
              "g_0 from the probes' first sample, read before any step")
    return ("reading y after setting u and before the step changes this FMU's trajectory: the Markov parameters "
            f"from g_1 on come from end-of-step trials only ({source}); campaign trials read at the end")
