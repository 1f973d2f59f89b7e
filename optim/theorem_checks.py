"""Convergence: Theorem 1's interval, bound (19), Theorem 2 (31) and the exact DeltaV(0) < 0 set.

Notation (lifted SISO, see :mod:`optim.problem`): ``s`` is the per-sample
coefficient of ``gamma`` in the update (reaching term ``tanh(|e|^q) sig^a(e)`` or
``e`` in the boundary layer), ``a = -H s``, ``b = H theta_hat0``,
``c = e0 + theta_hat0``.  The law (34) gives ``e1_hat = gamma a - l b + c``; the
proof of Theorem 3 writes ``Phi = gamma a + l b + c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar

from optim.check import Check
from optim.problem import (
    PredictedRmsProblem,
    reaching_term,
    validate_lifted_matrix,
)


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
        """Return ``[lo, hi]`` (JSON-able after :func:`to_jsonable`)."""
        return [self.lo, self.hi]


def theorem1_interval(H: ArrayLike) -> GainInterval:
    """Exact set of ``gamma`` with ``0 < rho(I - gamma H) < 1``, eq. (17).

    ``H`` is lower-triangular, so the eigenvalues of ``I - gamma H`` are
    ``1 - gamma d_i`` with ``d = diag(H)`` (all equal to ``h0`` for a Toeplitz
    ``H``).  ``rho < 1`` iff ``0 < gamma d_i < 2`` for all ``i``; ``rho > 0``
    removes ``gamma = 1/h0`` when all ``d_i`` equal ``h0`` (dead-beat gain).
    For ``h0 > 0`` the set is ``(0, 2/h0) \\ {1/h0}``.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.

    Returns
    -------
    GainInterval
        The exact set (empty if some ``d_i = 0`` or the signs differ).
    """
    d = np.diag(validate_lifted_matrix(H))
    if np.any(d == 0.0) or (np.any(d > 0) and np.any(d < 0)):
        return GainInterval(0.0, 0.0)
    if d[0] > 0:
        lo, hi = 0.0, float(np.min(2.0 / d))
    else:
        lo, hi = float(np.max(2.0 / d)), 0.0
    excluded = (1.0 / float(d[0]),) if np.all(d == d[0]) else ()
    return GainInterval(lo, hi, excluded)


def check_theorem1(H: ArrayLike, gamma: float, n_grid: int = 61) -> list[Check]:
    """Check Theorem 1 (17) for ``gamma`` and confirm its interval numerically.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.
    gamma : float
        Gain used.
    n_grid : int
        Grid points for the numerical confirmation with ``numpy.linalg.eigvals``.

    Returns
    -------
    list of Check
        The condition for ``gamma`` and the numerical confirmation.

    Notes
    -----
    ``I - gamma H`` with a Toeplitz ``H`` has one eigenvalue of multiplicity
    ``N`` and is defective (Jordan-like); a general eigen-solver may perturb such
    eigenvalues by ``O(eps**(1/N))``.  LAPACK's balancing permutes triangular
    matrices to isolate every eigenvalue, so ``eigvals`` returns the diagonal
    here; the check measures the deviation from ``1 - gamma d_i`` and fails if it
    exceeds ``1e-9``, rather than trusting a general eigen-solver blindly.
    """
    Hm = validate_lifted_matrix(H)
    d = np.diag(Hm)
    iv = theorem1_interval(Hm)
    rho = float(np.max(np.abs(1.0 - gamma * d)))
    ok = 0.0 < rho < 1.0
    c1 = Check(
        name="spectral radius 0 < rho(I - gamma H) < 1",
        equation="(17)",
        values={"gamma": gamma, "rho": rho, "h0": float(d[0]), "interval": iv.to_list(),
                "excluded": list(iv.excluded)},
        tolerance=0.0,
        passed=ok,
        detail=(
            f"rho(I - gamma H) = |1 - gamma h0| = {rho:.6g} for gamma = {gamma:.6g}; "
            f"(17) holds exactly on ({iv.lo:.6g}, {iv.hi:.6g})"
            + (f" minus the dead-beat gain {iv.excluded[0]:.6g} (excluded by the strict 0 <)"
               if iv.excluded else "")
            + "."
        ),
    )
    # numerical confirmation on a grid around the interval
    if iv.empty:
        span = 2.0 / max(float(np.max(np.abs(d))), 1e-300)
        grid = np.linspace(-span, span, n_grid)
    else:
        w = iv.hi - iv.lo
        grid = np.linspace(iv.lo - 0.5 * w, iv.hi + 0.5 * w, n_grid)
        delta = 1e-6 * w
        extra = [iv.lo - delta, iv.lo + delta, iv.hi - delta, iv.hi + delta, *iv.excluded]
        grid = np.sort(np.r_[grid, extra])
    eye = np.eye(Hm.shape[0])
    rho_num = np.array([np.max(np.abs(np.linalg.eigvals(eye - g * Hm))) for g in grid])
    rho_ex = np.array([np.max(np.abs(1.0 - g * d)) for g in grid])
    dev = float(np.max(np.abs(rho_num - rho_ex)))
    inside_num = (rho_num > 1e-12) & (rho_num < 1.0)
    inside_ex = np.array([iv.contains(g) for g in grid])
    scale = max(abs(iv.lo), abs(iv.hi), 1e-300)
    far = np.array([
        min([abs(g - iv.lo), abs(g - iv.hi)]) > 1e-9 * scale for g in grid
    ])
    far |= np.isin(grid, iv.excluded)
    agree = bool(np.all(inside_num[far] == inside_ex[far]))
    ok2 = agree and dev <= 1e-9
    c2 = Check(
        name="Theorem 1 interval confirmed with numpy.linalg.eigvals",
        equation="(17)",
        values={"n_grid": int(grid.size), "grid_min": float(grid[0]), "grid_max": float(grid[-1]),
                "max_abs_dev_rho": dev, "classification_agrees": agree},
        tolerance=1e-9,
        passed=ok2,
        detail=(
            f"On {grid.size} gains the eigvals spectral radius deviates by at most {dev:.2e} "
            f"from |1 - gamma h0| and the interval classification "
            f"{'agrees' if agree else 'DISAGREES'}."
        ),
    )
    return [c1, c2]


def norm_interval(H: ArrayLike) -> GainInterval:
    """Set of ``gamma`` with ``||I - gamma H||_2 < 1`` (found numerically).

    ``f(gamma) = ||I - gamma H||_2`` is convex with ``f(0) = 1`` and
    ``f(gamma) >= |gamma| ||H|| - 1``, so the set is an open interval with one
    endpoint at 0, inside ``|gamma| < 2/||H||``, or empty.  It is non-empty on
    the positive side when ``H + H'`` is positive definite.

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
    nH = float(np.linalg.norm(Hm, 2))
    if nH == 0.0:
        return GainInterval(0.0, 0.0)

    def f(g: float) -> float:
        return float(np.linalg.norm(eye - g * Hm, 2)) - 1.0

    bound = 2.5 / nH
    res = minimize_scalar(f, bounds=(-bound, bound), method="bounded",
                          options={"xatol": 1e-12 * bound})
    gmin = float(res.x)
    fmin = float(res.fun)
    # refine: probe small steps to the right and left to catch minima near 0
    for g in (1e-6 * bound, -1e-6 * bound):
        if f(g) < fmin:
            gmin, fmin = g, f(g)
    if not fmin < -1e-13 or gmin == 0.0:
        return GainInterval(0.0, 0.0)
    if gmin > 0:
        return GainInterval(0.0, float(brentq(f, gmin, bound, xtol=1e-14 * bound)))
    return GainInterval(float(brentq(f, -bound, gmin, xtol=1e-14 * bound)), 0.0)


