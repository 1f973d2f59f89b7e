"""``law.kind = "auto"``: the simplest law whose trial map is monotone in l2 and that learns on the identified H.

The rule, in order (each step on the identified lifted model ``e_k = e_0 - H u_k`` from trial 0's error):

1. **P-type** ``u_{k+1} = u_k + gamma e_k`` if some gamma gives ``||I - gamma H||_2 < 1``: the predicted-RMS
   gain of Theorem 3 when it does, else the gamma minimising the norm (one exists iff ``H + H^T`` is
   definite); taken when it reaches the tolerance within :data:`AUTO_TRIALS` trials.
2. else **Q-filtered** ILC by :func:`~smcilc.cosim.ilc.filter_design.design_qfilter`, taken when its design
   reaches the tolerance within :data:`AUTO_TRIALS` (its floor below the tolerance);
3. else **norm-optimal** ILC, monotone by construction, with ``q = 1``, ``s = 0`` and ``r`` by
   :func:`regularisation_rule`.

A law that is monotone but needs more than :data:`AUTO_TRIALS` trials (an integrator's P-type law,
``||I - gamma H||_2 = 0.9995``) is passed over: the reason says so.  Norms are exact (dense) up to
:data:`~smcilc.cosim.ilc.filter_design.FINITE_CHECK_MAX_N`; above it the P-type norm is bounded by the symbol
(rigorous for a Toeplitz H).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smcilc.cosim.ilc.filter_design import (
    FINITE_CHECK_MAX_N,
    DesignError,
    Prediction,
    QFilterSettings,
    design_qfilter,
    golden_minimum,
    predict,
    symbol_grid,
)
from smcilc.cosim.ilc.laws import PIlc
from smcilc.cosim.ilc.lifted import LiftedOperator
from smcilc.cosim.ilc.symbol import PlantSymbol, plant_symbol

__all__ = [
    "AUTO_TRIALS",
    "FAST_TARGET",
    "FAST_TRIALS",
    "REGULARISATIONS",
    "LawChoice",
    "Regularisation",
    "choose_law",
    "monotone_p_gain",
    "p_type_norm",
    "regularisation_rule",
]

AUTO_TRIALS = 100
"""A law is taken by ``auto`` when the lifted model reaches the tolerance within this many trials."""
FAST_TARGET = 1e-6
FAST_TRIALS = 20
"""The regularisation rule: the largest ``eps`` whose model reaches ``FAST_TARGET`` within ``FAST_TRIALS``."""
REGULARISATIONS = tuple(10.0 ** -k for k in range(1, 13))
"""Candidate ``eps / ||H||_2^2``, largest (most robust, slowest) first."""
SVD_MAX_N = 1000
"""Up to this N the regularisation rule uses the SVD of H; above it the circulant approximation of H."""
GOLDEN_ITERATIONS = 30


def _dense(H: LiftedOperator) -> np.ndarray:
    return np.asarray(H.toarray(), dtype=float)


def p_type_norm(H: LiftedOperator, gamma: float, symbols: tuple[PlantSymbol, ...] = ()) -> tuple[float, str]:
    """``||I - gamma H||_2``: exact up to ``FINITE_CHECK_MAX_N``, else the smallest symbol bound."""
    n = H.n
    if n <= FINITE_CHECK_MAX_N or H.kind != "toeplitz":
        return float(np.linalg.norm(np.eye(n) - gamma * _dense(H), 2)), "exact"
    bound = min(float(np.max(np.abs(1.0 - gamma * s.values))) for s in symbols)
    return bound, "symbol bound"


def _symbols(H: LiftedOperator) -> tuple[PlantSymbol, ...]:
    markov = H.first_column()
    grid = symbol_grid(H.n)
    return plant_symbol(markov, grid, extend=False), plant_symbol(markov, grid)


def monotone_p_gain(H: LiftedOperator, symbols: tuple[PlantSymbol, ...] = ()) -> tuple[float, float, str] | str:
    """``(gamma, ||I - gamma H||_2, how)`` minimising the norm, or why no gamma gives a norm below 1.

    ``||I - gamma H||_2 < 1`` for some gamma iff ``H + H^T`` is definite (``gamma (H + H^T) - gamma^2 H^T H``
    must be positive definite); the norm is convex in gamma, minimised by golden section on
    ``(0, 2 / h_0)`` (beyond it ``rho(I - gamma H) >= 1``).
    """
    n, h0 = H.n, float(H.diagonal()[0])
    if n <= FINITE_CHECK_MAX_N or H.kind != "toeplitz":
        h = _dense(H)
        ev = np.linalg.eigvalsh(h + h.T)
        lo, hi, how = float(ev[0]), float(ev[-1]), "eigenvalues of H + H^T"
    else:
        re = symbols[0].values.real  # the N-term symbol: H + H^T is its Toeplitz section (2 Re G)
        lo, hi, how = 2.0 * float(np.min(re)), 2.0 * float(np.max(re)), "2 Re G of the N-term symbol (sufficient)"
    if not (lo > 0.0 or hi < 0.0) or h0 == 0.0:
        return f"no gamma gives ||I - gamma H||_2 < 1: H + H^T is indefinite ({how} from {lo:.3g} to {hi:.3g})"
    gamma, norm = golden_minimum(lambda g: p_type_norm(H, g, symbols)[0], 0.0, 2.0 / h0, GOLDEN_ITERATIONS)
    return gamma, norm, p_type_norm(H, gamma, symbols)[1]


@dataclass(frozen=True)
class Regularisation:
    """The regularisation rule's result: ``eps = relative ||H||_2^2``."""

    relative: float
    absolute: float
    h_norm: float
    trials: int | None
    how: str


