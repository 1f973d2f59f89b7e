"""Theorem 1, monotone convergence (19) and the transient growth for ``H`` given by its Markov parameters.

The large-N counterparts of :func:`smcilc.optim.theorem_checks.check_theorem1`,
:func:`smcilc.optim.theorem_checks.check_monotone` (same check
names and answers, so the certificate's answers are decided the same way); the method is in
:mod:`smcilc.optim.structured`.  Nothing here forms an N x N matrix.
"""

from __future__ import annotations

import math

import numpy as np

from smcilc.optim.check import Check, status_of
from smcilc.optim.structured import (
    ConvolutionPowers,
    ToeplitzLinearOperator,
    norm_bounds,
    symbol_peak,
)
from smcilc.optim.theorem_checks import (
    MONOTONE,
    THEOREM1,
    GainInterval,
    below_one_interval,
    diagonal_margin,
    theorem1_interval,
)

__all__ = ["check_monotone_structured", "check_theorem1_structured", "powers_of", "symbol_norm_interval"]

_LOG_RTOL = 1e-9


def powers_of(H: ToeplitzLinearOperator, gamma: float) -> ConvolutionPowers:
    """The convolution powers of ``I - gamma H``."""
    a = -gamma * H.markov
    a[0] += 1.0
    return ConvolutionPowers(a)


def check_theorem1_structured(H: ToeplitzLinearOperator, gamma: float, uncertainty: float = 0.0,
                              powers: ConvolutionPowers | None = None) -> Check:
    """Theorem 1 (17) from the Markov parameters: the diagonal, and an upper bound on the powers.

    ``rho(I - gamma H) = |1 - gamma h_0|`` exactly (``H`` is lower-triangular Toeplitz by
    construction).  Independently, the first ``K = 2^j`` with ``b(p_K) < 1`` proves
    ``||(I - gamma H)^K||_2 < 1``.  They are tied by ``rho^k <= b(p_k)`` (the power's diagonal is
    ``(1 - gamma h_0)^k``): a contracting bound when ``rho >= 1``, or a bound below ``rho^k``,
    breaks the relation and fails the check.  When ``rho < 1`` but no bound contracts within the
    powers formed, the check is undecided (the bound is not tight enough), not failed.
    """
    pw = powers if powers is not None else powers_of(H, gamma)
    rho_d = abs(1.0 - gamma * float(H.markov[0]))
    iv = theorem1_interval(H)
    K, examined = pw.first_contracting_power()
    log_rho = math.log(rho_d) if rho_d > 0 else -math.inf
    broken: list[str] = []
    for j in range(len(pw.squares)):
        k = 2**j
        lb = pw.log_bound(k)
        if lb is None:
            break
        if lb == -math.inf:
            if rho_d > 0:
                broken.append(f"(I - gamma H)^{k} = 0 although the diagonal gives rho = {rho_d:.6g} > 0")
            break
        if lb < k * log_rho - _LOG_RTOL * (1.0 + abs(k * log_rho)):
            broken.append(f"bound on ||A^{k}||^(1/{k}) = {math.exp(lb / k):.6g} < rho_diag = {rho_d:.6g}")
    if rho_d >= 1.0 and K is not None:
        broken.append(f"||A^{K}|| < 1 although the diagonal gives rho = {rho_d:.6g} >= 1")
    agree = not broken
    ok = rho_d < 1.0 and agree
    decided = not (rho_d < 1.0 and K is None)
    margin = diagonal_margin(np.array([gamma * float(H.markov[0])]))
    if agree and decided and margin <= uncertainty:
        decided = False
    if not agree:
        detail = ("The two computations DISAGREE (" + "; ".join(broken[:2]) + "): the Markov parameters do not "
                  "describe the matrix whose diagonal gives rho.")
    else:
        detail = (f"rho(I - gamma H) = {rho_d:.6g} from the diagonal (exact: H is lower-triangular Toeplitz); the "
                  "bound on the powers " + (f"contracts from K = {K}" if K is not None else
                                             f"does not contract up to K = {examined}")
                  + ("" if decided else "; UNDECIDED: " + ("the bound on the powers could not settle it"
                                                          if rho_d < 1.0 and K is None
                                                          else f"margin {margin:.3g} <= uncertainty {uncertainty:.3g}"))
                  + f"; converges for gamma in ({iv.lo:.6g}, {iv.hi:.6g}).")
    last = len(pw.squares) - 1
    lb_last = pw.log_bound(2**last)
    return Check(
        name=THEOREM1, equation="(17)", answer="converges", status=status_of(ok),
        values={"gamma": gamma, "rho_diagonal": rho_d, "rho_positive": rho_d > 0.0, "interval": iv.to_list(),
                "dead_beat_gain": list(iv.excluded), "contracting_power": K, "powers_examined": examined,
                "powers_lost_precision": pw.lost,
                "gelfand_estimate": math.exp(lb_last / 2**last) if lb_last not in (None, -math.inf) else 0.0,
                "relations_broken": broken, "structured": True,
                "powers_bound": "min(l1 norm, symbol sup + grid slack) of the power's first column",
                "margin_relative_CBu": margin, "uncertainty": uncertainty},
        tolerance=_LOG_RTOL, detail=detail, decided=decided,
    )


