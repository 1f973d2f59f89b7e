"""Checks on a law's own trial map ``M`` (:mod:`smcilc.optim.trial_map`), for every law that is not a gamma-law.

The gamma-laws (P-type, and the linear phase ``gamma e`` of SMC) keep the paper's Theorem 1 checks of
:mod:`smcilc.optim.theorem_checks`; the same questions for any other linear law are asked here of its map:

* convergence: ``rho(M) < 1``, computed twice -- from the diagonal of the complex Schur form ``T`` of
  ``M`` (``M`` itself when it is lower-triangular), and from ``||M^K||_2`` by repeated squaring, tied by
  ``rho^k <= ||M^k|| <= sum_(j<N) C(k, j) rho^(k-j) ||N_T||^j`` (``N_T`` the strictly triangular part of
  ``T``; :func:`smcilc.optim.powers.log_triangular_power_bound`), which a wrong spectrum breaks;
* monotone: ``||M||_2 < 1`` (exact, dense);
* the frequency-domain bound ``max_w |Q (1 - L G_N)|`` of a filter law on the symbol of the ``N``
  identified Markov parameters (it describes trials of up to ``N`` samples, not the plant beyond);
* well-posed: the law learns (``||K H|| > 0``) and what it inverts is well conditioned;
* the converged error floor ``e_inf = r - H (I - M)^-1 K r`` (zero when ``Q = 1``).

Uncertainty: with the true plant ``H (I + Delta)`` the map becomes ``M - K H Delta``, so ``||M||_2`` moves
by at most ``||K H||_2 ||Delta||_2``; a verdict whose margin is within ``||K H||_2 delta`` is undecided.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from smcilc.optim.check import Check, not_applicable, status_of
from smcilc.optim.powers import MatrixPowers, norm2, triangular_relations
from smcilc.optim.trial_map import LiftedMap, TrialMap

__all__ = ["CONVERGENCE", "FREQUENCY", "MAP_MONOTONE", "WELL_POSED_MAX_CONDITION", "check_convergence_map",
           "check_frequency_map", "check_monotone_map", "check_well_posed_map", "error_floor", "map_symbol",
           "symbol_sup"]

CONVERGENCE = "convergence: rho(M) < 1 for the law's trial map (Schur form vs matrix powers)"
MAP_MONOTONE = "monotone: ||M||_2 < 1 for the law's trial map"
FREQUENCY = "frequency domain: max_w |M(e^jw)| < 1 on the symbol of the N identified Markov parameters"
WELL_POSED_MAX_CONDITION = 1e12
"""The matrix a model-inverse or norm-optimal law inverts must have a condition number at most this."""
_LOG_RTOL = 1e-8


def check_convergence_map(M: NDArray[np.float64], KH: NDArray[np.float64], uncertainty: float,
                          powers: MatrixPowers) -> Check:
    """``rho(M) < 1``: the Schur form's diagonal against the norms of the powers (module docstring).

    Parameters
    ----------
    M : numpy.ndarray
        The trial map.
    KH : numpy.ndarray
        ``K H`` (how a multiplicative plant error moves ``M``).
    uncertainty : float
        Relative identification uncertainty ``delta``.
    powers : MatrixPowers
        Powers of ``M`` (reused for the transient growth).

    Returns
    -------
    Check
        Pass iff both say ``rho < 1``.
    """
    triangular = not np.any(np.triu(M, 1))
    if triangular:
        diag, strict = np.diag(M), np.tril(M, -1)
        norm_strict = norm2(strict)
    else:
        T, _ = scipy.linalg.schur(M, output="complex")
        diag, strict = np.diag(T), np.triu(T, 1)
        norm_strict = float(np.linalg.norm(strict, 2))
    rho = float(np.max(np.abs(diag)))
    K, examined = powers.first_contracting_power()
    # a Schur form is backward stable, not exact: its rho may sit above the powers' by rounding (triangular M: exact)
    slack = _LOG_RTOL if triangular else 1e-6
    broken, k_bound = triangular_relations(powers, rho, norm_strict, slack, "M", lower_side=triangular)
    if rho >= 1.0 and K is not None:
        broken.append(f"||M^{K}|| < 1 although rho = {rho:.6g} >= 1")
    proved_by_bound = rho < 1.0 and K is None and k_bound is not None and not broken
    decided = not (rho < 1.0 and K is None and not proved_by_bound)
    agree = not broken
    ok = rho < 1.0 and agree
    nkh = norm2(KH)
    margin = abs(1.0 - rho)
    spread = nkh * uncertainty
    if agree and decided and margin <= spread:
        decided = False
    how = "its diagonal (M is lower-triangular)" if triangular else "the diagonal of its Schur form"
    if not agree:
        detail = ("The two computations DISAGREE (" + "; ".join(broken[:2]) + "): the spectrum does not describe "
                  "the powers of M.")
    else:
        detail = (f"rho(M) = {rho:.6g} from {how}; the powers "
                  + (f"contract from K = {K}" if K is not None else
                     f"lost precision at K = {examined}, and the triangular bound proves ||M^{k_bound}|| < 1"
                     if proved_by_bound else f"do not contract up to K = {examined}")
                  + ("" if decided else "; UNDECIDED: " + ("the power search could not settle it"
                                                          if rho < 1.0 and K is None
                                                          else f"margin {margin:.3g} <= ||K H|| delta = {spread:.3g}"))
                  + ".")
    return Check(
        name=CONVERGENCE, equation="rho(M)", answer="converges", status=status_of(ok),
        values={"rho": rho, "triangular": triangular, "contracting_power": K, "powers_examined": examined,
                "powers_lost_precision": powers.lost, "contracting_power_required_by": k_bound,
                "proved_by_triangular_bound": proved_by_bound, "relations_broken": broken,
                "norm_strictly_triangular": norm_strict, "margin": margin, "norm_KH": nkh,
                "uncertainty": uncertainty},
        tolerance=slack, detail=detail, decided=decided,
    )


def check_monotone_map(M: NDArray[np.float64], KH: NDArray[np.float64], uncertainty: float,
                       input_map_only: bool) -> Check:
    """``||M||_2 < 1`` (exact); ``input_map_only``: ``M`` is the input's map, the error's differs (``Q != 1``)."""
    nrm, nkh = norm2(M), norm2(KH)
    spread = nkh * uncertainty
    margin = abs(1.0 - nrm)
    ok = nrm < 1.0
    what = ("||u_k - u_inf|| decreases at every trial (the error approaches its floor through H)" if input_map_only
            else "the error norm decreases at every trial")
    tolerated = (1.0 - nrm) / nkh if ok and nkh > 0 else None
    return Check(
        name=MAP_MONOTONE, equation="||M||_2", answer="monotone", status=status_of(ok),
        values={"norm2": nrm, "norm_KH": nkh, "margin": margin, "norm_change_under_uncertainty": spread,
                "max_multiplicative_uncertainty": tolerated, "input_map_only": input_map_only},
        tolerance=0.0,
        detail=(f"||M||_2 = {nrm:.6g}: " + (what if ok else "the learning can grow from trial to trial")
                + ("" if tolerated is None else
                   f"; it stays monotone under any input-multiplicative plant error with ||Delta||_2 < {tolerated:.3g}")
                + ("" if margin > spread else f"; UNDECIDED: margin {margin:.3g} <= ||K H|| delta = {spread:.3g}")
                + "."),
        decided=margin > spread,
    )


def map_symbol(tm: TrialMap, h: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Coefficients of the symbol ``Q (1 - L G_N)`` of a filter law, time-shifted to start at 0 (else None).

    A filter's time sequence is ``f_tau = c_(tau + j)`` (``tau`` from ``-j``); shifts do not change ``|P|``.
    """
    if tm.form != "filter":
        return None
    lh, lh_start = np.convolve(np.asarray(tm.L.taps), h), -tm.L.center  # L G
    start = min(0, lh_start)
    inner = np.zeros(max(lh_start + lh.size, 1) - start)
    inner[-start] += 1.0
    inner[lh_start - start: lh_start - start + lh.size] -= lh
    return np.convolve(np.asarray(tm.Q.taps), inner)


