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
from smcilc.optim.growth import TransientGrowth, format_log10
from smcilc.optim.structured import is_structured, lifted_abs

__all__ = ["LAW_UPDATES", "LEARNS", "TREND", "check_law_updates", "check_learns", "check_lifted_model",
           "check_prediction", "check_stepping", "check_trend", "cosim_outcome", "model_tolerance"]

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


TREND = "co-simulation: RMS trend within the certified transient growth"
LAW_UPDATES = "co-simulation: every trial's update is the law's (its trial map)"
LEARNS = "co-simulation: the campaign learned (tolerance reached, growth bound kept)"
_TREND_RTOL = 1e-9


def check_trend(outcome: dict[str, Any] | None, growth: TransientGrowth | None, why_not: str | None,
                linear_from: int | None, e: NDArray[np.float64] | None) -> Check:
    """The co-simulated error norms against the certified transient growth of the law's map.

    On a nominal campaign whose error obeys the certified map (``e_k = M^(k-s) e_s`` from the first
    linear trial ``s``), ``||e_k|| <= G ||e_s||`` with ``G = max(1, max_(j <= k-s) ||M^j||_2)``.  A
    campaign that stopped at the divergence limit after a huge but certified transient is
    *consistent* (whether it learned is :func:`check_learns`'s answer); exceeding the bound is not.

    Parameters
    ----------
    outcome : dict or None
        :func:`cosim_outcome`.
    growth : TransientGrowth or None
        The map's transient growth (with :attr:`~smcilc.optim.growth.TransientGrowth.within` the trials).
    why_not : str or None
        Why the error is not a power of the map applied to ``e_s`` (a disturbance, ``Q != 1``, ...).
    linear_from : int or None
        First trial from which the law is linear.
    e : numpy.ndarray or None
        Co-simulated errors.

    Returns
    -------
    Check
        Not applicable without a co-simulation, a growth bound or a nominal linear phase.
    """
    if outcome is None or e is None:
        return not_applicable(TREND, "||M^k||", "cosim_consistent", "no co-simulated campaign.")
    if growth is None or why_not is not None:
        return not_applicable(TREND, "||M^k||", "cosim_consistent", why_not or "no certified map to bound the growth.")
    if linear_from is None or linear_from >= e.shape[0] - 1:
        return not_applicable(TREND, "||M^k||", "cosim_consistent", "fewer than two trials of the linear phase.")
    span = e.shape[0] - 1 - linear_from
    w = growth.within
    log_bound = w.bound() if w is not None and growth.trials is not None and growth.trials - 1 >= span \
        else growth.bound()
    if not math.isfinite(log_bound):
        return not_applicable(TREND, "||M^k||", "cosim_consistent",
                              "the transient growth within the campaign's trials is not bounded above.")
    norms = np.linalg.norm(e[linear_from:], axis=1)
    ref = float(norms[0])
    if ref == 0.0:
        excess = 0.0 if not np.any(norms) else math.inf
    else:
        excess = math.log(float(np.max(norms)) / ref) - max(0.0, log_bound)
    ok = excess <= math.log1p(_TREND_RTOL)
    values = {"diverged_at": outcome["diverged_at"], "final_over_initial": outcome["final_over_initial"],
              "max_over_initial": outcome["max_over_initial"], "linear_from": linear_from,
              "log10_growth_bound": log_bound / math.log(10.0), "log10_max_norm_over_growth_bound":
              excess / math.log(10.0)}
    stopped = (f"; it stopped at the divergence limit at trial {outcome['diverged_at']}, within the certified "
               "transient" if outcome["diverged_at"] is not None and ok else "")
    return Check(
        name=TREND, equation="||M^k||", answer="cosim_consistent", status=status_of(ok), values=values,
        tolerance=_TREND_RTOL,
        detail=(f"From trial {linear_from} the error norm grew at most "
                f"{format_log10((excess + max(0.0, log_bound)) / math.log(10.0))} x, the certified bound is "
                f"{format_log10(max(0.0, log_bound) / math.log(10.0))} x: "
                + ("consistent with the law's map" + stopped + "." if ok else
                   "the error grew BEYOND the transient growth the map allows (H or the law does not describe "
                   "the campaign).")),
    )


