"""Gain optimality and well-posedness: Theorem 3's closed form (32) against CasADi, the gains used.

Notation (lifted SISO): ``s`` is the per-sample coefficient of ``gamma`` in the law's update
(evaluated here with numpy, independently of the CasADi problem), ``a = -H s``,
``b = H theta_hat0``, ``c = e0 + theta_hat0``.  The law (34) gives
``e1_hat = gamma a - l b + c``; the proof of Theorem 3 writes ``Phi = gamma a + l b + c``, so the
printed ``l* = Pi2/Pi`` has the opposite sign of the law's minimiser (``gamma*`` agrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from smcilc.optim.check import Check, not_applicable, rel_diff, status_of
from smcilc.optim.problem import PredictedRmsProblem, ProblemSolution
from smcilc.optim.structured import is_structured

__all__ = [
    "WELL_POSED_MAX_COS2",
    "ClosedFormGains",
    "check_gains_used",
    "check_optimum",
    "check_paper_l_sign",
    "check_well_posed",
    "closed_form_gains",
    "two_gain_conditioning",
]

WELL_POSED_MAX_COS2 = 0.999
"""A two-gain design is well posed when ``cos^2(a, b) <= WELL_POSED_MAX_COS2``; beyond it the two
directions are nearly collinear and ``(gamma*, l*)`` swing under a small change of the data.  The
same value and rule as ``smcilc.cosim.ilc.gains.WELL_POSED_MAX_COS2`` (which ``gamma = "auto"`` uses);
``optim`` may not import ``cosim``, and a test keeps the two equal."""

_RTOL_GAINS = 1e-6
_RTOL_J = 1e-12


def two_gain_conditioning(m: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """``(condition number, cos^2)`` of the two-gain normal equations in the directions ``m``, ``b``.

    The condition number is that of the Gram matrix of the unit columns ``[m/|m|, b/|b|]``,
    ``(1 + |cos|) / (1 - |cos|)``, independent of the units of ``gamma`` and ``l``; ``inf``
    when the directions are collinear or one is zero.

    Parameters
    ----------
    m, b : array_like
        The two directions.

    Returns
    -------
    tuple of float
        ``(cond, cos2)``.
    """
    mv, bv = np.asarray(m, dtype=float), np.asarray(b, dtype=float)
    nm, nb = float(np.linalg.norm(mv)), float(np.linalg.norm(bv))
    if nm == 0.0 or nb == 0.0:
        return math.inf, 1.0
    cos = min(1.0, abs(float(mv @ bv)) / (nm * nb))
    return (math.inf if cos == 1.0 else (1.0 + cos) / (1.0 - cos)), cos * cos


@dataclass(frozen=True)
class ClosedFormGains:
    """Closed form (32) of Theorem 3 from numpy vectors ``a, b, c``.

    Attributes
    ----------
    gamma : float
        ``Pi1 / Pi`` (two gains) or ``-a'c / a'a`` (one gain, ``b = 0``).
    l_paper : float
        ``Pi2 / Pi`` as printed (``nan`` for one gain).
    l_law : float
        ``-Pi2 / Pi``: the minimiser of the law's ``||gamma a - l b + c||`` (34).
    Pi, Pi1, Pi2 : float
        Determinants of (32)/(40).
    cond, cos2 : float
        :func:`two_gain_conditioning` of ``a`` and ``b``.
    norm_a, norm_s : float
        ``||a||`` and ``||s||`` (one-gain well-posedness).
    one_gain : bool
        ``b`` identically zero (no observer estimate); (32) is then ``0/0``.
    """

    gamma: float
    l_paper: float
    l_law: float
    Pi: float
    Pi1: float
    Pi2: float
    cond: float
    cos2: float
    norm_a: float
    norm_s: float
    one_gain: bool


def closed_form_gains(H: ArrayLike, e0: ArrayLike, theta_hat0: ArrayLike, shape: ArrayLike) -> ClosedFormGains:
    """Evaluate the paper's closed form (32) with numpy.

    Parameters
    ----------
    H : array_like
        Lifted matrix ``(N, N)``.
    e0 : array_like
        Trial-0 error (the paper's ``e0_hat``).
    theta_hat0 : array_like
        Observer estimate ``K e0 - z0`` (zeros without an observer).
    shape : array_like
        Per-sample coefficient ``s`` of ``gamma`` (:func:`smcilc.optim.problem.law_coefficient`).

    Returns
    -------
    ClosedFormGains
    """
    Hm = H if is_structured(H) else np.asarray(H, dtype=float)
    s = np.asarray(shape, dtype=float)
    th = np.asarray(theta_hat0, dtype=float)
    a = -Hm @ s
    b = Hm @ th
    c = np.asarray(e0, dtype=float) + th
    aa, ab, bb, ac, cb = (float(v) for v in (a @ a, a @ b, b @ b, a @ c, c @ b))
    Pi, Pi1, Pi2 = aa * bb - ab * ab, ab * cb - bb * ac, ab * ac - aa * cb
    cond, cos2 = two_gain_conditioning(a, b)
    na, ns = math.sqrt(aa), float(np.linalg.norm(s))
    if not np.any(b):
        gamma = -ac / aa if aa != 0.0 else math.nan
        return ClosedFormGains(gamma, math.nan, math.nan, Pi, Pi1, Pi2, cond, cos2, na, ns, True)
    gamma = Pi1 / Pi if Pi != 0.0 else math.nan
    lp = Pi2 / Pi if Pi != 0.0 else math.nan
    return ClosedFormGains(gamma, lp, -lp, Pi, Pi1, Pi2, cond, cos2, na, ns, False)


def _gains_close(g1: float, l1: float | None, g2: float, l2: float | None, rtol: float,
                 solution: ProblemSolution) -> bool:
    """Equal gains: each within ``rtol``, or so close that ``J`` differs by under 1e-12 of the optimum.

    The second test is ``(x - y)' Hess (x - y) / 2 <= 1e-12 J*`` (``J`` is quadratic); it accepts
    rounding-level differences of a gain whose optimum is 0 (where a relative test cannot).
    """
    x = [g1] + ([] if solution.one_gain else [l1])
    y = [g2] + ([] if solution.one_gain else [l2])
    if any(v is None or not math.isfinite(v) for v in x + y):
        return False
    if all(rel_diff(a, b) <= rtol for a, b in zip(x, y, strict=True)):
        return True
    d = np.subtract(x, y)
    return bool(0.5 * d @ solution.hessian @ d <= _RTOL_J * max(solution.J, 1e-300))


def check_optimum(closed: ClosedFormGains, solution: ProblemSolution, problem: PredictedRmsProblem,
                  rtol: float = _RTOL_GAINS) -> Check:
    """The closed form (32) (numpy ``a, b, c``, law's sign of ``l``) against CasADi/ipopt's minimiser.

    Independent: the closed form is algebra on vectors; ipopt minimises the predicted error
    CasADi states from the law's own update (:mod:`smcilc.optim.problem`).  A slip in either (the
    printed sign of ``l``, a wrong direction, an unconverged solve) makes them differ.

    Parameters
    ----------
    closed : ClosedFormGains
        :func:`closed_form_gains` of the design law.
    solution : ProblemSolution
        ``problem.solve()``.
    problem : PredictedRmsProblem
        The design law's problem (to evaluate ``J`` at the closed form).
    rtol : float
        Relative tolerance on each gain (or a change of ``J`` under 1e-12 of the optimum).

    Returns
    -------
    Check
        Pass iff ipopt succeeded and the gains agree.
    """
    l_cf = None if closed.one_gain else closed.l_law
    l_ip = None if solution.one_gain else solution.l
    ok = solution.success and _gains_close(closed.gamma, l_cf, solution.gamma, l_ip, rtol, solution)
    J_cf = problem.objective(closed.gamma, l_cf) if math.isfinite(closed.gamma) else math.nan
    return Check(
        name="optimum: closed form (32) vs CasADi/ipopt",
        equation="(32), (37)-(39)",
        answer="optimal",
        status=status_of(ok),
        values={"gamma_closed_form": closed.gamma, "gamma_ipopt": solution.gamma,
                "l_closed_form": l_cf, "l_ipopt": l_ip, "J_closed_form": J_cf, "J_ipopt": solution.J,
                "ipopt_status": solution.status, "ipopt_iterations": solution.iterations,
                "law": problem.law},
        tolerance=rtol,
        detail=(f"The closed form gives gamma* = {closed.gamma:.8g}"
                + ("" if l_cf is None else f", l* = {l_cf:.8g}")
                + f"; ipopt ({solution.status}) on the {problem.law} law's predicted error gives gamma* = "
                  f"{solution.gamma:.8g}" + ("" if l_ip is None else f", l* = {l_ip:.8g}")
                + (": they agree." if ok else ": they DISAGREE.")),
    )


def check_gains_used(solution: ProblemSolution, problem: PredictedRmsProblem, gamma: float, l: float | None,  # noqa: E741
                     design_law: str | None, rtol: float = _RTOL_GAINS) -> Check:
    """The gains the campaign used against CasADi/ipopt's minimiser of the design law's predicted error.

    The campaign designs its gains with numpy's normal equations (``smcilc.cosim.ilc.gains``);
    the comparison is with ipopt on the symbolic problem.

    Parameters
    ----------
    solution : ProblemSolution
        Minimiser of the design law's problem.
    problem : PredictedRmsProblem
        That problem.
    gamma, l : float
        Gains used (``l`` ignored for one gain).
    design_law : str or None
        Law the gains were designed for; ``None`` for explicit gains.
    rtol : float
        Relative tolerance.

    Returns
    -------
    Check
        Pass iff the gains used equal the optimum.
    """
    l_used = None if solution.one_gain else (0.0 if l is None else float(l))
    l_opt = None if solution.one_gain else solution.l
    ok = _gains_close(gamma, l_used, solution.gamma, l_opt, rtol, solution)
    J_used = problem.objective(gamma, l_used)
    source = "given explicitly" if design_law is None else f"designed for the {design_law} law's predicted error"
    return Check(
        name="gains used are the predicted-RMS optimum",
        equation="(32), (34)",
        answer="optimal",
        status=status_of(ok),
        values={"gamma_used": gamma, "gamma_opt": solution.gamma, "l_used": l_used, "l_opt": l_opt,
                "J_used": J_used, "J_opt": solution.J, "design_law": design_law, "optimised_law": problem.law},
        tolerance=rtol,
        detail=(f"The gains used ({source}) "
                + ("are" if ok else "are NOT")
                + f" the minimiser of the {problem.law} law's predicted trial-1 error (predicted RMS "
                  f"{math.sqrt(max(J_used, 0.0)):.6g} vs optimum {solution.rms:.6g})."),
    )


def check_well_posed(closed: ClosedFormGains) -> Check:
    """Design well-posed: ``cos^2(a, b) <= 0.999`` (two gains) or ``a = -H s != 0`` (one gain).

    The shared rule of ``smcilc.cosim.ilc.gains`` (:data:`WELL_POSED_MAX_COS2`): beyond it the 2x2
    normal equations (39) are so ill-conditioned that ``(gamma*, l*)`` swing under a small
    change of the data (Pi = 0 exactly when ``a`` and ``b`` are parallel, not only when
    ``a = b`` as (40) says).

    Parameters
    ----------
    closed : ClosedFormGains
        Closed-form quantities of the design law.

    Returns
    -------
    Check
        Outcome with the condition number and ``cos^2``.
    """
    if closed.one_gain:
        ok = closed.norm_s > 0.0 and closed.norm_a > 1e-12 * closed.norm_s
        return Check(
            name="design well-posed", equation="(38)-(39)", answer="well_posed", status=status_of(ok),
            values={"one_gain": True, "norm_a": closed.norm_a, "norm_s": closed.norm_s},
            tolerance=1e-12,
            detail=("One gain: gamma* = -a'c / a'a " + ("is determined" if ok else "is UNDETERMINED")
                    + f" (||a|| = ||H s|| = {closed.norm_a:.3g})."),
        )
    ok = closed.cos2 <= WELL_POSED_MAX_COS2
    return Check(
        name="design well-posed", equation="(39)-(40)", answer="well_posed", status=status_of(ok),
        values={"one_gain": False, "cos2_ab": closed.cos2, "condition_number": closed.cond, "Pi": closed.Pi,
                "max_cos2": WELL_POSED_MAX_COS2},
        tolerance=WELL_POSED_MAX_COS2,
        detail=(f"cos^2(a, b) = {closed.cos2:.6g}, condition number {closed.cond:.3g}: "
                + ("the two gains are well determined." if ok else
                   f"ILL-POSED (cos^2 > {WELL_POSED_MAX_COS2}): a = -H s and b = H theta_hat0 are nearly "
                   "collinear, so gamma* and l* swing under a small change of the data.")),
    )


def check_paper_l_sign(closed: ClosedFormGains, solution: ProblemSolution, problem: PredictedRmsProblem,
                       rtol: float = _RTOL_GAINS) -> Check:
    """The printed ``l* = Pi2/Pi`` of (32) against the minimiser of the law's predicted error.

    A finding about the paper (decides no answer): the proof minimises ``gamma a + l b + c``
    while (34) has ``-l H theta_hat0``, so the two differ in sign whenever ``l* != 0``.

    Parameters
    ----------
    closed : ClosedFormGains
        Closed form as printed.
    solution : ProblemSolution
        ipopt's minimiser.
    problem : PredictedRmsProblem
        The problem (to evaluate ``J`` at the printed gains).
    rtol : float
        Relative tolerance.

    Returns
    -------
    Check
        Not applicable without two gains.
    """
    name = "paper (32) as printed: l* = Pi2/Pi vs the law's optimum"
    if closed.one_gain or solution.one_gain:
        return not_applicable(name, "(32), (34)", None, "no observer estimate (theta_hat0 = 0), so there is no l.")
    ok = _gains_close(closed.gamma, closed.l_paper, solution.gamma, solution.l, rtol, solution)
    J_paper = problem.objective(closed.gamma, closed.l_paper)
    return Check(
        name=name, equation="(32), (34)", answer=None, status=status_of(ok),
        values={"l_paper_printed": closed.l_paper, "l_law_optimum": solution.l,
                "ratio": closed.l_paper / solution.l if solution.l != 0.0 else math.nan,
                "J_at_law_optimum": solution.J, "J_at_printed_gains": J_paper},
        tolerance=rtol,
        detail=("The printed l* agrees with the law's optimum." if ok else
                f"DISAGREEMENT (a finding about the paper): printed l* = {closed.l_paper:.6g}, the law (34) needs "
                f"{solution.l:.6g}; the proof's Phi uses +l H theta_hat0 where (34) has -l H theta_hat0, and the "
                f"printed l raises the predicted mean square from {solution.J:.6g} to {J_paper:.6g}."),
    )