def symbol_sup(p: NDArray[np.float64]) -> tuple[float, float, float, NDArray[np.float64], NDArray[np.complex128]]:
    """``(max |P| on the grid, slack, w at the max, w, P)``: ``sup_w |P| <= max + slack`` (refined grid)."""
    lip = float(np.sum(np.arange(p.size) * np.abs(p)))
    m = int(2 ** max(12, math.ceil(math.log2(16 * p.size))))
    while True:
        w = 2.0 * np.pi * np.arange(m) / m
        P = np.fft.fft(p, m)
        a = np.abs(P)
        peak, slack = float(np.max(a)), lip * math.pi / m
        if peak >= 1.0 or peak + slack < 1.0 or m >= 2**22:
            i = int(np.argmax(a))
            return peak, slack, float(w[i]), w, P
        m *= 4


def check_frequency_map(tm: TrialMap, h: NDArray[np.float64] | None, n: int, uncertainty: float) -> Check:
    """``max_w |Q (1 - L G_N)(e^jw)| < 1``: the filter law's symbol on the ``N`` identified Markov parameters.

    For ``Q = 1`` and a causal ``L`` the map is the lower-triangular Toeplitz section of this symbol, whose
    sup bounds ``||M||_2`` for every trial of up to ``N`` samples.  Otherwise it describes the interior of
    long trials (the ends of a finite trial add terms the dense norm includes).  Either way it describes
    the trial, not the plant: the Markov parameters beyond ``N`` are not identified.  The margin
    ``min_w (1 - |S|) / |Q L G|`` is the largest multiplicative uncertainty keeping ``|S| < 1``.
    """
    if h is None or tm.form != "filter":
        why = ("H is not lower-triangular Toeplitz: the plant has no frequency response to test." if h is None
               else f"the {tm.form} law is not a filter: its map is tested by its norm.")
        return not_applicable(FREQUENCY, "|Q(1 - L G)|", None, why)
    p = map_symbol(tm, h)
    peak, slack, w_peak, w, P = symbol_sup(p)
    ok = peak + slack < 1.0
    clear = ok or peak >= 1.0
    m = w.size
    qlg = np.abs(np.fft.fft(tm.Q.taps, m) * np.fft.fft(tm.L.taps, m) * np.fft.fft(h, m))  # |Q L G| (shifts drop out)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(qlg > 0, (1.0 - np.abs(P)) / qlg, np.inf)
    margin = float(np.min(room)) if ok else float(np.max(-room))
    bounds_norm = tm.Q.identity and tm.L.causal
    return Check(
        name=FREQUENCY, equation="|Q(1 - L G)|", answer=None, status=status_of(ok),
        values={"sup_abs_symbol": peak, "at_w_rad_per_sample": w_peak, "grid_points": int(w.size),
                "grid_slack": slack, "trial_length": n, "bounds_the_trial_norm": bounds_norm,
                "max_multiplicative_uncertainty" if ok else "multiplicative_change_needed": margin,
                "uncertainty": uncertainty},
        tolerance=slack,
        detail=(f"max_w |Q(1 - L G_N)| = {peak:.6g} at w = {w_peak:.4g} rad/sample on the symbol of the {n} identified "
                "Markov parameters: " + ("below 1 at every frequency" if ok else
                                         "above 1 there, so the symbol does not show monotone learning")
                + (f" (a bound on ||M||_2 for every trial of up to {n} samples" if bounds_norm else
                   " (the interior of long trials; the trial's ends are in the dense norm")
                + "; it describes the trial, not the plant beyond N samples)"
                + (f", and under any multiplicative uncertainty below {margin:.3g}" if ok else "")
                + ("" if clear and margin > uncertainty else "; UNDECIDED within the grid slack or the uncertainty")
                + "."),
        decided=clear and margin > uncertainty,
    )


