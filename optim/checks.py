"""Checks of the paper's gain formula and convergence conditions.

Every check returns a :class:`Check` (plain data: name, paper equation,
values used, tolerance, pass flag, one-sentence detail).  Checks that compare
the paper *as printed* with the law it states may fail on correct data; such a
failure is a finding about the paper, and the detail says which definition
differs.

Helpers at the end return curves for plotting (no plotting here).

Notation (lifted SISO, see :mod:`optim.problem`): ``s`` is the per-sample
coefficient of ``gamma`` in the update (reaching term ``tanh(|e|^q) sig^a(e)`` or
``e`` in the boundary layer), ``a = -H s``, ``b = H theta_hat0``,
``c = e0 + theta_hat0``.  The law (34) gives ``e1_hat = gamma a - l b + c``; the
proof of Theorem 3 writes ``Phi = gamma a + l b + c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar

from optim.problem import (
    PredictedRmsProblem,
    ProblemSolution,
    as_gain_vector,
    reaching_term,
    validate_lifted_matrix,
)

__all__ = [
    "Check",
    "ClosedFormGains",
    "Curves",
    "GainInterval",
    "JGrid",
    "Lemma1Ratios",
    "check_bound19",
    "check_closed_form",
    "check_gains_used",
    "check_hessian_pd",
    "check_lemma1",
    "check_observer_gains",
    "check_paper_l_sign",
    "check_pi_nonzero",
    "check_theorem1",
    "check_theorem2",
    "closed_form_gains",
    "delta_v_curve",
    "delta_v_interval",
    "from_jsonable",
    "j_grid",
    "lemma1_ratios",
    "norm_interval",
    "spectral_curves",
    "theorem1_interval",
    "theorem2_bound",
    "to_jsonable",
]

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def to_jsonable(obj: Any) -> Any:
    """Convert numpy data to plain JSON types.

    Arrays become (nested) lists, numpy scalars become ``float``/``int``/``bool``,
    tuples become lists and non-finite floats become the strings ``"inf"``,
    ``"-inf"`` and ``"nan"`` (plain JSON has no non-finite numbers).

    Parameters
    ----------
    obj : Any
        Object to convert.

    Returns
    -------
    Any
        JSON-serialisable equivalent.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"cannot convert {type(obj).__name__} to JSON")