def check_bound19(H: ArrayLike, gamma: float) -> Check:
    """Check that bound (19) is finite: ``||I - gamma H||_2 < 1``.

    (19) divides by ``1 - ||I - H Gamma||``; (17) bounds only the spectral radius,
    which for a non-normal ``H`` does not imply this norm condition.

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gamma : float
        Gain used.

    Returns
    -------
    Check
        Outcome, with the numerically found interval.
    """
    Hm = np.asarray(H, dtype=float)
    nrm = float(np.linalg.norm(np.eye(Hm.shape[0]) - gamma * Hm, 2))
    iv = norm_interval(Hm)
    t1 = theorem1_interval(Hm)
    ok = nrm < 1.0
    lam = float(np.linalg.eigvalsh(Hm + Hm.T)[0])
    narrower = iv.empty or iv.lo > t1.lo or iv.hi < t1.hi
    return Check(
        name="bound (19) finite: ||I - gamma H||_2 < 1",
        equation="(19)",
        values={"gamma": gamma, "norm2": nrm, "interval": iv.to_list(), "empty": iv.empty,
                "theorem1_interval": t1.to_list(), "lambda_min_H_plus_HT": lam,
                "amplification": 1.0 / (1.0 - nrm) if ok else math.inf},
        tolerance=0.0,
        passed=ok,
        detail=(
            f"||I - gamma H||_2 = {nrm:.6g}; the norm condition holds on "
            + ("no gamma at all (empty set)" if iv.empty else f"({iv.lo:.6g}, {iv.hi:.6g})")
            + f", whereas (17) allows ({t1.lo:.6g}, {t1.hi:.6g})"
            + (", so (17) alone does not make (19) finite." if narrower else ".")
        ),
    )


