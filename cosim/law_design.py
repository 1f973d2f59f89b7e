"""Law design for a campaign: resolve the scenario's gains from trial-0 data and build its law.

:func:`design` resolves ``auto``/``proposed`` gains (paper Theorem 3) and checks that they are safe;
:func:`build_law` constructs the scenario's law with them; :func:`observer_z0` is the observer's initial
state.  The campaign loop (:mod:`smcilc.cosim.campaign`) calls these between trial 0 and its update.
"""

from __future__ import annotations

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.gains import (
    WELL_POSED_MAX_COS2,
    GainSafety,
    armstrong_direction,
    design_gains,
    gain_safety,
    p_direction,
    paper_closed_form,
    smc_direction,
)
from smcilc.cosim.ilc.laws import ArmstrongIlc, IlcLaw, NormOptimalIlc, PIlc, SmcIlc
from smcilc.cosim.ilc.lifted import LiftedOperator
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.scenario import Scenario

__all__ = ["build_law", "design", "observer_z0"]


def observer_z0(scenario: Scenario, gains: np.ndarray, e0: np.ndarray) -> np.ndarray:
    """The observer's initial state ``z_0`` from the scenario (``zero``, ``k_e0`` or a given list)."""
    z0 = scenario.observer.z0
    if z0 == "zero":
        return np.zeros_like(e0)
    if z0 == "k_e0":
        return gains * e0
    return np.asarray(z0, dtype=float)


def _direction(law_cfg, rule: str):
    """The update direction a gain is designed for: the law's own, or the proposed SMC law's."""
    if law_cfg.kind == "norm_optimal":
        return None
    if rule != "proposed" and law_cfg.kind == "armstrong":
        return armstrong_direction(law_cfg.alpha)
    if rule != "proposed" and law_cfg.kind == "p":
        return p_direction()
    if law_cfg.kind == "smc" and law_cfg.switching == "boundary_layer":
        # per sample, as the law acts on trial 0: reaching term outside the layer, linear inside
        reaching, rho = smc_direction(law_cfg.alpha), law_cfg.rho
        return lambda e: np.where(np.abs(e) >= rho, reaching(e), e)
    return smc_direction(law_cfg.alpha)  # the proposed law, as it acts on trial 0 (reaching)


_GAMMA_RULE = {
    "auto": "predicted-RMS optimum (Theorem 3) for this law's own direction",
    "proposed": "the proposed SMC law's gamma* (the paper's P-ILC convention k1 = gamma_opt)",
    "explicit": "given in the scenario",
}


def _refuse_unsafe(scenario: Scenario, safety: GainSafety, two_gain: bool) -> None:
    """Raise an InputError for an unsafe designed gain unless ``allow_unsafe_gains`` (one line, the safe interval)."""
    if safety.safe or scenario.law.allow_unsafe_gains:
        return
    fix = "or set allow_unsafe_gains = true in [law] to run it anyway"
    if not safety.well_posed:
        raise InputError(
            f"{scenario.path}: key 'observer.l': the two-gain design (gamma, l) is ill-posed: cos^2(H f(e0), "
            f"H theta_hat0) = {safety.cos2:.6g} > {WELL_POSED_MAX_COS2} (condition number {safety.condition:.3g}), "
            f"so gamma* = {safety.gamma:.6g} and l* swing with small changes of the data "
            f"(rho(I - gamma H) = {safety.rho:.4g}); give l a number, or gamma a number in the safe interval "
            f"{safety.interval_text()}, {fix}")
    raise InputError(
        f"{scenario.path}: key 'law.gamma': the designed gain gamma = {safety.gamma:.6g} gives rho(I - gamma H) = "
        f"{safety.rho:.4g} >= 1, so learning diverges (Theorem 1); safe interval {safety.interval_text()}; "
        f"give gamma a number inside it{', or l a number' if two_gain else ''}, {fix}")