def check_law_updates(u: NDArray[np.float64] | None, predicted: NDArray[np.float64] | None,
                      allowance: NDArray[np.float64] | None, why_not: str | None = None) -> Check:
    """Every recorded ``u_(k+1)`` against the law's update from the recorded ``u_k``, ``e_k`` (and ``theta_hat_k``).

    Parameters
    ----------
    u : numpy.ndarray or None
        Co-simulated inputs, ``(trials, N)``.
    predicted : numpy.ndarray or None
        The law's ``u_(k+1)`` for ``k = 0..trials-2``, computed by the certificate from its own record.
    allowance : numpy.ndarray or None
        Per trial, the rounding the law's arithmetic may leave.
    why_not : str, optional
        Why the updates cannot be recomputed.

    Returns
    -------
    Check
        Fails when a trial's input is not what the certified law computes: the certificate would be about
        another law, other gains or another record than the one that ran.
    """
    if why_not is not None or u is None or predicted is None or u.shape[0] < 2:
        return not_applicable(LAW_UPDATES, "trial map", "cosim_consistent", why_not or "fewer than two trials.")
    dev = np.max(np.abs(u[1:] - predicted), axis=1)
    ratio = dev / allowance
    worst = int(np.argmax(ratio))
    ok = bool(np.all(ratio <= 1.0))
    return Check(
        name=LAW_UPDATES, equation="trial map", answer="cosim_consistent", status=status_of(ok),
        values={"trials_tested": int(dev.size), "max_abs_deviation": float(dev.max()), "worst_trial": worst,
                "worst_deviation_over_allowance": float(ratio[worst])},
        tolerance=float(np.max(allowance)),
        detail=(f"On {dev.size} trials the recorded input u_(k+1) equals the certified law's update to "
                f"{float(dev.max()):.3g}: " + ("the certificate is about the law that ran." if ok else
                                               f"trial {worst + 1} is NOT the certified law's update "
                                               f"({float(ratio[worst]):.3g} x the allowance).")),
    )


def check_learns(outcome: dict[str, Any] | None, tolerance: float, growth_bound: float,
                 floor: dict[str, Any] | None) -> Check:
    """The campaign learned: its RMS reached ``tolerance`` of the initial RMS (above the law's error floor) and
    never exceeded ``growth_bound`` times the initial RMS.

    The target is ``tolerance * rms_0 + floor`` (``floor`` the converged error RMS a Q-filtered law keeps);
    the final trial must be within it too (learned, and still learned).

    Parameters
    ----------
    outcome : dict or None
        :func:`cosim_outcome`.
    tolerance, growth_bound : float
        ``[verify] tolerance`` and ``[verify] growth_bound``.
    floor : dict or None
        The law's converged error floor (``rms``; ``None`` when unknown or zero).

    Returns
    -------
    Check
        Not applicable without a co-simulated campaign.
    """
    if outcome is None:
        return not_applicable(LEARNS, "RMS", "learns", "no co-simulated campaign.")
    r0, rms = outcome["initial_rms"], np.asarray(outcome["rms"], dtype=float)
    floor_rms = float(floor["rms"]) if floor and floor.get("rms") else 0.0
    target = tolerance * r0 + floor_rms
    reached = _first_below(rms, target)
    peak = float(np.max(rms))
    kept = peak <= growth_bound * r0
    final_ok = bool(rms[-1] <= target)
    ok = reached is not None and final_ok and kept
    why = []
    if reached is None:
        why.append(f"the RMS never reached {target:.3g} (best {float(np.min(rms)) / r0:.3g} x the initial, final "
                   f"{outcome['final_over_initial']:.3g} x)")
    elif not final_ok:
        why.append(f"reached the tolerance at trial {reached} but ended at {float(rms[-1]):.3g} > {target:.3g}")
    if not kept:
        why.append(f"the RMS rose to {outcome['max_over_initial']:.3g} x the initial at trial "
                   f"{outcome['max_at_trial']}, beyond the growth bound {growth_bound:g} x")
    return Check(
        name=LEARNS, equation="RMS", answer="learns", status=status_of(ok),
        values={"initial_rms": r0, "target_rms": target, "tolerance": tolerance, "floor_rms": floor_rms,
                "reached_at_trial": reached, "final_rms": float(rms[-1]),
                "max_over_initial": outcome["max_over_initial"],
                "growth_bound": growth_bound, "trials": int(rms.size), "diverged_at": outcome["diverged_at"]},
        tolerance=tolerance,
        detail=((f"The RMS reached the target {target:.3g} ({tolerance:g} x the initial"
                 + (f" above the law's floor {floor_rms:.3g}" if floor_rms else "") + f") at trial {reached} of "
                 f"{rms.size} and never exceeded {growth_bound:g} x the initial: the campaign learned.") if ok else
                "The campaign did NOT learn: " + "; ".join(why) + "."),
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
