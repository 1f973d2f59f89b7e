"""The trials of an identification and what each one measures (used by :mod:`smcilc.cosim.ilc.identify`).

- :func:`probe_relative_degree`: the start-of-step probe (free response twice, impulses grown for ``"auto"``);
- :func:`impulse_block`: the trials of a Toeplitz H at one amplitude -- free response, impulse, shifted impulse,
  superposition and repeatability at the amplitude and at a tenth of it;
- :func:`superposition_check`: the measured noise floor (:mod:`smcilc.cosim.ilc.noise`) and the linearity test;
- :func:`adjust_amplitude`: grow or shrink an automatic amplitude on what the block measured;
- :func:`compare_reads` and :func:`stepping_check`: reads that perturb, and the plain fmpy stepping self-check;
- :func:`no_response`: the refusal, with what was tried and what to do next.

A plant is anything with :meth:`TrialPlant.trial`; :class:`AlignedPlant` puts its trials in the lifted alignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.amplitude import MAX_GROWTH, MAX_SHRINK, InputRange
from smcilc.cosim.ilc.noise import (
    NOISE_FRACTION,
    SECOND_AMPLITUDE_RATIO,
    NoiseFloor,
    OutputRange,
    rounding,
    solver_error,
    superposition_noise,
)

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
        """The whole trial behind :meth:`trial`: ``y(d..N-1+d)`` for ``d = 0``, ``y(1..N+lag)`` otherwise.

        ``u`` is (N,) or, for a plant with several inputs, (N, m) (the outputs are then (., p)).
        """
        u = np.asarray(u, dtype=float)
        n = u.shape[0]
        if tau is not None and np.asarray(tau).shape != (self.run_length(n),):
            raise ValueError(f"tau must have {self.run_length(n)} samples (the horizon {n} plus "
                             f"{self.lag} for relative degree {self.degree}), got shape {np.asarray(tau).shape}")
        if self.degree == 0:
            return self.plant.trial(u, tau, k, sample="start")
        if self.lag == 0:
            return self.plant.trial(u, tau, k)
        return self.plant.trial(np.concatenate([u, np.zeros((self.lag, *u.shape[1:]))]), tau, k)

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0) -> np.ndarray:
        """Run ``u(0..N-1)`` (``tau`` of :meth:`run_length` samples, zeros when None); return ``y(d..N-1+d)``."""
        return self.raw_trial(u, tau, k)[self.lag:]


def relative_error(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def relative_bound(bound: float, den: np.ndarray) -> float:
    """A per-sample bound as a relative error of the same 2-norm as :func:`_rel`, times ``SAFETY``."""
    d = float(np.linalg.norm(den))
    return SAFETY * bound * math.sqrt(den.size) / d if d > 0 else math.inf


def largest_abs(v: np.ndarray) -> float:
    return float(np.max(np.abs(v), initial=0.0))


class TrialSession:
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
        self.pairs.append(largest_abs(a - b))

    def floor(self, response: float, superposition: tuple[float, str] = (0.0, "")) -> NoiseFloor:
        return NoiseFloor(repeatability=max(self.pairs, default=0.0), superposition=superposition[0],
                          rounding=rounding(self.output.variation, self.output.peak),
                          solver=solver_error(self.tolerance, response), repeats=len(self.pairs),
                          variation=self.output.variation, peak=self.output.peak, note=superposition[1])


def probe_relative_degree(s: TrialSession, amplitude: float, auto: bool, span: InputRange) -> RelativeDegree:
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
        response = largest_abs(y - free)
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


def no_response(s: TrialSession, probe: RelativeDegree, span: InputRange, auto: bool, how: str) -> NoResponseError:
    """The refusal, with what was tried and what to do next; an output identical at two amplitudes is constant."""
    n, tried = s.n, list(probe.tried)
    if len(tried) < 2:  # "constant whatever the input" needs a second amplitude
        a = probe.amplitude
        second = a * 10.0 if a * 10.0 <= span.ceiling else a / 10.0
        impulse = np.zeros(n + 1)
        impulse[0] = second
        s.plan(1)
        y = s.run(impulse, "start")
        tried.append((second, largest_abs(y - probe.free), s.floor(largest_abs(y - probe.free)).value))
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
class ImpulseBlock:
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


def impulse_block(s: TrialSession, degree: int, a: float, draws: np.ndarray,
                  omega_raw: np.ndarray | None) -> ImpulseBlock:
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
    response = max(largest_abs(v - omega) for v in (impulse_raw[lag:], shifted_raw[lag:], y1, y2, y12))
    return ImpulseBlock(aligned=aligned, amplitude=a, omega_raw=omega_raw, omega=omega, impulse_raw=impulse_raw, h=h,
                  shifted=shifted, u1=u1, y1=y1, y12=y12, residual=y12 - y1 - y2 + omega,
                  residual_low=y12b - y1b - y2b + omega, response_low=y12b - omega, response=response)


def superposition_check(s: TrialSession, blk: ImpulseBlock) -> tuple[NoiseFloor, float, float, float]:
    """The floor with its superposition term, the superposition errors at both amplitudes and the threshold.

    Linear when the residual at the amplitude stays within ``SAFETY`` times the worst case of the other
    terms, or grows from the smaller amplitude no faster than in proportion to it (noise): a quadratic or
    cubic nonlinearity grows 100 or 1000 times over a tenfold amplitude.
    """
    ratio = SECOND_AMPLITUDE_RATIO
    floor = s.floor(blk.response, superposition_noise(blk.residual_low, blk.response_low, ratio))
    error = relative_error(blk.residual, blk.y12 - blk.omega)
    error_low = relative_error(blk.residual_low, blk.response_low)
    others = max(floor.repeatability, floor.rounding, floor.solver)
    threshold = relative_bound(4.0 * others, blk.y12 - blk.omega)
    if floor.superposition > 0.0:
        threshold = max(threshold, SAFETY * ratio * relative_error(blk.residual_low, blk.y12 - blk.omega))
    return floor, error, error_low, threshold


def compare_reads(probe: RelativeDegree, impulse_end: np.ndarray, free_end: np.ndarray | None,
                   eps: float) -> dict:
    """Start-of-step probe trials against the same trials read at the end of each step (module docstring)."""
    n = probe.impulse.size - 1
    expected = impulse_end[:n].copy()
    expected[0] -= probe.markov[0] * probe.amplitude  # y(1) at the end of step 0 still holds D u(0)
    diff = largest_abs(probe.impulse[1:] - expected)
    if free_end is not None:
        diff = max(diff, largest_abs(probe.free[1:] - free_end[:n]))
    allowance = SAFETY * 4.0 * eps  # two readings off by eps each, and g_0 * amplitude off by 2 eps
    return {"perturb": bool(diff > allowance), "max_abs_difference": diff, "allowance": allowance}


def stepping_check(plant: TrialPlant, u: np.ndarray, y: np.ndarray, eps: float) -> dict:
    """The first end-of-step trial ``y`` (input ``u``) against plain fmpy stepping of a fresh instance."""
    plain = getattr(plant, "plain_trial", None)
    if plain is None:
        return {"status": "not run", "note": "the plant offers no independent stepping (not an FMU co-simulation)"}
    reference = plain(u, np.zeros(u.size))
    if isinstance(reference, str):  # the adapter says why it cannot run one
        return {"status": "not run", "note": reference}
    diff, allowance = largest_abs(np.asarray(reference) - y), SAFETY * 2.0 * eps
    ok = diff <= allowance
    return {"status": "agrees" if ok else "differs", "max_abs_difference": diff, "allowance": allowance,
            "note": ("the same impulse trial, read at the end of each step, on a fresh instance stepped with default "
                     "arguments" if ok else "check the restart and rollback notes of the plant, or report the FMU")}


def adjust_amplitude(s: TrialSession, span: InputRange, draws: np.ndarray, tried: list[float], how: str, state: tuple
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
        standing_ok = standing_ratio(blk, floor) * NOISE_FRACTION >= 1.0
        if standing_ok and sup <= threshold:
            break
        scaling = relative_error(blk.residual, blk.residual_low) if np.any(blk.residual_low) else math.inf
        grow = not standing_ok or (scaling < SECOND_AMPLITUDE_RATIO and not shrunk)
        if grow:
            bigger = span.grown(blk.amplitude)
            if bigger is None or grown >= MAX_GROWTH or (not standing_ok and bigger in tried):
                break  # no larger impulse allowed, or the probe found it no better
            s.plan(block_trials)
            candidate = impulse_block(s, blk.aligned.degree, bigger, draws, blk.omega_raw)
            result = (candidate, *superposition_check(s, candidate))
            tried.append(bigger)
            grown += 1
            improved = standing_ratio(candidate, result[1]) >= 2.0 * standing_ratio(blk, floor)
            better = improved or (standing_ok and result[2] <= result[4])
            if not better:
                break  # the floor grows with the response: a larger impulse does not help
            blk, floor, sup, sup_low, threshold = result
            cursor = blk
            how += f"; grown to {bigger:g} (" + ("the superposition residual does not grow with the amplitude: noise"
                                                 if standing_ok else "the response too close to the floor") + ")"
            continue
        if shrunk >= MAX_SHRINK or largest_abs(cursor.response_low) * NOISE_FRACTION < floor.value:
            break  # the response at a tenth would stand too close to the floor
        smaller = cursor.amplitude / SECOND_AMPLITUDE_RATIO
        s.plan(block_trials)
        cursor = impulse_block(s, blk.aligned.degree, smaller, draws, blk.omega_raw)
        result = (cursor, *superposition_check(s, cursor))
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


def standing_ratio(blk: ImpulseBlock, floor: NoiseFloor) -> float:
    """How many times the noise floor the impulse response stands above it."""
    response = largest_abs(blk.impulse_raw - blk.omega_raw)
    return response / floor.value if floor.value > 0 else math.inf


def markov_end(probe: RelativeDegree, blk: ImpulseBlock) -> np.ndarray:
    """``g_0`` from the probe's first sample, ``g_1, g_2, ...`` from the block's end-of-step trials."""
    return np.concatenate([[probe.markov[0]], (blk.impulse_raw - blk.omega_raw) / blk.amplitude])