def symbol_norm_interval(H: ToeplitzLinearOperator) -> GainInterval:
    """Gains with ``sup_w |1 - gamma G(e^jw)| + slack < 1``: where ``||I - gamma H||_2 < 1`` for every N.

    A sufficient set (the symbol bounds the norm of every finite section); convex in ``gamma`` with
    value 1 at 0, so an interval with one end at 0, or empty.
    """
    h = H.markov
    m = int(2 ** max(12, math.ceil(math.log2(16 * h.size))))
    G = np.fft.rfft(h, m)
    lip = math.pi / m * float(np.sum(np.arange(h.size) * np.abs(h)))
    top = float(np.max(np.abs(G)))
    if top == 0.0:
        return GainInterval(0.0, 0.0)
    return below_one_interval(lambda g: float(np.max(np.abs(1.0 - g * G))) + abs(g) * lip, 2.5 / top)


def check_monotone_structured(H: ToeplitzLinearOperator, gamma: float, uncertainty: float = 0.0) -> Check:
    """Monotone convergence (19) from the Markov parameters: ``||I - gamma H||_2 < 1``.

    The norm is bracketed by a sparse singular-value solve (a lower bound) and the frequency-domain
    bound (an upper bound, :func:`smcilc.optim.structured.norm_bounds`); the verdict is decided when both
    lie on the same side of 1 by more than ``gamma ||H||_2 delta`` (``||H||_2`` bounded by its symbol).
    """
    nb = norm_bounds(H, gamma)
    lower, upper = nb["lower"], nb["upper"]
    peak_h, slack_h, _ = symbol_peak(H.markov)
    spread = abs(gamma) * (peak_h + slack_h) * uncertainty
    ok = upper < 1.0
    settled = upper < 1.0 or lower >= 1.0
    margin = (1.0 - upper) if ok else (lower - 1.0)
    decided = settled and margin > spread
    iv = symbol_norm_interval(H)
    nrm = lower if not ok else upper
    return Check(
        name=MONOTONE, equation="(19)", answer="monotone", status=status_of(ok),
        values={"gamma": gamma, "norm2": nrm, "norm2_lower_svds": lower, "norm2_upper_symbol": upper,
                "symbol_peak_at_w": nb["peak_w"], "grid_slack": nb["grid_slack"], "interval": iv.to_list(),
                "interval_from": "the symbol (sufficient for every N)", "empty": iv.empty,
                "amplification_19": 1.0 / (1.0 - upper) if ok else math.inf, "margin": margin,
                "norm_change_under_uncertainty": spread, "structured": True},
        tolerance=0.0,
        detail=(f"{lower:.6g} <= ||I - gamma H||_2 <= {upper:.6g} (sparse SVD; frequency-domain bound): the error "
                "norm " + ("decreases at every trial" if ok else
                           "can grow from trial to trial (bound (19) is vacuous)" if lower >= 1.0 else
                           "may or may not decrease (the two bounds straddle 1)")
                + "; the symbol keeps the norm below 1 for "
                + ("no gamma at all" if iv.empty else f"gamma in ({iv.lo:.6g}, {iv.hi:.6g})")
                + ("" if decided else "; UNDECIDED: " + ("the bounds straddle 1" if not settled else
                                                         f"margin {margin:.3g} <= {spread:.3g} from the uncertainty"))
                + "."),
        decided=decided,
    )
