"""Gain optimality: Theorem 3's closed form (32) against CasADi, (39)-(41), the gains used.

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
from numpy.typing import ArrayLike

from optim.check import Check, _close, _rel
from optim.problem import (
    PredictedRmsProblem,
    ProblemSolution,
    reaching_term,
)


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