def _norm_and_factors(H: LiftedOperator, e0: np.ndarray):
    """``(||H||_2, singular values s, coefficients of e0 along them, how)`` (SVD or circulant approximation)."""
    n = H.n
    if n <= SVD_MAX_N:
        u, s, _ = np.linalg.svd(_dense(H))
        return float(s[0]), s, u.T @ e0, "SVD of H"
    import scipy.fft

    length = scipy.fft.next_fast_len(2 * n, real=True)
    s = np.abs(scipy.fft.rfft(H.first_column(), length))
    return float(np.max(s)), s, scipy.fft.rfft(e0, length), f"circulant approximation of H (FFT length {length})"


def regularisation_rule(H: LiftedOperator, e0: np.ndarray, learning_rate: float = 1.0,
                        target: float = FAST_TARGET, max_trials: int = FAST_TRIALS) -> Regularisation:
    """The largest ``eps = c ||H||_2^2`` (c in :data:`REGULARISATIONS`) whose model reaches ``target`` fast.

    With ``(H^T H + eps I)^{-1} H^T`` and learning rate ``beta`` the error along a singular direction of H
    with singular value ``s`` shrinks by ``1 - beta s^2 / (s^2 + eps)`` per trial; the rule takes the most
    regularised (most robust to model error) ``eps`` that brings ``e_0`` to ``target`` of its norm within
    ``max_trials`` trials, else the least regularised.
    """
    h_norm, s, coeff, how = _norm_and_factors(H, np.asarray(e0, dtype=float))
    weight = np.abs(coeff) ** 2
    total = float(weight.sum())
    chosen = None
    for rel in REGULARISATIONS:
        eps = rel * h_norm**2
        factor = np.abs(1.0 - learning_rate * s**2 / (s**2 + eps))
        k = next((k for k in range(max_trials + 1)
                  if total == 0.0 or float(np.sum(weight * factor ** (2 * k))) <= target**2 * total), None)
        chosen = (rel, eps, k)
        if k is not None:
            break
    rel, eps, k = chosen
    text = (f"eps = {rel:g} ||H||_2^2, the most regularised of {REGULARISATIONS[0]:g} .. {REGULARISATIONS[-1]:g} "
            f"||H||_2^2 that reaches {target:g} of the initial error in {k} trials ({how})" if k is not None else
            f"eps = {rel:g} ||H||_2^2: no candidate reaches {target:g} within {max_trials} trials ({how})")
    return Regularisation(rel, eps, h_norm, k, text)


