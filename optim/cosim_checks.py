"""Co-simulated evidence: the campaign's outcome and whether the certified model describes it.

A certificate computed from an ``H`` that does not describe the plant, or from gains other
than the ones that ran, must not pass; these checks compare the certificate's predictions
with what the FMU did.

Tolerances: a linear plant follows the lifted model to rounding, so the allowance on the
model error of trial ``k`` is ``10 (delta (||H|u_k| ||_inf + ||H|u_(k+1)| ||_inf) + 2 r) + 1e-10 s_k``
with ``delta`` the relative identification uncertainty (each trial's response may be off by that
fraction of its size: solver tolerance, nonlinearity), ``r`` the identification's repeatability and ``s_k`` the
largest magnitude among ``e_k, e_(k+1), H du_k, theta_k, |H| |u_k|, |H| |u_(k+1)|`` (the terms the
FMU's output sums, which set its rounding).  For a nonlinear plant ``delta`` is
its superposition/prediction error, measured at the identification amplitude.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smcilc.optim.check import Check, not_applicable, status_of
from smcilc.optim.powers import TransientGrowth
from smcilc.optim.structured import is_structured, lifted_abs

__all__ = ["check_lifted_model", "check_outcome", "check_prediction", "check_stepping", "cosim_outcome",
           "model_tolerance"]

_SAFETY = 10.0
_FLOOR = 1e-10


def _first_below(values: NDArray[np.float64], threshold: float) -> int | None:
    hits = np.flatnonzero(values <= threshold)
    return int(hits[0]) if hits.size else None


def cosim_outcome(e: NDArray[np.float64], diverged_at: int | None) -> dict[str, Any]:
    """RMS trend of the co-simulated campaign.

    Parameters
    ----------
    e : numpy.ndarray
        Errors of every trial, ``(trials, N)``.
    diverged_at : int or None
        Trial at which the campaign stopped as diverged.

    Returns
    -------
    dict
        ``rms`` per trial, ``initial_rms``, ``final_rms``, ``final_over_initial``,
        ``max_over_initial`` and the trial where it peaks, ``trials_to_10pct``,
        ``trials_to_1pct``, ``monotone_decrease`` (every trial below the previous),
        ``diverged_at`` and ``trials``.
    """
    rms = np.sqrt(np.mean(np.asarray(e, float) ** 2, axis=1))
    r0 = float(rms[0])
    ratio = rms / r0 if r0 > 0 else np.full_like(rms, math.nan)
    return {
        "trials": int(rms.size), "rms": rms, "initial_rms": r0, "final_rms": float(rms[-1]),
        "final_over_initial": float(ratio[-1]), "max_over_initial": float(np.max(ratio)),
        "max_at_trial": int(np.argmax(ratio)), "trials_to_10pct": _first_below(rms, 0.1 * r0),
        "trials_to_1pct": _first_below(rms, 0.01 * r0), "monotone_decrease": bool(np.all(np.diff(rms) < 0)),
        "diverged_at": diverged_at,
    }


def model_tolerance(H: NDArray[np.float64], e: NDArray[np.float64], u: NDArray[np.float64],
                    theta: NDArray[np.float64] | None, uncertainty: float, repeatability: float) -> NDArray[np.float64]:
    """Allowance on ``|e_(k+1) - (e_k - H du_k + theta_k)|_inf`` for ``k = 0..trials-2`` (module docstring)."""
    du = np.diff(u, axis=0)
    if is_structured(H):  # the same products, trial by trial as columns
        hdu = np.abs(H @ du.T).max(axis=0)
        hu = (lifted_abs(H) @ np.abs(u).T).max(axis=0)
    else:
        hdu = np.abs(du @ H.T).max(axis=1)
        hu = (np.abs(u) @ np.abs(H).T).max(axis=1)  # size of each trial's input response
    th = np.zeros_like(e[:-1]) if theta is None else np.nan_to_num(np.abs(theta[: e.shape[0] - 1]))
    scale = np.max(np.stack([np.abs(e[:-1]).max(axis=1), np.abs(e[1:]).max(axis=1), hdu, th.max(axis=1),
                             hu[:-1], hu[1:]]), axis=0)
    return _SAFETY * (uncertainty * (hu[:-1] + hu[1:]) + 2.0 * repeatability) + _FLOOR * np.maximum(scale, 1e-300)


def _model_residual(H, e, u, theta, k) -> NDArray[np.float64]:
    return e[k + 1] - (e[k] - H @ (u[k + 1] - u[k]) + theta[k])


def check_prediction(H: NDArray[np.float64], e: NDArray[np.float64] | None, u: NDArray[np.float64] | None,
                     theta: NDArray[np.float64] | None, e1_hat: NDArray[np.float64], theta_hat0: NDArray[np.float64],
                     tolerance: NDArray[np.float64] | None) -> Check:
    """The certificate's predicted ``e1_hat`` (34) against the co-simulated ``e_1``.

    ``e1_hat`` is the law's prediction with the certified gains and ``theta_hat0`` in place of
    the unknown ``theta_0``; the co-simulated ``e_1`` differs from it by exactly
    ``theta_0 - theta_hat0`` for a linear plant, which is added from the measured ``theta_0``.
    A wrong ``H``, other gains or another law than the one that ran make them differ.

    Parameters
    ----------
    H : numpy.ndarray
        Lifted matrix.
    e, u : numpy.ndarray or None
        Co-simulated errors and inputs.
    theta : numpy.ndarray or None
        Measured ``theta_k`` (zeros without disturbance).
    e1_hat : numpy.ndarray
        Predicted error of trial 1 at the gains used (from the law's CasADi problem).
    theta_hat0 : numpy.ndarray
        Observer estimate of trial 0 (zeros without observer).
    tolerance : numpy.ndarray or None
        :func:`model_tolerance` per trial.

    Returns
    -------
    Check
        Not applicable without two co-simulated trials or a measured ``theta_0``.
    """
    name = "co-simulation: predicted e1_hat (34) vs co-simulated e1"
    if e is None or u is None or e.shape[0] < 2 or tolerance is None:
        return not_applicable(name, "(34)", "cosim_consistent", "fewer than two co-simulated trials.")
    if theta is None or not np.all(np.isfinite(theta[0])):
        return not_applicable(name, "(34)", "cosim_consistent", "theta_0 was not measured (no probe trials).")
    expected = e1_hat + (theta[0] - theta_hat0)
    dev = float(np.max(np.abs(e[1] - expected)))
    ok = dev <= float(tolerance[0])
    return Check(
        name=name, equation="(34)", answer="cosim_consistent", status=status_of(ok),
        values={"max_abs_e1_minus_prediction": dev, "allowance": float(tolerance[0]),
                "max_abs_theta0_minus_theta_hat0": float(np.max(np.abs(theta[0] - theta_hat0))),
                "rms_e1_hat": float(np.sqrt(np.mean(e1_hat**2))), "rms_e1": float(np.sqrt(np.mean(e[1] ** 2)))},
        tolerance=float(tolerance[0]),
        detail=(f"The co-simulated e1 differs from the prediction e1_hat + (theta_0 - theta_hat0) by {dev:.3g} "
                f"(allowed {float(tolerance[0]):.3g}): " + ("the certificate describes the trial that ran." if ok else
                "the certified H, gains or law do NOT describe what the FMU did.")),
    )


def check_lifted_model(H: NDArray[np.float64], e: NDArray[np.float64] | None, u: NDArray[np.float64] | None,
                       theta: NDArray[np.float64] | None, tolerance: NDArray[np.float64] | None) -> Check:
    """Every co-simulated trial follows the lifted model (8): ``e_(k+1) = e_k - H du_k + theta_k``.

    Parameters
    ----------
    H : numpy.ndarray
        Lifted matrix.
    e, u : numpy.ndarray or None
        Co-simulated errors and inputs.
    theta : numpy.ndarray or None
        Measured ``theta_k`` (``nan`` rows where not measured).
    tolerance : numpy.ndarray or None
        :func:`model_tolerance` per trial.

    Returns
    -------
    Check
        Tested on every trial whose ``theta_k`` is known.
    """
    name = "co-simulation: every trial follows the lifted model (8)"
    if e is None or u is None or e.shape[0] < 2 or tolerance is None or theta is None:
        return not_applicable(name, "(8)", "cosim_consistent", "fewer than two co-simulated trials with known theta.")
    rows = [k for k in range(e.shape[0] - 1) if np.all(np.isfinite(theta[k]))]
    if not rows:
        return not_applicable(name, "(8)", "cosim_consistent", "theta_k was measured on no trial.")
    dev = np.array([float(np.max(np.abs(_model_residual(H, e, u, theta, k)))) for k in rows])
    ratio = dev / tolerance[rows]
    worst = int(np.argmax(ratio))
    ok = bool(np.all(ratio <= 1.0))
    return Check(
        name=name, equation="(8)", answer="cosim_consistent", status=status_of(ok),
        values={"trials_tested": len(rows), "max_abs_model_error": float(dev.max()), "worst_trial": rows[worst],
                "worst_error_over_allowance": float(ratio[worst])},
        tolerance=float(np.max(tolerance[rows])),
        detail=(f"On {len(rows)} trials the co-simulated error follows e_k - H du_k + theta_k to {dev.max():.3g}: "
                + ("H describes the plant." if ok else
                   f"H does NOT describe the plant (trial {rows[worst]}: {ratio[worst]:.3g} x the allowance).")),
    )


def check_outcome(outcome: dict[str, Any] | None, converges: Check, growth: TransientGrowth,
                  nominal: bool, linear_from: int | None, e: NDArray[np.float64] | None) -> Check:
    """The co-simulated RMS trend against the ``converges`` verdict and the transient-growth bound.

    When Theorem 1 says the learning converges, the campaign must not diverge, and on a
    nominal campaign every trial of the linear phase must satisfy
    ``||e_k|| <= G ||e_s||`` (``G`` the transient growth, ``s`` the first linear trial), since
    there ``e_k = (I - gamma H)^(k-s) e_s`` (``G`` is taken as at least 1: ``k = s`` is included).

    Parameters
    ----------
    outcome : dict or None
        :func:`cosim_outcome`.
    converges : Check
        The Theorem 1 check.
    growth : TransientGrowth
        ``max_k ||(I - gamma H)^k||_2``.
    nominal : bool
        No disturbance (``theta = 0`` on every trial).
    linear_from : int or None
        First trial from which the law is linear.
    e : numpy.ndarray or None
        Co-simulated errors.

    Returns
    -------
    Check
        Not applicable without a co-simulation or when Theorem 1 does not predict convergence.
    """
    name = "co-simulation: RMS trend consistent with the convergence verdict"
    if outcome is None or e is None:
        return not_applicable(name, "(17)", "cosim_consistent", "no co-simulated campaign.")
    if converges.status != "pass":
        return not_applicable(name, "(17)", "cosim_consistent", "Theorem 1 does not predict convergence here.")
    diverged = outcome["diverged_at"] is not None
    values: dict[str, Any] = {"diverged_at": outcome["diverged_at"],
                              "final_over_initial": outcome["final_over_initial"],
                              "max_over_initial": outcome["max_over_initial"],
                              "transient_growth": growth.factor, "linear_from": linear_from}
    excess = 0.0
    if nominal and linear_from is not None and linear_from < e.shape[0] - 1:
        norms = np.linalg.norm(e[linear_from:], axis=1)
        ref = float(norms[0])
        excess = float(np.max(norms) / (max(1.0, growth.factor) * ref)) if ref > 0 else 0.0
        values["max_norm_over_growth_bound"] = excess
    ok = not diverged and excess <= 1.0 + 1e-9
    return Check(
        name=name, equation="(17)", answer="cosim_consistent", status=status_of(ok),
        values=values, tolerance=1e-9,
        detail=(f"Final/initial RMS {outcome['final_over_initial']:.3g}, largest {outcome['max_over_initial']:.3g} x "
                f"initial at trial {outcome['max_at_trial']}: "
                + ("consistent with convergence and the transient growth." if ok else
                   ("the campaign DIVERGED although Theorem 1 holds." if diverged else
                    f"the error grew {excess:.3g} x beyond the transient-growth bound."))),
    )


STEPPING = "co-simulation: identification's trial equals plain fmpy stepping of a fresh instance"


def check_stepping(mismatch: float) -> Check:
    """The stepping self-check's warning as a failed check: the plant the tool identified is not the FMU's.

    Listed only while the warning stands (``stepping_mismatch`` in the identification data): then no
    co-simulated evidence can make ``cosim_consistent`` yes, since every trial came from the same stepping.

    Parameters
    ----------
    mismatch : float
        Largest difference between identification's first trial and the plain fmpy trial, over its allowance.
    """
    return Check(
        name=STEPPING, equation="-", answer="cosim_consistent", status=status_of(mismatch <= 1.0),
        values={"difference_over_allowance": float(mismatch)}, tolerance=1.0,
        detail=(f"Identification's first trial differs from a fresh instance stepped by plain fmpy by {mismatch:.3g} x "
                "the noise allowance: the campaign's trials are not the FMU's, whatever they agree with."
                if mismatch > 1.0 else "Identification's first trial equals plain fmpy stepping."),
    )