def from_jsonable(obj: Any) -> Any:
    """Inverse of :func:`to_jsonable` for check values.

    The strings ``"inf"``, ``"-inf"`` and ``"nan"`` are read back as floats; all
    other values are returned unchanged (lists stay lists).

    Parameters
    ----------
    obj : Any
        Parsed JSON value.

    Returns
    -------
    Any
        Value with non-finite floats restored.
    """
    if isinstance(obj, dict):
        return {k: from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    if isinstance(obj, str) and obj in _NONFINITE:
        return _NONFINITE[obj]
    return obj


@dataclass
class Check:
    """Result of one verification step.

    Attributes
    ----------
    name : str
        Short identifier.
    equation : str
        Paper equation number(s), e.g. ``"(32)"``.
    values : dict
        JSON-able numbers/lists the check used (converted on construction).
    tolerance : float
        Tolerance applied (relative unless the detail says otherwise; 0 for strict
        inequalities).
    passed : bool
        Outcome.
    detail : str
        One sentence explaining the outcome.
    """

    name: str
    equation: str
    values: dict[str, Any]
    tolerance: float
    passed: bool
    detail: str

    def __post_init__(self) -> None:
        self.values = to_jsonable(self.values)
        self.tolerance = float(self.tolerance)
        self.passed = bool(self.passed)

    def to_dict(self) -> dict[str, Any]:
        """Return the check as a JSON-able dict."""
        return {
            "name": self.name,
            "equation": self.equation,
            "values": self.values,
            "tolerance": to_jsonable(self.tolerance),
            "passed": self.passed,
            "detail": self.detail,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Check:
        """Build a check from :meth:`to_dict` output."""
        return cls(
            name=d["name"],
            equation=d["equation"],
            values=from_jsonable(d["values"]),
            tolerance=from_jsonable(d["tolerance"]),
            passed=d["passed"],
            detail=d["detail"],
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Check):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def _close(x: float, y: float, rtol: float, atol: float = 0.0) -> bool:
    return bool(abs(x - y) <= atol + rtol * max(abs(x), abs(y)))


def _rel(x: float, y: float) -> float:
    den = max(abs(x), abs(y))
    return 0.0 if den == 0.0 else abs(x - y) / den


# ---------------------------------------------------------------- Theorem 3
@dataclass(frozen=True)
class ClosedFormGains:
    """Closed form (32) of Theorem 3, evaluated as printed.

    Attributes
    ----------
    gamma : float
        ``Pi1 / Pi`` (two gains) or ``-a'c / a'a`` (one gain, ``b = 0``).
    l_paper : float
        ``Pi2 / Pi`` as printed (minimiser of ``||gamma a + l b + c||``).
    l_law : float
        ``-l_paper``: minimiser of the law's ``||gamma a - l b + c||`` (34).
    Pi, Pi1, Pi2 : float
        Determinants of (32)/(40).
    aa, ab, bb, ac, cb : float
        Inner products of ``a, b, c``.
    one_gain : bool
        ``b`` identically zero (nominal case); (32) is then ``0/0``.
    """

    gamma: float
    l_paper: float
    l_law: float
    Pi: float
    Pi1: float
    Pi2: float
    aa: float
    ab: float
    bb: float
    ac: float
    cb: float
    one_gain: bool


def closed_form_gains(
    H: ArrayLike,
    e0: ArrayLike,
    theta_hat0: ArrayLike,
    alpha: float,
    shape: ArrayLike | None = None,
) -> ClosedFormGains:
    """Evaluate the paper's closed form (32).

    Parameters
    ----------
    H : array_like
        Lifted matrix ``(N, N)``.
    e0 : array_like
        Trial-0 error.
    theta_hat0 : array_like
        Observer estimate ``K e0 - z0``.
    alpha : float
        Exponent of ``sig_alpha``.
    shape : array_like, optional
        Per-sample coefficient of ``gamma`` (default: the reaching term at every
        sample, which is the paper's ``Tanh(|e0|^q) Sig^a(e0)``).  Passing the
        boundary-layer coefficient generalises (32) to the switched law.

    Returns
    -------
    ClosedFormGains
        Gains and the intermediate quantities.
    """
    Hm = np.asarray(H, dtype=float)
    e = np.asarray(e0, dtype=float)
    th = np.asarray(theta_hat0, dtype=float)
    s = reaching_term(e, alpha) if shape is None else np.asarray(shape, dtype=float)
    a = -Hm @ s
    b = Hm @ th
    c = e + th
    aa, ab, bb, ac, cb = (float(v) for v in (a @ a, a @ b, b @ b, a @ c, c @ b))
    Pi = aa * bb - ab * ab
    Pi1 = ab * cb - bb * ac
    Pi2 = ab * ac - aa * cb
    one_gain = not bool(np.any(b))
    if one_gain:
        gamma = -ac / aa if aa != 0.0 else math.nan
        return ClosedFormGains(gamma, math.nan, math.nan, Pi, Pi1, Pi2, aa, ab, bb, ac, cb, True)
    gamma = Pi1 / Pi if Pi != 0.0 else math.nan
    lp = Pi2 / Pi if Pi != 0.0 else math.nan
    return ClosedFormGains(gamma, lp, -lp, Pi, Pi1, Pi2, aa, ab, bb, ac, cb, False)


def check_closed_form(
    problem: PredictedRmsProblem,
    solution: ProblemSolution,
    closed: ClosedFormGains,
    rtol_exact: float = 1e-6,
    rtol_nlp: float = 1e-4,
) -> list[Check]:
    """Compare closed form (32), exact stationarity (39) and ipopt, per quantity.

    The closed-form ``l`` compared here is the law-consistent ``-Pi2/Pi``; the
    printed sign is examined by :func:`check_paper_l_sign`.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    solution : ProblemSolution
        Its solution.
    closed : ClosedFormGains
        Output of :func:`closed_form_gains` (with the problem's ``shape``).
    rtol_exact : float
        Relative tolerance closed form vs exact.
    rtol_nlp : float
        Relative tolerance NLP vs exact.

    Returns
    -------
    list of Check
        Checks for gamma, l (two-gain case) and J.
    """
    checks: list[Check] = []
    J_cf = problem.objective(closed.gamma, None if solution.one_gain else closed.l_law)
    pairs: list[tuple[str, float, float, float]] = [
        ("gamma", closed.gamma, solution.gamma, solution.nlp_gamma),
    ]
    if not solution.one_gain:
        pairs.append(("l", closed.l_law, solution.l, solution.nlp_l))
    pairs.append(("J", J_cf, solution.J, solution.nlp_J))
    eq = "(32)" if not solution.one_gain else "(38)-(39)"
    for q, cf, ex, nl in pairs:
        ok_cf = _close(cf, ex, rtol_exact)
        checks.append(
            Check(
                name=f"{q}: closed form vs exact stationarity",
                equation=f"{eq}, (39)",
                values={"closed_form": cf, "exact": ex, "rel_diff": _rel(cf, ex),
                        "sign_convention": "law (34): l_closed = -Pi2/Pi"},
                tolerance=rtol_exact,
                passed=ok_cf,
                detail=(
                    f"{q} from the closed form {'agrees' if ok_cf else 'disagrees'} with the "
                    f"exact CasADi stationarity solution (rel. diff {_rel(cf, ex):.2e})."
                ),
            )
        )
        ok_nl = _close(nl, ex, rtol_nlp, atol=1e-14) and solution.nlp_success
        checks.append(
            Check(
                name=f"{q}: NLP (ipopt) vs exact stationarity",
                equation="(37)",
                values={"nlp": nl, "exact": ex, "rel_diff": _rel(nl, ex),
                        "nlp_status": solution.nlp_status,
                        "nlp_iterations": solution.nlp_iterations},
                tolerance=rtol_nlp,
                passed=ok_nl,
                detail=(
                    f"ipopt ({solution.nlp_status}, {solution.nlp_iterations} it.) gives {q} "
                    f"{'equal to' if ok_nl else 'different from'} the exact optimum "
                    f"(rel. diff {_rel(nl, ex):.2e})."
                ),
            )
        )
    grad_ok = bool(np.all(np.abs(solution.gradient) <= 1e-8 * max(1.0, abs(solution.J))))
    checks.append(
        Check(
            name="gradient vanishes at the exact optimum",
            equation="(38)",
            values={"gradient": solution.gradient,
                    "stationarity_linear": solution.stationarity_linear},
            tolerance=1e-8,
            passed=grad_ok and solution.stationarity_linear,
            detail=(
                "The symbolic gradient is "
                f"{'zero' if grad_ok else 'not zero'} at the optimum and the stationarity "
                f"system is {'linear' if solution.stationarity_linear else 'NOT linear'} "
                "in the gains."
            ),
        )
    )
    return checks


def check_paper_l_sign(
    problem: PredictedRmsProblem,
    solution: ProblemSolution,
    closed: ClosedFormGains,
    rtol: float = 1e-6,
) -> Check:
    """Compare the printed ``l* = Pi2/Pi`` with the law-consistent optimum.

    The proof of Theorem 3 minimises ``||gamma a + l b + c||`` (``Phi`` after (37))
    while (34) and (36) give ``e1_hat = gamma a - l b + c`` (``-H L theta_hat0``).
    Hence the printed ``l*`` has the wrong sign for the stated law; ``gamma*`` is
    unaffected.  The check fails whenever the two differ.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    solution : ProblemSolution
        Its exact solution.
    closed : ClosedFormGains
        Closed form evaluated as printed.
    rtol : float
        Relative tolerance.

    Returns
    -------
    Check
        Pass iff the printed ``l*`` equals the law's optimum (or one-gain case).
    """
    if solution.one_gain:
        return Check(
            name="paper l* vs law-consistent l*",
            equation="(32), (34)",
            values={"one_gain": True},
            tolerance=rtol,
            passed=True,
            detail="Not applicable: theta_hat0 = 0, so l is absent (nominal one-gain case).",
        )
    J_paper = problem.objective(closed.gamma, closed.l_paper)
    same = _close(closed.l_paper, solution.l, rtol)
    return Check(
        name="paper l* vs law-consistent l*",
        equation="(32), (34)",
        values={
            "l_paper_printed": closed.l_paper,
            "l_law_optimum": solution.l,
            "ratio": closed.l_paper / solution.l if solution.l != 0.0 else math.nan,
            "J_at_law_optimum": solution.J,
            "J_law_at_paper_gains": J_paper,
            "Pi2": closed.Pi2,
            "Pi": closed.Pi,
        },
        tolerance=rtol,
        passed=same,
        detail=(
            "The printed l* = Pi2/Pi agrees with the law's optimum."
            if same
            else (
                f"DISAGREEMENT: printed l* = Pi2/Pi = {closed.l_paper:.6g} but the law (34) "
                f"optimum is l* = {solution.l:.6g} = -Pi2/Pi, because the proof's "
                "Phi = gamma a + l b + c uses +l H theta_hat0 while (34)/(36) have "
                f"-l H theta_hat0; using the printed l raises J from {solution.J:.6g} to "
                f"{J_paper:.6g}."
            )
        ),
    )


def check_pi_nonzero(closed: ClosedFormGains, solution: ProblemSolution, rtol: float = 1e-10) -> Check:
    """Check (40): ``Pi != 0`` (two gains) or ``a'a > 0`` (one gain).

    ``Pi = 0`` iff ``a`` and ``b`` are parallel (Cauchy-Schwarz), not "iff
    ``a = b``" as (40) states.  ``Pi`` is tested relative to ``a'a b'b``.

    Parameters
    ----------
    closed : ClosedFormGains
        Closed-form quantities.
    solution : ProblemSolution
        Exact solution (its ``Pi`` comes from the symbolic Hessian).
    rtol : float
        ``Pi`` must exceed ``rtol * a'a * b'b``.

    Returns
    -------
    Check
        Outcome.
    """
    if closed.one_gain:
        ok = closed.aa > 0.0
        return Check(
            name="Pi != 0 (one-gain: a'a > 0)",
            equation="(40)",
            values={"Pi": closed.Pi, "aa": closed.aa, "bb": closed.bb},
            tolerance=rtol,
            passed=ok,
            detail=(
                "b = H theta_hat0 = 0 so Pi = 0 and (32) is 0/0; the one-gain problem "
                f"gamma* = -a'c/a'a is {'well posed' if ok else 'ill posed'} (a'a = "
                f"{closed.aa:.3g})."
            ),
        )
    scale = closed.aa * closed.bb
    ok = closed.Pi > rtol * scale
    cos2 = closed.ab**2 / scale if scale > 0 else math.nan
    return Check(
        name="Pi != 0",
        equation="(40)",
        values={"Pi": closed.Pi, "Pi_from_hessian": solution.Pi, "aa_bb": scale,
                "cos2_ab": cos2},
        tolerance=rtol,
        passed=ok,
        detail=(
            f"Pi = {closed.Pi:.6g} (Hessian gives {solution.Pi:.6g}); "
            f"{'a and b are linearly independent' if ok else 'a and b are (nearly) parallel'}"
            ", which is what (40) needs (a != b, as printed, is not enough)."
        ),
    )


def check_hessian_pd(solution: ProblemSolution, rtol: float = 1e-12) -> Check:
    """Check (41): the Hessian of ``J`` is positive definite at the optimum.

    Parameters
    ----------
    solution : ProblemSolution
        Exact solution.
    rtol : float
        Smallest eigenvalue must exceed ``rtol`` times the largest.

    Returns
    -------
    Check
        Outcome.
    """
    eig = solution.eigenvalues
    ok = bool(eig[0] > rtol * max(abs(eig[-1]), 1e-300))
    return Check(
        name="Hessian positive definite",
        equation="(41)",
        values={"hessian": solution.hessian, "eigenvalues": eig},
        tolerance=rtol,
        passed=ok,
        detail=(
            f"Hessian eigenvalues {np.array2string(eig, precision=4)}: the stationary point "
            f"is {'a strict minimum' if ok else 'NOT a strict minimum'}."
        ),
    )


def check_gains_used(
    solution: ProblemSolution, gamma_used: float, l_used: float | None, rtol: float = 1e-6
) -> Check:
    """Check that the gains used are the law-consistent predicted-RMS optimum.

    Parameters
    ----------
    solution : ProblemSolution
        Exact solution.
    gamma_used, l_used : float
        Gains used by the campaign (``l_used`` ignored for one gain).
    rtol : float
        Relative tolerance.

    Returns
    -------
    Check
        Outcome.
    """
    ok = _close(gamma_used, solution.gamma, rtol)
    vals: dict[str, Any] = {"gamma_used": gamma_used, "gamma_opt": solution.gamma}
    if not solution.one_gain:
        lu = math.nan if l_used is None else float(l_used)
        ok = ok and _close(lu, solution.l, rtol)
        vals.update(l_used=lu, l_opt=solution.l)
    return Check(
        name="gains used equal the predicted-RMS optimum",
        equation="(32)",
        values=vals,
        tolerance=rtol,
        passed=ok,
        detail=(
            "The gains used are the law-consistent Theorem 3 optimum."
            if ok
            else "The gains used differ from the law-consistent Theorem 3 optimum."
        ),
    )


def check_observer_gains(K: ArrayLike, n: int) -> Check:
    """Check the observer gain condition ``|1 - k_i| < 1`` of (9).

    Parameters
    ----------
    K : array_like
        Observer gains.
    n : int
        Trial length.

    Returns
    -------
    Check
        Outcome.
    """
    k = as_gain_vector(K, n)
    mu = np.abs(1.0 - k)
    ok = bool(np.all(mu < 1.0))
    return Check(
        name="observer gains |1 - k_i| < 1",
        equation="(9)",
        values={"max_abs_mu": float(mu.max()), "k_min": float(k.min()), "k_max": float(k.max())},
        tolerance=0.0,
        passed=ok,
        detail=f"max |1 - k_i| = {mu.max():.4g}, so the observer is {'stable' if ok else 'NOT stable'}.",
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


# ---------------------------------------------------------------- Lemma 1
@dataclass(frozen=True)
class Lemma1Ratios:
    """Per-trial worst ratio ``max_j |theta_tilde_k^j| / bound_k^j``.

    Attributes
    ----------
    trial : numpy.ndarray
        Trial indices ``k``.
    intermediate : numpy.ndarray
        Ratio to the proof's bound ``(kappa - beta)|mu|^(k-1) + beta/(1-|mu|)``
        (``nan`` at ``k = 0``, where the printed bound indexes ``k+1``).
    asymptotic : numpy.ndarray
        Ratio to (12), ``beta/(1-|mu|)``.
    recursion : numpy.ndarray
        Ratio to the bound implied by the observer recursion,
        ``|mu|^k |theta_tilde_0| + beta (1-|mu|^k)/(1-|mu|)``.
    kappa, beta_theta : float
        ``||theta_hat_0||_2`` and the measured ``max_k ||theta_(k+1) - theta_k||_2``.
    """

    trial: NDArray[np.int_]
    intermediate: NDArray[np.float64]
    asymptotic: NDArray[np.float64]
    recursion: NDArray[np.float64]
    kappa: float
    beta_theta: float


def lemma1_ratios(theta: ArrayLike, theta_hat: ArrayLike, K: ArrayLike) -> Lemma1Ratios:
    """Compute the Lemma 1 bound ratios over a campaign.

    Parameters
    ----------
    theta : array_like
        True ``theta_k``, shape ``(trials, N)``.
    theta_hat : array_like
        Observer estimates ``theta_hat_k``, same shape.
    K : array_like
        Observer gains.

    Returns
    -------
    Lemma1Ratios
        Ratios per trial (values > 1 violate the bound).
    """
    th = np.atleast_2d(np.asarray(theta, dtype=float))
    tk = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    if th.shape != tk.shape:
        raise ValueError(f"theta {th.shape} and theta_hat {tk.shape} must have the same shape")
    T, n = th.shape
    mu = np.abs(1.0 - as_gain_vector(K, n))
    err = np.abs(th - tk)
    beta = float(np.max(np.linalg.norm(np.diff(th, axis=0), axis=1))) if T > 1 else 0.0
    kappa = float(np.linalg.norm(tk[0]))
    k = np.arange(T)
    with np.errstate(divide="ignore", invalid="ignore"):
        asym = beta / (1.0 - mu)
        inter = (kappa - beta) * mu[None, :] ** np.maximum(k - 1, 0)[:, None] + asym[None, :]
        inter[0] = np.nan
        powk = mu[None, :] ** k[:, None]
        rec = powk * err[0][None, :] + beta * (1.0 - powk) / (1.0 - mu[None, :])

        def worst(bnd: NDArray[np.float64]) -> NDArray[np.float64]:
            r = np.where(err == 0.0, 0.0, err / bnd)
            r = np.where(bnd <= 0.0, np.where(err > 0.0, np.inf, 0.0), r)
            return np.max(r, axis=1)

        r_inter = worst(inter)
        r_inter[0] = np.nan
    return Lemma1Ratios(k, r_inter, worst(asym[None, :] + 0 * err), worst(rec), kappa, beta)


def check_lemma1(
    theta: ArrayLike,
    theta_hat: ArrayLike,
    K: ArrayLike,
    rtol: float = 1e-9,
) -> list[Check]:
    """Check Lemma 1 (12) on campaign data.

    Quantities (all measured from the data, not a-priori bounds):
    ``theta_tilde_k = theta_k - theta_hat_k``; ``mu_j = 1 - k_j``;
    ``beta_theta = max_k ||theta_(k+1) - theta_k||_2`` over the campaign (the
    paper's (11) uses the a-priori ``4 beta_W``); ``kappa = ||theta_hat_0||_2``
    as in (10).  The proof's bound for ``theta_tilde_(k+1)`` has exponent ``k``;
    it is applied to trial ``k >= 1`` with exponent ``k - 1`` exactly as printed.

    Parameters
    ----------
    theta : array_like
        True ``theta_k``, shape ``(trials, N)``.
    theta_hat : array_like
        Estimates, same shape.
    K : array_like
        Observer gains.
    rtol : float
        Ratio allowed up to ``1 + rtol``.

    Returns
    -------
    list of Check
        Recursion-implied bound (consistency of the data with (9)), the proof's
        intermediate bound and (12).  Values contain the per-trial worst ratios.
    """
    th = np.atleast_2d(np.asarray(theta, dtype=float))
    tk = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    r = lemma1_ratios(th, tk, K)
    n = th.shape[1]
    kv = as_gain_vector(K, n)
    mu = 1.0 - kv
    resid = tk[1:] - ((1.0 - kv) * tk[:-1] + kv * th[:-1])
    res_max = float(np.max(np.abs(resid))) if th.shape[0] > 1 else 0.0
    tt0 = float(np.max(np.abs(th[0] - tk[0])))
    common = {"kappa_norm_theta_hat0": r.kappa, "beta_theta_measured": r.beta_theta,
              "max_abs_mu": float(np.max(np.abs(mu))), "min_abs_mu": float(np.min(np.abs(mu))),
              "max_abs_theta_tilde0": tt0, "trials": int(th.shape[0]),
              "proof_step_valid_abs_mu_ge_half": bool(np.all(np.abs(mu) >= 0.5))}
    lim = 1.0 + rtol

    def first_bad(ratios: NDArray[np.float64]) -> int:
        bad = np.nonzero(ratios > lim)[0]
        return int(bad[0]) if bad.size else -1

    rec_ok = bool(np.all(r.recursion <= lim))
    c_rec = Check(
        name="observer error recursion bound",
        equation="(9), Lemma 1 proof",
        values={**common, "observer_recursion_residual": res_max,
                "worst_ratio_per_trial": r.recursion,
                "bound": "|mu|^k |theta_tilde_0^j| + beta (1-|mu|^k)/(1-|mu|)"},
        tolerance=rtol,
        passed=rec_ok,
        detail=(
            f"theta_tilde_(k+1) = (I-K) theta_tilde_k + Delta theta_k bound "
            f"{'holds' if rec_ok else 'is violated'} (observer recursion residual "
            f"{res_max:.2e})."
        ),
    )
    valid = r.intermediate[1:]
    int_ok = bool(np.all(valid <= lim))
    fb = first_bad(r.intermediate[1:])
    c_int = Check(
        name="Lemma 1 intermediate bound (kappa - beta)|mu|^k + beta/(1-|mu|)",
        equation="(12) proof",
        values={**common, "worst_ratio_per_trial": r.intermediate,
                "first_violating_trial": fb + 1 if fb >= 0 else -1},
        tolerance=rtol,
        passed=int_ok,
        detail=(
            "The proof's printed bound holds on every trial."
            if int_ok
            else f"The proof's printed bound fails from trial {fb + 1}: it uses kappa = "
            "||theta_hat_0|| for the error theta_tilde_0, exponent k for theta_tilde_(k+1), "
            "and -beta|mu|^k in place of -beta|mu|^(k+1)/(1-|mu|) (valid only for |mu| >= 1/2)."
        ),
    )
    asy_ok = bool(np.all(r.asymptotic <= lim))
    fa = first_bad(r.asymptotic)
    last_bad = np.nonzero(r.asymptotic > lim)[0]
    c_asy = Check(
        name="Lemma 1 bound |theta_tilde_k^j| <= beta/(1-|mu_j|)",
        equation="(12)",
        values={**common, "worst_ratio_per_trial": r.asymptotic,
                "first_violating_trial": fa,
                "last_violating_trial": int(last_bad[-1]) if last_bad.size else -1},
        tolerance=rtol,
        passed=asy_ok,
        detail=(
            "Bound (12) holds on every trial."
            if asy_ok
            else f"Bound (12) is violated on trials {fa}..{int(last_bad[-1])}; it only holds "
            "asymptotically (the transient term |mu|^k |theta_tilde_0| is dropped)."
        ),
    )
    return [c_rec, c_int, c_asy]


# ---------------------------------------------------------------- curves
@dataclass(frozen=True)
class JGrid:
    """Objective on a gain grid: ``J[i, j] = J(gamma[j], l[i])``."""

    gamma: NDArray[np.float64]
    l: NDArray[np.float64]  # noqa: E741
    J: NDArray[np.float64]


@dataclass(frozen=True)
class Curves:
    """Curves over a gain axis ``x`` (``series`` name -> values)."""

    x: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    xlabel: str = "gamma"


def j_grid(problem: PredictedRmsProblem, gammas: ArrayLike, ls: ArrayLike | None = None) -> JGrid:
    """Evaluate ``J`` on a ``(gamma, l)`` grid using the exact quadratic.

    ``J`` is quadratic, so ``J(x) = J(0) + g(0)'x + x'Hx/2`` with the symbolic
    gradient and Hessian; this is exact, not an approximation.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gammas : array_like
        Gamma axis.
    ls : array_like, optional
        l axis (ignored, set to ``[0]``, in the one-gain case).

    Returns
    -------
    JGrid
        Grid of values.
    """
    g = np.asarray(gammas, dtype=float)
    lv = np.array([0.0]) if (problem.one_gain or ls is None) else np.asarray(ls, dtype=float)
    at0 = problem.evaluate(0.0, 0.0)
    J0, g0, Hs = at0["J"], at0["grad"], at0["hess"]
    G, L = np.meshgrid(g, lv)
    if problem.one_gain:
        J = J0 + g0[0] * G + 0.5 * Hs[0, 0] * G**2
    else:
        J = (J0 + g0[0] * G + g0[1] * L
             + 0.5 * (Hs[0, 0] * G**2 + 2 * Hs[0, 1] * G * L + Hs[1, 1] * L**2))
    return JGrid(g, lv, J)


def delta_v_curve(problem: PredictedRmsProblem, gammas: ArrayLike, l: float | None) -> Curves:  # noqa: E741
    """``dV(0) = ||e1_hat||^2 - ||e0||^2`` versus ``gamma`` for fixed ``l``.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gammas : array_like
        Gamma axis.
    l : float or None
        Fixed disturbance gain.

    Returns
    -------
    Curves
        Series ``"dV0"``.
    """
    g = np.asarray(gammas, dtype=float)
    A, B, C = problem.delta_v_coefficients(l)
    return Curves(g, {"dV0": A * g**2 + B * g + C})


def spectral_curves(H: ArrayLike, gammas: ArrayLike) -> Curves:
    """``rho(I - gamma H)`` (exact and eigvals) and ``||I - gamma H||_2`` vs ``gamma``.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.
    gammas : array_like
        Gamma axis.

    Returns
    -------
    Curves
        Series ``"rho"`` (from the diagonal), ``"rho_eigvals"`` and ``"norm2"``.
    """
    Hm = validate_lifted_matrix(H)
    d = np.diag(Hm)
    g = np.asarray(gammas, dtype=float)
    eye = np.eye(Hm.shape[0])
    rho = np.array([np.max(np.abs(1.0 - x * d)) for x in g])
    rho_e = np.array([np.max(np.abs(np.linalg.eigvals(eye - x * Hm))) for x in g])
    nrm = np.array([np.linalg.norm(eye - x * Hm, 2) for x in g])
    return Curves(g, {"rho": rho, "rho_eigvals": rho_e, "norm2": nrm})
