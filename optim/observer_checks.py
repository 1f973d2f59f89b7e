"""The disturbance observer: gain condition of (9), recursion (9) and the bounds of Lemma 1 (12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from optim.check import Check
from optim.problem import (
    as_gain_vector,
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
