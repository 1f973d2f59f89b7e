"""Identify the lifted plant from the FMU itself, and check the paper's assumptions.

A trial with u = 0 and zero disturbance gives the free response ``omega``; a unit
impulse of size ``amplitude`` at sample 0 gives the Markov parameters
``h = (y(amplitude e_0) - omega) / amplitude``.  Further trials check the model:

- an impulse shifted to sample ``N // 2`` must give ``h`` delayed (time invariance,
  causality);
- two identical random trials (Assumption 1, repeatability), superposition of two
  random inputs, and the prediction ``H u + omega`` of a random input (linearity).

A plant that passes (linear and time invariant) gets the structured
:class:`~cosim.ilc.lifted.ToeplitzOperator` from these ``7`` trials.  Any other plant
gets a dense H from ``N`` impulse trials (``N + 5`` trials in all), column
``H[:, j] = (y(amplitude e_j) - omega) / amplitude``, refused with an
:class:`~cosim.errors.InputError` above the dense-memory ceiling
(:func:`cosim.ilc.lifted.check_dense_memory`).  Assumption 3 (relative degree one) is
``C Bu = h_0 != 0``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cosim.ilc.lifted import DenseOperator, LiftedOperator, ToeplitzOperator, as_lifted_operator, check_dense_memory

STRUCTURES = ("auto", "toeplitz", "dense")
"""``lifted_model`` choices: auto (Toeplitz when the plant is linear and time invariant), or forced."""

LTI_RTOL = 1e-9
"""Relative error below which superposition, prediction and the shifted impulse count as exact."""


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
    H : LiftedOperator
        Identified lifted matrix: a :class:`~cosim.ilc.lifted.ToeplitzOperator` (first column
        only) or a :class:`~cosim.ilc.lifted.DenseOperator`; ``H @ v`` applies it.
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

    def __post_init__(self) -> None:
        object.__setattr__(self, "H", as_lifted_operator(self.H))  # a dense array given by a caller is wrapped
        object.__setattr__(self, "structure", self.H.kind)

    @property
    def relative_degree_one(self) -> bool:
        """Assumption 3: ``C Bu`` is non-zero (relative to the largest Markov parameter)."""
        return abs(self.h0) > 1e-9 * self.H.max_abs()

    @property
    def repeatable(self) -> bool:
        """Assumption 1: identical trials give identical outputs."""
        return self.repeatability == 0.0

    @property
    def linear(self) -> bool:
        """True when superposition and prediction hold to :data:`LTI_RTOL` (a linear plant)."""
        return max(self.superposition_error, self.prediction_error) < LTI_RTOL

    @property
    def time_invariant(self) -> bool:
        """True when shifted impulses give shifted responses to :data:`LTI_RTOL` (and nothing before them)."""
        return max(self.toeplitz_error, self.causality_error) < LTI_RTOL

    def summary(self) -> dict:
        """JSON-able checks (without the matrices)."""
        return {
            "N": int(self.H.n), "structure": self.structure, "structure_reason": self.structure_reason,
            "H_bytes": int(self.H.nbytes), "shift_sample": self.shift, "amplitude": self.amplitude, "h0_CBu": self.h0,
            "relative_degree_one": self.relative_degree_one, "repeatability_max_abs": self.repeatability,
            "repeatable": self.repeatable, "superposition_rel_error": self.superposition_error,
            "prediction_rel_error": self.prediction_error, "causality_rel_error": self.causality_error,
            "toeplitz_rel_error": self.toeplitz_error, "linear": self.linear,
            "time_invariant": self.time_invariant, "trials": self.trials,
        }


def _rel(num: np.ndarray, den: np.ndarray) -> float:
    d = float(np.linalg.norm(den))
    return float(np.linalg.norm(num)) / d if d > 0 else float(np.linalg.norm(num))


def identify(plant: TrialPlant, n_samples: int, amplitude: float = 1.0, seed: int = 0,
             structure: str = "auto") -> Identification:
    """Identify ``H`` and the free response of an FMU (7 trials if LTI, else ``N + 5``).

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
    structure : {"auto", "toeplitz", "dense"}
        ``"auto"``: Toeplitz when the plant is linear and time invariant, dense otherwise;
        ``"toeplitz"`` keeps the first impulse response whatever the checks say (an LTI
        approximation; the checks are still recorded); ``"dense"`` always identifies every column.

    Raises
    ------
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
    zeros = np.zeros(n)
    shift = n // 2
    dense_trials, lti_trials = n + 5, 7 if shift else 6
    plan = {"done": 0, "total": dense_trials if structure == "dense" else lti_trials}

    def run(u: np.ndarray) -> np.ndarray:
        plan["done"] += 1
        return plant.trial(u, zeros, k=f"identification trial {plan['done']} of {plan['total']}")

    omega = run(zeros)

    def impulse_response(j: int) -> np.ndarray:
        impulse = np.zeros(n)
        impulse[j] = amplitude
        return (run(impulse) - omega) / amplitude

    h = impulse_response(0)
    shifted = impulse_response(shift) if shift else h
    rng = np.random.default_rng(seed)
    u1, u2 = amplitude * rng.standard_normal((2, n))
    y1 = run(u1)
    y1_again = run(u1)
    y2 = run(u2)
    y12 = run(u1 + u2)
    superposition = _rel(y12 - y1 - y2 + omega, y12 - omega)
    scale = float(np.max(np.abs(np.concatenate([h, shifted])))) or 1.0
    causality = float(np.max(np.abs(shifted[:shift]), initial=0.0)) / scale
    toeplitz = float(np.max(np.abs(shifted[shift:] - h[: n - shift]))) / scale
    lti = max(superposition, causality, toeplitz) < LTI_RTOL
    if structure == "toeplitz" or (structure == "auto" and lti):
        H: LiftedOperator = ToeplitzOperator(h)
        trials = lti_trials
        reason = ("linear and time invariant: Markov parameters from one impulse" if lti else
                  "lifted_model = 'toeplitz' (forced): the first impulse response as an LTI approximation")
    else:
        failed = "linearity" if superposition >= LTI_RTOL else "time-invariance"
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
        scale = H.max_abs() or 1.0
        causality = toeplitz = 0.0
        for j in range(1, n):  # column by column: no second N x N temporary
            causality = max(causality, float(np.max(np.abs(columns[:j, j]))))
            toeplitz = max(toeplitz, float(np.max(np.abs(columns[j:, j] - h[: n - j]))))
        causality, toeplitz = causality / scale, toeplitz / scale
        trials = dense_trials
    return Identification(
        H=H, free_response=omega, amplitude=float(amplitude), h0=float(h[0]),
        repeatability=float(np.max(np.abs(y1 - y1_again))),
        superposition_error=superposition,
        prediction_error=_rel(y1 - (H @ u1 + omega), y1 - omega),
        causality_error=causality, toeplitz_error=toeplitz, trials=trials,
        structure_reason=reason, shift=shift,
    )