@dataclass(frozen=True)
class LawChoice:
    """What ``auto`` chose.

    Attributes
    ----------
    kind : str
        ``"p"``, ``"qfilter"`` or ``"norm_optimal"``.
    gamma : float or None
        P-type gain.
    design : dict
        The chosen law's design record (Q-filter taps, norm-optimal weights).
    reason : str
        Why, including why the simpler laws were passed over.
    prediction : Prediction
        The chosen law on the lifted model.
    """

    kind: str
    gamma: float | None
    design: dict
    reason: str
    prediction: Prediction

    def record(self) -> dict:
        """``{"chosen": kind, "reason": ...}`` (the manifest's ``law["auto"]``)."""
        return {"chosen": self.kind, "reason": self.reason, "prediction": self.prediction.to_dict()}


def _trials_text(pred: Prediction, tolerance: float) -> str:
    if pred.trials is not None:
        return f"reaches {tolerance:g} of the initial RMS in {pred.trials} trials on the identified model"
    return (f"does not reach {tolerance:g} of the initial RMS within {pred.trials_run} trials on the identified "
            f"model (RMS ratio {pred.final_relative:.3g})")


def choose_law(H: LiftedOperator, e0: np.ndarray, gamma_design: float | None, tolerance: float,
               max_trials: int = AUTO_TRIALS) -> LawChoice:
    """Apply the rule of the module docstring.

    Parameters
    ----------
    H : LiftedOperator
        Identified lifted plant.
    e0 : ndarray
        Error of trial 0 (``u_0 = 0``).
    gamma_design : float or None
        P-type ILC's predicted-RMS gain (Theorem 3), tried first.
    tolerance : float
        Fraction of the initial RMS a law must reach.
    max_trials : int
        Within this many trials.
    """
    e0 = np.asarray(e0, dtype=float)
    symbols = _symbols(H) if H.n > FINITE_CHECK_MAX_N and H.kind == "toeplitz" else ()
    passed: list[str] = []
    gamma = norm = None
    how = ""
    if gamma_design is not None and math.isfinite(gamma_design):
        norm, how = p_type_norm(H, gamma_design, symbols)
        gamma = gamma_design if norm < 1.0 else None
    if gamma is None:
        found = monotone_p_gain(H, symbols)
        if isinstance(found, str):
            passed.append(f"not P-type: {found}")
        else:
            gamma, norm, how = found
            if not norm < 1.0:
                passed.append(f"not P-type: the smallest ||I - gamma H||_2 is {norm:.6g} (gamma = {gamma:.6g})")
                gamma = None
    if gamma is not None:
        pred = predict(PIlc(gamma), H, e0, max_trials, tolerance)
        text = f"P-type: gamma = {gamma:.6g} gives ||I - gamma H||_2 = {norm:.6g} < 1 ({how})"
        if pred.trials is not None:
            return LawChoice("p", gamma, {"gamma": gamma, "norm": norm, "norm_how": how}, f"{text}, "
                             f"{_trials_text(pred, tolerance)}", pred)
        passed.append(f"not {text}: it {_trials_text(pred, tolerance)}")
    try:
        qd = design_qfilter(H, e0, QFilterSettings(), max_trials, tolerance)
    except DesignError as exc:
        passed.append(f"not Q-filtered: {exc}")
    else:
        text = (f"Q-filtered: L = {qd.shape} (gain {qd.gain:.6g}), Q cutoff {qd.q_cutoff:.3g} of Nyquist, "
                f"||Q (I - L H)||_2 = {qd.trial_map_norm:.6g} < 1, floor {qd.floor:.3g} of the initial RMS")
        if qd.learns:
            return LawChoice("qfilter", None, qd.to_dict(), f"{'; '.join(passed)}; {text}, "
                             f"{_trials_text(qd.prediction, tolerance)}", qd.prediction)
        passed.append(f"not {text}: it {_trials_text(qd.prediction, tolerance)}")
    from smcilc.cosim.ilc.laws import NormOptimalIlc

    reg = regularisation_rule(H, e0)
    design = {"q_weight": 1.0, "r_weight": reg.absolute, "s_weight": 0.0, "rule": reg.how,
              "r_relative": reg.relative, "H_norm": reg.h_norm}
    pred = predict(NormOptimalIlc(H, 1.0, reg.absolute), H, e0, max_trials, tolerance)
    return LawChoice("norm_optimal", None, design, f"{'; '.join(passed)}; norm-optimal: q = 1, r = {reg.absolute:.6g} "
                     f"({reg.how}), monotone by construction, {_trials_text(pred, tolerance)}", pred)