def check_well_posed_map(lm: LiftedMap) -> Check:
    """The law learns (``||K H||_2 > 0``) and inverts a well-conditioned matrix (cond <= 1e12)."""
    nkh = norm2(lm.K @ lm.H)
    scale = max(norm2(lm.U), 1e-300)
    learns = nkh > 1e-12 * scale
    cond = lm.normal_condition
    ok = learns and (cond is None or cond <= WELL_POSED_MAX_CONDITION)
    return Check(
        name="design well-posed: the law's update is determined", equation="K H", answer="well_posed",
        status=status_of(ok),
        values={"norm_KH": nkh, "normal_condition_number": cond, "max_condition": WELL_POSED_MAX_CONDITION},
        tolerance=WELL_POSED_MAX_CONDITION,
        detail=(("The law does NOT learn: ||K H||_2 = 0 (its update ignores the error)." if not learns else
                 f"||K H||_2 = {nkh:.3g}")
                + ("" if cond is None else
                   f"; the matrix the law inverts has condition number {cond:.3g}"
                   + ("" if cond <= WELL_POSED_MAX_CONDITION else
                      f" > {WELL_POSED_MAX_CONDITION:g}: ILL-POSED, its update is dominated by rounding"))
                + "."),
    )


def error_floor(lm: LiftedMap, r: NDArray[np.float64], rho: float) -> dict[str, Any]:
    """The error the law converges to on the lifted model, ``r = e_0 + H u_0`` (module docstring)."""
    rms_r = float(np.sqrt(np.mean(r**2)))
    if not rho < 1.0:
        return {"rms": None, "over_initial": None, "how": "the law does not converge: no fixed point"}
    if lm.tm.input_identity:  # rho(M) < 1 makes K H, hence H K, invertible: e_inf = (I - H K) e_inf forces 0
        return {"rms": 0.0, "over_initial": 0.0, "how": "Q = 1: the fixed point leaves no error (e_inf = 0)"}
    fp = lm.fixed_point(r)
    if fp is None:
        return {"rms": None, "over_initial": None, "how": "I - M is singular: no fixed point"}
    e_inf = fp[1]
    rms = float(np.sqrt(np.mean(e_inf**2)))
    return {"rms": rms, "over_initial": rms / rms_r if rms_r > 0 else None,
            "how": "e_inf = r - H (I - M)^-1 K r on the lifted model, r = e_0 + H u_0 (Q != 1 keeps this error)"}
