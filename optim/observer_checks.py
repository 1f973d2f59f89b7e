"""The disturbance observer: gain condition of (9) and Lemma 1's recursion on the co-simulated data.

Lemma 1's proof rewrites the observer (9) as ``theta_hat_(k+1) = (I - K) theta_hat_k + K theta_k``;
this holds only if the plant obeys the lifted model ``e_(k+1) = e_k - H du_k + theta_k`` with the
``H`` the observer uses (the residual is ``K`` times the model error).  Tested on the recorded
``theta_hat`` and the ``theta`` measured by probe trials, it fails for an observer with other
gains, a fabricated estimate sequence or an ``H`` that does not describe the plant.  The bounds
(12) follow from the recursion by the triangle inequality, so they are drawn in the report
(:func:`lemma1_ratios`), not tested separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smcilc.optim.check import Check, not_applicable, status_of

__all__ = ["Lemma1Ratios", "check_observer_gains", "check_observer_recursion", "lemma1_ratios"]

_RTOL = 1e-9


def check_observer_gains(K: ArrayLike | None) -> Check:
    """The observer gain condition ``|1 - k_i| < 1`` of (9) (not applicable without observer).

    Parameters
    ----------
    K : array_like or None
        Observer gains ``k_i``.

    Returns
    -------
    Check
        Pass iff every gain satisfies the condition.
    """
    name = "observer gains |1 - k_i| < 1"
    if K is None:
        return not_applicable(name, "(9)", "converges", "the campaign has no disturbance observer.")
    k = np.asarray(K, dtype=float)
    mu = np.abs(1.0 - k)
    ok = bool(np.all(mu < 1.0))
    worst = int(np.argmax(mu))
    return Check(
        name=name, equation="(9)", answer="converges", status=status_of(ok),
        values={"max_abs_mu": float(mu.max()), "worst_sample": worst, "k_min": float(k.min()),
                "k_max": float(k.max()), "margin": float(1.0 - mu.max())},
        tolerance=0.0,
        detail=(f"max |1 - k_i| = {mu.max():.4g} (sample {worst}): the observer's error "
                + ("decays." if ok else "does NOT decay (the estimate grows from trial to trial).")),
    )


def check_observer_recursion(theta: ArrayLike | None, theta_hat: ArrayLike | None, K: ArrayLike | None,
                             model_tolerance: NDArray[np.float64] | None = None) -> Check:
    """Lemma 1's recursion ``theta_hat_(k+1) = (I - K) theta_hat_k + K theta_k`` on the campaign data.

    Parameters
    ----------
    theta : array_like or None
        True ``theta_k``, ``(trials, N)`` (``nan`` rows not measured).
    theta_hat : array_like or None
        Recorded observer estimates, same shape.
    K : array_like or None
        Observer gains.
    model_tolerance : numpy.ndarray, optional
        Per-trial allowance on the lifted-model error (``|e_(k+1) - (e_k - H du_k + theta_k)|``,
        from the identification uncertainty, :func:`smcilc.optim.cosim_checks.model_tolerance`); the
        recursion is allowed ``max k_i`` times that, plus ``1e-9`` of the data's scale.

    Returns
    -------
    Check
        Not applicable without observer data or with fewer than two measured trials.
    """
    name = "observer: Lemma 1 recursion on the co-simulated estimates"
    if K is None or theta is None or theta_hat is None:
        return not_applicable(name, "(9), Lemma 1", "cosim_consistent", "no observer data in the campaign.")
    th, tk = np.atleast_2d(np.asarray(theta, float)), np.atleast_2d(np.asarray(theta_hat, float))
    k = np.asarray(K, dtype=float)
    rows = [j for j in range(th.shape[0] - 1)
            if np.all(np.isfinite(th[j])) and np.all(np.isfinite(tk[j])) and np.all(np.isfinite(tk[j + 1]))]
    if not rows:
        return not_applicable(name, "(9), Lemma 1", "cosim_consistent", "fewer than two measured observer trials.")
    resid = np.array([np.max(np.abs(tk[j + 1] - ((1.0 - k) * tk[j] + k * th[j]))) for j in rows])
    scale = max(float(np.max(np.abs(th[np.isfinite(th)]), initial=0.0)),
                float(np.max(np.abs(tk[np.isfinite(tk)]), initial=0.0)), 1e-300)
    allow = _RTOL * scale + (0.0 if model_tolerance is None
                             else float(np.max(np.abs(k))) * np.asarray(model_tolerance, float)[rows])
    ratio = resid / allow
    worst = int(np.argmax(ratio))
    ok = bool(np.all(ratio <= 1.0))
    return Check(
        name=name, equation="(9), Lemma 1", answer="cosim_consistent", status=status_of(ok),
        values={"trials_tested": len(rows), "max_residual": float(resid.max()), "worst_trial": rows[worst],
                "worst_residual_over_allowance": float(ratio[worst]), "scale": scale},
        tolerance=_RTOL,
        detail=(f"theta_hat_(k+1) - (I - K) theta_hat_k - K theta_k is at most {resid.max():.3g} over {len(rows)} "
                "trials: " + ("the estimates are those of observer (9) on a plant that H describes."
                              if ok else f"VIOLATED from trial {rows[worst]} (the estimates do not follow (9) with "
                                         "these gains, or H does not describe the plant).")),
    )


@dataclass(frozen=True)
class Lemma1Ratios:
    """Per-trial worst ratio ``max_j |theta_tilde_k^j| / bound_k^j`` (for the report's figure).

    Attributes
    ----------
    trial : numpy.ndarray
        Trial indices ``k``.
    asymptotic : numpy.ndarray
        Ratio to (12), ``beta/(1-|mu|)``.
    recursion : numpy.ndarray
        Ratio to the bound the recursion implies, ``|mu|^k |theta_tilde_0| + beta (1-|mu|^k)/(1-|mu|)``.
    kappa, beta_theta : float
        ``||theta_hat_0||_2`` and the measured ``max_k ||theta_(k+1) - theta_k||_2``.
    """

    trial: NDArray[np.int_]
    asymptotic: NDArray[np.float64]
    recursion: NDArray[np.float64]
    kappa: float
    beta_theta: float


def lemma1_ratios(theta: ArrayLike, theta_hat: ArrayLike, K: ArrayLike) -> Lemma1Ratios:
    """Ratios of the observer error to Lemma 1's bounds over a campaign (values > 1 exceed a bound).

    Parameters
    ----------
    theta : array_like
        True ``theta_k``, shape ``(trials, N)``.
    theta_hat : array_like
        Observer estimates, same shape.
    K : array_like
        Observer gains (length ``N``).

    Returns
    -------
    Lemma1Ratios
    """
    th = np.atleast_2d(np.asarray(theta, dtype=float))
    tk = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    if th.shape != tk.shape:
        raise ValueError(f"theta {th.shape} and theta_hat {tk.shape} must have the same shape")
    T = th.shape[0]
    mu = np.abs(1.0 - np.broadcast_to(np.asarray(K, dtype=float), (th.shape[1],)))
    err = np.abs(th - tk)
    beta = float(np.max(np.linalg.norm(np.diff(th, axis=0), axis=1))) if T > 1 else 0.0
    k = np.arange(T)
    with np.errstate(divide="ignore", invalid="ignore"):
        asym = np.broadcast_to(beta / (1.0 - mu), err.shape)
        powk = mu[None, :] ** k[:, None]
        rec = powk * err[0][None, :] + beta * (1.0 - powk) / (1.0 - mu[None, :])

        def worst(bnd: NDArray[np.float64]) -> NDArray[np.float64]:
            r = np.where(err == 0.0, 0.0, err / bnd)
            r = np.where(bnd <= 0.0, np.where(err > 0.0, np.inf, 0.0), r)
            return np.max(r, axis=1)

        return Lemma1Ratios(k, worst(asym), worst(rec), float(np.linalg.norm(tk[0])), beta)