def design(scenario: Scenario, H: LiftedOperator, e0: np.ndarray, theta_hat0: np.ndarray | None) -> dict:
    """Resolve ``auto``/``proposed`` gains from trial-0 data (Theorem 3) and check that they are safe.

    ``auto`` minimises the predicted trial-1 RMS for the law's own direction, ``proposed`` for the
    proposed SMC law's.  Returns a dict with ``gamma``, ``l``, a record of how they were obtained and,
    for the gamma-laws, ``safety`` (:class:`~smcilc.cosim.ilc.gains.GainSafety`).

    Raises
    ------
    InputError
        If a designed gain gives ``rho(I - gamma H) >= 1`` or a two-gain design is ill-posed
        (``cos^2 > WELL_POSED_MAX_COS2``), unless the scenario sets ``allow_unsafe_gains = true``.
        A gain given as a number is run as given (``safety`` records whether it is safe).
    """
    law, obs = scenario.law, scenario.observer
    source = law.gamma if law.gamma in ("auto", "proposed") else "explicit"
    gamma_auto = source != "explicit"
    l_auto = obs is not None and obs.l == "auto"
    th = theta_hat0 if theta_hat0 is not None and np.any(theta_hat0) else None
    record: dict = {"gamma_source": source if law.kind != "norm_optimal" else "no gamma",
                    "l_source": ("auto" if l_auto else "explicit") if obs else "no observer"}
    if law.kind != "norm_optimal":
        record["gamma_rule"] = _GAMMA_RULE[source]
    gamma = None if law.kind == "norm_optimal" else (None if gamma_auto else float(law.gamma))
    comp = 0.0 if obs is None else (None if l_auto else float(obs.l))
    direction = _direction(law, source)
    two_gain = None
    if gamma_auto and (comp is None or th is None):
        if comp is None and th is not None:
            two_gain = (H @ direction(e0), H @ th)  # m and b of the normal equations
        try:
            d = design_gains(H, e0, direction, th if comp is None else None)
        except ValueError as exc:  # exactly singular: nothing to run, even when unsafe gains are allowed
            raise InputError(f"{scenario.path}: key '{'observer.l' if two_gain else 'law.gamma'}': {exc}") from None
        record["design"] = d.to_dict()
        gamma = d.gamma
        if comp is None:
            comp = d.l if d.l is not None else 0.0
            if th is not None:
                pg, pl = paper_closed_form(H, e0, direction, th)
                record["paper_closed_form"] = {"gamma": pg, "l": pl}
    elif gamma_auto or comp is None:
        # one gain free, the other fixed: least squares on the predicted error
        # e1 = e0 + th - gamma H f(e0) - l H th  (th = theta_hat0, zero without observer)
        thv = th if th is not None else np.zeros_like(e0)
        columns, names, rhs = [], [], e0 + thv
        if law.kind == "norm_optimal":
            rhs = rhs - H @ NormOptimalIlc(H, law.q_weight, law.r_weight).update(e0).du
        elif gamma_auto:
            columns.append(H @ direction(e0))
            names.append("gamma")
        else:
            rhs = rhs - gamma * (H @ direction(e0))
        if comp is None:
            if th is None:
                comp = 0.0
                record["l_source"] = "auto: theta_hat_0 = 0, so l has no effect on the prediction; l = 0"
            else:
                columns.append(H @ thv)
                names.append("l")
        else:
            rhs = rhs - comp * (H @ thv)
        if columns:
            sol, *_ = np.linalg.lstsq(np.column_stack(columns), rhs, rcond=None)
            values = dict(zip(names, (float(v) for v in sol), strict=True))
            gamma = values.get("gamma", gamma)
            comp = values.get("l", comp)
            record["design"] = {"method": "least squares over " + ", ".join(names), **values}
    if gamma is not None:  # a designed gain must be safe; a given one is run as given and its safety recorded
        safety = gain_safety(H, gamma, two_gain)
        if gamma_auto:
            _refuse_unsafe(scenario, safety, two_gain is not None)
        record["safety"] = {**safety.to_dict(), "run_unsafe": not safety.safe}
    return {"gamma": gamma, "l": comp, **record}


def build_law(scenario: Scenario, H: LiftedOperator, gamma: float | None, comp: float,
              observer: DisturbanceObserver | None) -> IlcLaw:
    """Construct the scenario's law with resolved gains."""
    law = scenario.law
    kw = {"observer": observer, "l": comp if observer is not None else 0.0}
    if law.kind == "p":
        return PIlc(gamma, **kw)
    if law.kind == "armstrong":
        return ArmstrongIlc(gamma, law.alpha, **kw)
    if law.kind == "smc":
        return SmcIlc(gamma, law.alpha, rho=law.rho, switching=law.switching, **kw)
    return NormOptimalIlc(H, law.q_weight, law.r_weight, **kw)
