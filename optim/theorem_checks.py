"""Convergence of the gamma-laws: Theorem 1 (17), monotone convergence (19) and Theorem 2 (31).

Each check states its verdict together with a margin and the identification uncertainty
``delta`` (:attr:`smcilc.optim.data.VerificationData.uncertainty`): a verdict whose margin does not
exceed what ``delta`` can change is marked undecided.

Uncertainty model for the margins: the true plant is ``G (1 + Delta)`` with a causal LTI
``Delta``; its lifted matrix stays lower-triangular and its diagonal ``C Bu`` changes by the
factor ``1 + Delta_0`` (``|Delta_0| <= sup |Delta|``), so only that factor moves the spectral
radius, while ``||I - gamma H||_2`` moves by at most ``gamma ||H||_2 delta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar

from smcilc.optim.check import FAIL, PASS, Check, status_of
from smcilc.optim.powers import MatrixPowers, norm2, triangular_relations
from smcilc.optim.problem import PredictedRmsProblem, validate_lifted_matrix
from smcilc.optim.structured import is_structured, lifted_diagonal

__all__ = [
    "MONOTONE",
    "THEOREM1",
    "GainInterval",
    "below_one_interval",
    "causal_part",
    "causality_deviation",
    "check_monotone",
    "check_theorem1",
    "check_theorem2",
    "delta_v_interval",
    "diagonal_margin",
    "markov_symbol",
    "norm_interval",
    "theorem1_interval",
    "theorem2_bound",
    "toeplitz_deviation",
]

_LOG_RTOL = 1e-8  # rounding allowance on log ||A^k|| in the power relations
THEOREM1 = "Theorem 1: rho(I - gamma H) < 1 (diagonal vs matrix powers)"
MONOTONE = "monotone: ||I - gamma H||_2 < 1 (bound (19) finite)"


# ---------------------------------------------------------------- intervals
@dataclass(frozen=True)
class GainInterval:
    """Open interval ``(lo, hi)`` of gains, minus isolated ``excluded`` points.

    Attributes
    ----------
    lo, hi : float
        Endpoints (may be infinite).  ``lo >= hi`` means empty.
    excluded : tuple of float
        Isolated points removed from the interval.
    """

    lo: float
    hi: float
    excluded: tuple[float, ...] = ()

    @property
    def empty(self) -> bool:
        """True if the interval contains no gain."""
        return not self.lo < self.hi

    def contains(self, g: float) -> bool:
        """Return whether ``g`` lies in the set."""
        return bool(self.lo < g < self.hi and all(g != x for x in self.excluded))

    def to_list(self) -> list[Any]:
        """Return ``[lo, hi]`` (JSON-able after :func:`smcilc.cosim.io.to_json_data`)."""
        return [self.lo, self.hi]


def causality_deviation(H: ArrayLike) -> float:
    """Largest entry above the diagonal of ``H`` relative to ``max |H|`` (0 for a causal plant)."""
    Hm = np.asarray(H, dtype=float)
    scale = float(np.max(np.abs(Hm))) or 1.0
    return float(np.max(np.abs(np.triu(Hm, 1)), initial=0.0)) / scale


def toeplitz_deviation(H: ArrayLike) -> float:
    """Largest deviation of ``tril(H)`` from the Toeplitz matrix of its first column, relative to ``max |H|``."""
    Hm = np.tril(np.asarray(H, dtype=float))
    n = Hm.shape[0]
    idx = np.subtract.outer(np.arange(n), np.arange(n))
    T = np.where(idx >= 0, Hm[np.clip(idx, 0, None), 0], 0.0)
    scale = float(np.max(np.abs(Hm))) or 1.0
    return float(np.max(np.abs(Hm - T))) / scale


def causal_part(H: NDArray[np.float64], uncertainty: float) -> tuple[NDArray[np.float64], float, bool]:
    """``(H used, causality deviation, projected)``: the upper part is dropped when within the uncertainty."""
    dev = causality_deviation(H)
    projected = 0.0 < dev <= uncertainty
    return (np.tril(H) if projected else H), dev, projected


def theorem1_interval(H: ArrayLike) -> GainInterval:
    """Set of ``gamma`` with ``rho(I - gamma D) < 1``, ``D`` the diagonal of ``H``, eq. (17).

    For a lower-triangular ``H`` the eigenvalues of ``I - gamma H`` are ``1 - gamma d_i``, so
    ``rho < 1`` iff ``0 < gamma d_i < 2`` for all ``i``: ``(0, min 2/d_i)`` for a positive
    diagonal.  The paper's strict ``0 < rho`` also removes the dead-beat gain ``1/d`` when every
    ``d_i`` is the same; it is listed in ``excluded`` (it converges, in at most N trials).

    Parameters
    ----------
    H : array_like
        Lifted matrix.

    Returns
    -------
    GainInterval
        The set (empty if some ``d_i = 0`` or the signs differ).
    """
    d = lifted_diagonal(H) if is_structured(H) else np.diag(validate_lifted_matrix(H))
    if np.any(d == 0.0) or (np.any(d > 0) and np.any(d < 0)):
        return GainInterval(0.0, 0.0)
    if d[0] > 0:
        lo, hi = 0.0, float(np.min(2.0 / d))
    else:
        lo, hi = float(np.max(2.0 / d)), 0.0
    excluded = (1.0 / float(d[0]),) if np.all(d == d[0]) else ()
    return GainInterval(lo, hi, excluded)


def diagonal_margin(gd: NDArray[np.float64]) -> float:
    """Relative change of ``C Bu`` that flips ``rho(I - gamma D) < 1`` (``gd = gamma d``)."""
    inside = (gd > 0.0) & (gd < 2.0)
    if np.all(inside):
        return float(min(1.0, np.min(2.0 / gd - 1.0)))
    need = np.where(gd >= 2.0, 1.0 - 2.0 / np.where(gd > 0, gd, 1.0), 1.0)[~inside]
    return float(np.max(need))


def check_theorem1(H: ArrayLike, gamma: float, uncertainty: float = 0.0,
                   powers: MatrixPowers | None = None) -> Check:
    """Theorem 1 (17): ``rho(I - gamma H) < 1``, from the diagonal and from the matrix powers.

    Two independent computations of the same verdict:

    * the diagonal: ``rho_D = max_i |1 - gamma d_i|`` (exact for a lower-triangular ``H``);
    * the powers: the first ``K = 2^j`` with ``||(I - gamma H)^K||_2 < 1``, found by
      normalised squaring (:class:`smcilc.optim.powers.MatrixPowers`) without reading the diagonal.

    For a lower-triangular matrix they are tied by ``rho_D^K <= ||A^K|| <= B_K`` (``B_K`` of
    :func:`smcilc.optim.powers.log_triangular_power_bound`): a contracting power must exist by the
    first ``K`` with ``B_K < 1`` when ``rho_D < 1``, and none may exist when ``rho_D >= 1``.  A
    matrix that is not triangular (a non-causal identification, a shifted or mis-read
    diagonal) breaks these relations and the check fails, although the diagonal alone
    would say "converges".  An upper part within the identification uncertainty is treated
    as noise and dropped (said in the values).

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gamma : float
        Learning gain of the linear (sliding / P-type) phase.
    uncertainty : float
        Relative identification uncertainty ``delta``.
    powers : MatrixPowers, optional
        Powers of ``I - gamma H`` already formed (reused for the transient growth).

    Returns
    -------
    Check
        Pass iff both computations say ``rho < 1``; ``decided`` is False when the margin on
        ``C Bu`` does not exceed ``delta`` or the powers could not settle it.
    """
    Hm, upper, projected = causal_part(validate_lifted_matrix(H), uncertainty)
    n = Hm.shape[0]
    A = np.eye(n) - gamma * Hm
    d = np.diag(Hm)
    rho_d = float(np.max(np.abs(1.0 - gamma * d)))
    iv = theorem1_interval(Hm)
    pw = powers if powers is not None else MatrixPowers(A)
    K, examined = pw.first_contracting_power()
    norm_lower = float(norm2(np.tril(A, -1)))
    broken, k_bound = triangular_relations(pw, rho_d, norm_lower, _LOG_RTOL)
    decided = True
    triangular = not np.any(np.triu(Hm, 1))
    proved_by_bound = False
    if rho_d < 1.0 and K is None:
        if k_bound is not None and examined >= k_bound:
            broken.append(f"no power up to {examined} contracts although the diagonal requires one by {k_bound}")
        elif k_bound is not None and triangular and not broken:
            # the squares lost the diagonal to rounding before K = k_bound; the bound itself is a proof for a
            # lower-triangular A whose powers obeyed both relations as far as they were formed
            proved_by_bound = True
        else:
            decided = False
    if rho_d >= 1.0 and K is not None:
        broken.append(f"||A^{K}|| < 1 although the diagonal gives rho = {rho_d:.6g} >= 1")
    agree = not broken
    ok = rho_d < 1.0 and agree
    margin = diagonal_margin(gamma * d)
    if agree and decided and margin <= uncertainty:
        decided = False
    last = len(pw.squares) - 1
    ln_last = pw.squares[last][1]
    gelfand = math.exp(ln_last / 2**last) if ln_last != -math.inf else 0.0
    if not agree:
        detail = ("The two computations DISAGREE (" + "; ".join(broken[:2]) + "): I - gamma H is not the "
                  "triangular matrix its diagonal describes, so rho from the diagonal cannot be trusted.")
    else:
        detail = (f"rho(I - gamma H) = {rho_d:.6g} from the diagonal; the powers "
                  + (f"contract from K = {K} (||A^K||^(1/K) = {math.exp(pw.squares[K.bit_length() - 1][1] / K):.6g})"
                     if K is not None else
                     f"obey both relations up to K = {examined}, where the squares lose the diagonal to rounding, and "
                     f"the triangular bound proves ||A^{k_bound}|| < 1" if proved_by_bound else
                     f"do not contract up to K = {examined}")
                  + ("" if decided else "; UNDECIDED: " + ("the power search could not settle it"
                                                          if rho_d < 1.0 and K is None
                                                          else f"margin {margin:.3g} <= uncertainty {uncertainty:.3g}"))
                  + f"; converges for gamma in ({iv.lo:.6g}, {iv.hi:.6g}).")
    return Check(
        name=THEOREM1,
        equation="(17)",
        answer="converges",
        status=status_of(ok),
        values={"gamma": gamma, "rho_diagonal": rho_d, "rho_positive": rho_d > 0.0, "interval": iv.to_list(),
                "dead_beat_gain": list(iv.excluded), "contracting_power": K, "powers_examined": examined,
                "powers_lost_precision": pw.lost, "gelfand_estimate": gelfand,
                "contracting_power_required_by": k_bound, "proved_by_triangular_bound": proved_by_bound,
                "relations_broken": broken,
                "causality_deviation": upper, "upper_part_dropped_as_noise": projected,
                "margin_relative_CBu": margin, "uncertainty": uncertainty},
        tolerance=_LOG_RTOL,
        detail=detail,
        decided=decided,
    )


# ---------------------------------------------------------------- monotone, (19)
def norm_interval(H: ArrayLike) -> GainInterval:
    """Set of ``gamma`` with ``||I - gamma H||_2 < 1`` (found numerically).

    ``f(gamma) = ||I - gamma H||_2`` is convex with ``f(0) = 1``, so the set is an open
    interval with one endpoint at 0, inside ``|gamma| < 2/||H||``, or empty.

    Parameters
    ----------
    H : array_like
        Lifted matrix.

    Returns
    -------
    GainInterval
        ``(0, hi)``, ``(lo, 0)`` or empty ``(0, 0)``.
    """
    Hm = np.asarray(H, dtype=float)
    eye = np.eye(Hm.shape[0])
    nH = float(norm2(Hm))
    if nH == 0.0:
        return GainInterval(0.0, 0.0)
    return below_one_interval(lambda g: float(norm2(eye - g * Hm)), 2.5 / nH)


def below_one_interval(norm: Any, bound: float) -> GainInterval:
    """Where a convex ``norm(gamma)`` with ``norm(0) = 1`` is below 1, searched in ``|gamma| < bound``.

    The set is an open interval with one endpoint at 0, or empty: the minimum is located first
    (bounded scalar search, plus two points next to 0), then the other endpoint by ``brentq``.
    """

    def f(g: float) -> float:
        return norm(g) - 1.0

    res = minimize_scalar(f, bounds=(-bound, bound), method="bounded", options={"xatol": 1e-6 * bound})
    gmin, fmin = float(res.x), float(res.fun)
    for g in (1e-6 * bound, -1e-6 * bound):  # minima near 0
        if f(g) < fmin:
            gmin, fmin = g, f(g)
    if not fmin < -1e-13 or gmin == 0.0:
        return GainInterval(0.0, 0.0)
    if gmin > 0:
        return GainInterval(0.0, float(brentq(f, gmin, bound, xtol=1e-12 * bound)))
    return GainInterval(float(brentq(f, -bound, gmin, xtol=1e-12 * bound)), 0.0)


def check_monotone(H: ArrayLike, gamma: float, uncertainty: float = 0.0) -> Check:
    """Monotone convergence and bound (19): ``||I - gamma H||_2 < 1``.

    (19) divides by ``1 - ||I - H Gamma||``; (17) bounds only the spectral radius, which for a
    non-normal ``H`` does not make this norm smaller than 1.  When it holds, ``||e_k||``
    decreases at every trial of the linear phase (nominal plant).

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gamma : float
        Learning gain.
    uncertainty : float
        Relative identification uncertainty ``delta``; the norm can move by ``gamma ||H||_2 delta``.

    Returns
    -------
    Check
        Pass iff the norm is below 1.
    """
    Hm, _, _ = causal_part(validate_lifted_matrix(H), uncertainty)
    nrm = float(norm2(np.eye(Hm.shape[0]) - gamma * Hm))
    spread = abs(gamma) * float(norm2(Hm)) * uncertainty
    margin = abs(1.0 - nrm)
    decided = margin > spread
    iv = norm_interval(Hm)
    ok = nrm < 1.0
    return Check(
        name=MONOTONE,
        equation="(19)",
        answer="monotone",
        status=status_of(ok),
        values={"gamma": gamma, "norm2": nrm, "interval": iv.to_list(), "empty": iv.empty,
                "amplification_19": 1.0 / (1.0 - nrm) if ok else math.inf, "margin": margin,
                "norm_change_under_uncertainty": spread},
        tolerance=0.0,
        detail=(f"||I - gamma H||_2 = {nrm:.6g}: the error norm "
                + ("decreases at every trial" if ok else "can grow from trial to trial (bound (19) is vacuous)")
                + "; the norm is below 1 for "
                + ("no gamma at all" if iv.empty else f"gamma in ({iv.lo:.6g}, {iv.hi:.6g})")
                + ("" if decided else f"; UNDECIDED: margin {margin:.3g} <= {spread:.3g} from the uncertainty")
                + "."),
        decided=decided,
    )


def markov_symbol(h: ArrayLike, n_grid: int) -> tuple[NDArray[np.float64], NDArray[np.complex128]]:
    """``G(e^{j w}) = sum_k h_k e^{-j k w}`` on ``w = 2 pi m / n_grid`` (rad/sample), by FFT.

    Parameters
    ----------
    h : array_like
        Markov parameters ``h_0 = C Bu, h_1 = C A Bu, ...``.
    n_grid : int
        Grid points on the unit circle (at least ``len(h)``).

    Returns
    -------
    tuple
        ``(w, G)``.
    """
    hv = np.asarray(h, dtype=float)
    return 2.0 * np.pi * np.arange(n_grid) / n_grid, np.fft.fft(hv, n_grid)


# ---------------------------------------------------------------- Theorem 2
def theorem2_bound(H: ArrayLike, e0: ArrayLike, alpha: float) -> tuple[float, NDArray[np.float64]]:
    """Bound (31) ``||e0|| / ||m||`` with ``m = H Tanh(|e0|^q) Sig^alpha(e0)``.

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    e0 : array_like
        Trial-0 error.
    alpha : float
        Exponent.

    Returns
    -------
    tuple
        ``(bound, m)``.
    """
    Hm = H if is_structured(H) else np.asarray(H, dtype=float)
    e = np.asarray(e0, dtype=float)
    s = np.tanh(np.abs(e) ** (1.0 - alpha)) * np.abs(e) ** alpha * np.sign(e)
    m = Hm @ s
    nm = float(np.linalg.norm(m))
    return (float(np.linalg.norm(e)) / nm if nm > 0 else math.inf), m


def delta_v_interval(problem: PredictedRmsProblem, l: float | None) -> tuple[GainInterval, NDArray[np.float64]]:  # noqa: E741
    """Exact set of ``gamma`` with ``dV(0) = ||e1_hat||^2 - ||e0||^2 < 0`` for fixed ``l``.

    The quadratic's coefficients come from CasADi
    (:meth:`smcilc.optim.problem.PredictedRmsProblem.delta_v_coefficients`); the roots use the
    cancellation-free formula.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    l : float or None
        Fixed disturbance gain.

    Returns
    -------
    tuple
        ``(interval, [A, B, C])``; an unbounded set has infinite endpoints.
    """
    A, B, C = problem.delta_v_coefficients(l)
    coeffs = np.array([A, B, C])
    if A > 0.0:
        disc = B * B - 4.0 * A * C
        if disc <= 0.0:
            return GainInterval(0.0, 0.0), coeffs
        sq = math.sqrt(disc)
        qv = -0.5 * (B + math.copysign(sq, B)) if B != 0.0 else 0.5 * sq
        r1 = qv / A
        r2 = C / qv if qv != 0.0 else -r1
        lo, hi = sorted((r1, r2))
        return GainInterval(lo, hi), coeffs
    if B > 0.0:
        return GainInterval(-math.inf, -C / B), coeffs
    if B < 0.0:
        return GainInterval(-C / B, math.inf), coeffs
    return (GainInterval(-math.inf, math.inf) if C < 0 else GainInterval(0.0, 0.0)), coeffs


def check_theorem2(problem: PredictedRmsProblem, gamma: float, l: float | None,  # noqa: E741
                   uncertainty: float = 0.0) -> Check:
    """Theorem 2 as printed: (17) ``0 < rho(I - gamma H) < 1`` and (31) ``gamma < ||e0|| / ||m||``.

    A condition of the paper (part of ``paper_conditions``); the values hold the exact set where
    the predicted ``dV(0) < 0`` (CasADi) for comparison with what the theorem admits.

    Parameters
    ----------
    problem : PredictedRmsProblem
        The smc problem of trial 0 (its ``alpha`` gives ``m``).
    gamma, l : float
        Gains used.
    uncertainty : float
        Relative identification uncertainty ``delta`` (``||m||`` scales with ``H``).

    Returns
    -------
    Check
        Pass iff both conditions hold.
    """
    bound, m = theorem2_bound(problem.H, problem.e0, problem.alpha)
    d = lifted_diagonal(problem.H)
    rho = float(np.max(np.abs(1.0 - gamma * d)))
    ok17 = 0.0 < rho < 1.0
    ok31 = gamma < bound
    ex, coeffs = delta_v_interval(problem, None if problem.one_gain else l)
    margin31 = abs(bound - gamma) / abs(bound) if math.isfinite(bound) and bound != 0 else math.inf
    margin17 = diagonal_margin(gamma * d)
    decided = min(margin31, margin17) > uncertainty
    return Check(
        name="Theorem 2 as printed: (17) and gamma < ||e0|| / ||m||",
        equation="(17), (31)",
        answer="paper_conditions",
        status=PASS if ok17 and ok31 else FAIL,
        values={"gamma": gamma, "bound_31": bound, "norm_e0": float(np.linalg.norm(problem.e0)),
                "norm_m": float(np.linalg.norm(m)), "rho": rho, "holds_17": ok17, "holds_31": ok31,
                "exact_dV0_lt_0_set": ex.to_list(), "dV0_coefficients_ABC": coeffs,
                "margin_31_relative": margin31, "uncertainty": uncertainty},
        tolerance=0.0,
        detail=(f"gamma = {gamma:.6g} {'satisfies' if ok31 else 'violates'} (31) (bound {bound:.6g}) and "
                f"{'satisfies' if ok17 else 'violates'} (17) (rho = {rho:.6g}); the predicted dV(0) < 0 exactly for "
                f"gamma in ({ex.lo:.6g}, {ex.hi:.6g})" + ("" if decided else "; UNDECIDED within the uncertainty")
                + "."),
        decided=decided,
    )