# ---------------------------------------------------------------- Theorem 2
def theorem2_bound(H: ArrayLike, e0: ArrayLike, alpha: float) -> tuple[float, NDArray[np.float64]]:
    """Bound (31) ``||e0|| / ||m||`` with ``m = H Tanh(|e0|^q) Sig^a(e0)``.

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
    Hm = np.asarray(H, dtype=float)
    e = np.asarray(e0, dtype=float)
    m = Hm @ reaching_term(e, alpha)
    nm = float(np.linalg.norm(m))
    return (float(np.linalg.norm(e)) / nm if nm > 0 else math.inf), m


def delta_v_interval(problem: PredictedRmsProblem, l: float | None) -> tuple[GainInterval, NDArray[np.float64]]:  # noqa: E741
    """Exact set of ``gamma`` with ``dV(0) = ||e1_hat||^2 - ||e0||^2 < 0``.

    The quadratic's coefficients come from CasADi
    (:meth:`PredictedRmsProblem.delta_v_coefficients`); the roots use the
    cancellation-free formula.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem (its phase mode defines ``m``).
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


def _minus(x: tuple[float, float], y: tuple[float, float]) -> list[list[float]]:
    """Open interval ``x`` minus open interval ``y`` (up to boundary points)."""
    lo, hi = x
    if not lo < hi:
        return []
    a, b = y
    if not a < b or b <= lo or a >= hi:
        return [[lo, hi]]
    out = []
    if a > lo:
        out.append([lo, a])
    if b < hi:
        out.append([b, hi])
    return out


def _fmt(ivs: list[list[float]]) -> str:
    return " u ".join(f"({a:.6g}, {b:.6g})" for a, b in ivs)


def check_theorem2(
    problem: PredictedRmsProblem, gamma: float, l: float | None  # noqa: E741
) -> list[Check]:
    """Check Theorem 2 (31) and the exact reaching condition (26) for the gains.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gamma : float
        Learning gain used.
    l : float or None
        Disturbance gain used.

    Returns
    -------
    list of Check
        (31) with (17) for ``gamma``; exact ``dV(0) < 0`` for ``(gamma, l)``, whose
        values list where the stated bound and the exact set disagree.
    """
    bound, m = theorem2_bound(problem.H, problem.e0, problem.alpha)
    t1 = theorem1_interval(problem.H)
    ok31 = gamma < bound
    ok17 = t1.contains(gamma)
    thm2 = (t1.lo, min(t1.hi, bound))  # conditions 1 and 2 of Theorem 2
    ex, coeffs = delta_v_interval(problem, l)
    exact = (ex.lo, ex.hi)
    bound_only_bad = _minus((-math.inf, bound), exact)
    admitted_bad = _minus(thm2, exact)
    excluded_good = _minus(exact, thm2)
    e0 = problem.e0
    mte = float(m @ e0)
    nominal_hi = 2.0 * mte / float(m @ m) if float(m @ m) > 0 else math.nan
    c1 = Check(
        name="Theorem 2: gamma < ||e0|| / ||m|| and (17)",
        equation="(31)",
        values={"gamma": gamma, "bound_31": bound, "norm_e0": float(np.linalg.norm(e0)),
                "norm_m": float(np.linalg.norm(m)), "theorem1_holds": ok17,
                "theorem2_set": list(thm2), "exact_dV_set": ex.to_list(),
                "admitted_by_31_alone_but_dV_ge_0": bound_only_bad,
                "admitted_by_theorem2_but_dV_ge_0": admitted_bad,
                "dV_lt_0_but_excluded_by_theorem2": excluded_good},
        tolerance=0.0,
        passed=ok31 and ok17,
        detail=(
            f"gamma = {gamma:.6g} {'satisfies' if ok31 else 'violates'} (31) (bound "
            f"{bound:.6g}) and {'satisfies' if ok17 else 'violates'} (17); the exact "
            f"dV(0) < 0 set is ({ex.lo:.6g}, {ex.hi:.6g}) while Theorem 2 admits "
            f"({thm2[0]:.6g}, {thm2[1]:.6g})"
            + (f", i.e. it admits {_fmt(admitted_bad)} where dV(0) >= 0 (not sufficient here)"
               if admitted_bad else "")
            + (f" and excludes {_fmt(excluded_good)} where dV(0) < 0" if excluded_good else "")
            + "; (31) alone admits every gamma below the bound, including gamma <= 0."
        ),
    )
    A, B, C = coeffs
    dv = float(A * gamma**2 + B * gamma + C)
    dv_direct = float(problem.N * problem.objective(gamma, l) - e0 @ e0)
    ok26 = dv_direct < 0.0
    c2 = Check(
        name="exact reaching condition dV(0) < 0",
        equation="(26)-(28)",
        values={"gamma": gamma, "l": math.nan if l is None else l, "dV0": dv_direct,
                "dV0_from_quadratic": dv, "coefficients_ABC": coeffs,
                "interval": ex.to_list(), "nominal_upper_2mTe0_over_mTm": nominal_hi,
                "mode": problem.mode, "n_sliding_samples": int(problem.sliding.sum())},
        tolerance=0.0,
        passed=ok26,
        detail=(
            f"dV(0) = {dv_direct:.6g} for the used gains (predicted error, theta_0 replaced "
            f"by theta_hat0); dV(0) < 0 exactly for gamma in ({ex.lo:.6g}, {ex.hi:.6g})."
        ),
    )
    return [c1, c2]
