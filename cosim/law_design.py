"""Law design for a campaign: resolve the scenario's law and gains from trial-0 data and build the law.

:func:`design` resolves ``auto``/``proposed`` gains (paper Theorem 3) and checks that they are safe, designs
the Q-filtered, model-inverse and norm-optimal laws (:mod:`smcilc.cosim.ilc.filter_design`), and resolves
``law.kind = "auto"`` (:func:`smcilc.cosim.ilc.law_choice.choose_law`); :func:`build_law` constructs the law
from that record (also on resume: the record is the checkpoint's ``gains``); :func:`observer_z0` is the
observer's initial state.  The campaign loop (:mod:`smcilc.cosim.campaign`) calls these between trial 0
and its update.
"""

from __future__ import annotations

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.filter_design import (
    FINITE_CHECK_MAX_N,
    DesignError,
    QFilterSettings,
    design_model_inverse,
    design_qfilter,
    explicit_qfilter,
)
from smcilc.cosim.ilc.filtered_laws import ModelInverseIlc, QFilterIlc
from smcilc.cosim.ilc.fir import Fir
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
from smcilc.cosim.ilc.law_choice import AUTO_TRIALS, choose_law, regularisation_rule
from smcilc.cosim.ilc.laws import ArmstrongIlc, IlcLaw, NormOptimalIlc, PIlc, SmcIlc
from smcilc.cosim.ilc.lifted import LiftedOperator
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.scenario import Scenario

__all__ = ["GAMMA_FREE_LAWS", "LEARN_TOLERANCE", "build_law", "design", "learn_tolerance", "observer_z0"]

GAMMA_FREE_LAWS = ("norm_optimal", "qfilter", "model_inverse")
"""Laws without the learning gain gamma of the paper's theorems."""
LEARN_TOLERANCE = 1e-3
"""The fraction of the initial RMS a law must reach to learn (the default of ``[verify] tolerance``)."""


def learn_tolerance(scenario: Scenario) -> float:
    """The scenario's ``[verify] tolerance`` (the fraction of the initial RMS the campaign must reach)."""
    return float(getattr(scenario.verify, "tolerance", LEARN_TOLERANCE))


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
    if law_cfg.kind in GAMMA_FREE_LAWS:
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
    """Resolve the scenario's law from trial-0 data: gains (Theorem 3), designs, ``law.kind = "auto"``.

    ``gamma = "auto"`` minimises the predicted trial-1 RMS for the law's own direction, ``proposed`` for the
    proposed SMC law's.  Returns a dict with ``gamma``, ``l``, a record of how they were obtained and, for the
    gamma-laws, ``safety`` (:class:`~smcilc.cosim.ilc.gains.GainSafety`); for a designed law (Q-filtered,
    model-inverse, norm-optimal with ``r_weight = "auto"``) its ``law_design`` record; for ``law.kind =
    "auto"`` the resolved ``law`` and the ``auto`` record (chosen kind and reason) as well.

    Raises
    ------
    InputError
        If a designed gain gives ``rho(I - gamma H) >= 1`` or a two-gain design is ill-posed
        (``cos^2 > WELL_POSED_MAX_COS2``), unless the scenario sets ``allow_unsafe_gains = true``.
        A gain given as a number is run as given (``safety`` records whether it is safe).  Also when no
        Q-filtered design meets its rule (a design given in full is run as given).
    """
    law, obs = scenario.law, scenario.observer
    if law.kind == "auto":
        return _resolve_auto(scenario, H, e0)
    law_record = _design_gamma_free(scenario, H, e0) if law.kind in GAMMA_FREE_LAWS else {}
    source = law.gamma if law.gamma in ("auto", "proposed") else "explicit"
    gamma_auto = source != "explicit"
    l_auto = obs is not None and obs.l == "auto"
    th = theta_hat0 if theta_hat0 is not None and np.any(theta_hat0) else None
    gamma_free = law.kind in GAMMA_FREE_LAWS
    record: dict = {"gamma_source": source if not gamma_free else "no gamma",
                    "l_source": ("auto" if l_auto else "explicit") if obs else "no observer", **law_record}
    if not gamma_free:
        record["gamma_rule"] = _GAMMA_RULE[source]
    gamma = None if gamma_free else (None if gamma_auto else float(law.gamma))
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
        if gamma_free:
            rhs = rhs - H @ build_law(scenario, H, {**record, "gamma": None, "l": 0.0}, None).update(e0).du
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


def build_law(scenario: Scenario, H: LiftedOperator, gains: dict, observer: DisturbanceObserver | None) -> IlcLaw:
    """Construct the scenario's law from the record of :func:`design` (the campaign's ``gains``).

    The kind is ``gains["law"]`` when ``law.kind = "auto"`` resolved it, else the scenario's; designed laws
    take their filters and weights from ``gains["law_design"]``, so a resumed campaign rebuilds the same law.
    """
    law = scenario.law
    kind = gains.get("law", law.kind)
    comp = gains["l"]
    kw = {"observer": observer, "l": comp if observer is not None else 0.0}
    d = gains.get("law_design") or {}
    if kind == "p":
        out: IlcLaw = PIlc(gains["gamma"], **kw)
    elif kind == "armstrong":
        out = ArmstrongIlc(gains["gamma"], law.alpha, **kw)
    elif kind == "smc":
        out = SmcIlc(gains["gamma"], law.alpha, rho=law.rho, switching=law.switching, **kw)
    elif kind == "qfilter":
        out = QFilterIlc(H.n, Fir.from_dict(d["Q"]), Fir.from_dict(d["L"]), _summary(d), **kw)
    elif kind == "model_inverse":
        out = ModelInverseIlc(H, d["learning_rate"], d["regularisation"], Fir.from_dict(d["Q"]), _summary(d), **kw)
    elif d:
        out = NormOptimalIlc(H, d["q_weight"], d["r_weight"], d["s_weight"], **kw)
    else:
        out = NormOptimalIlc(H, law.q_weight, law.r_weight, law.s_weight or 0.0, **kw)
    out.auto = gains.get("auto")
    return out


def _summary(record: dict) -> dict:
    """A design record without its filter taps (they are in the law's trial map)."""
    return {k: v for k, v in record.items() if k not in ("Q", "L")}


def _qfilter_settings(cfg) -> QFilterSettings:
    def given(value):
        return None if value == "auto" else value

    return QFilterSettings(learning_filter=cfg.learning_filter, lead=given(cfg.lead),
                           inverse_taps=given(cfg.inverse_taps), learning_gain=given(cfg.learning_gain),
                           q_order=cfg.q_order, q_cutoff=given(cfg.q_cutoff))


def _informative_trials(H: LiftedOperator) -> int:
    """Trials a given law is predicted on the lifted model for its record: none above the dense limit (there
    the prediction would cost as much as the campaign's own updates; the campaign is the prediction)."""
    return AUTO_TRIALS if H.n <= FINITE_CHECK_MAX_N else 0


def _design_gamma_free(scenario: Scenario, H: LiftedOperator, e0: np.ndarray) -> dict:
    """``{"law_design": ...}`` for the Q-filtered and model-inverse laws and norm-optimal ``r_weight = "auto"``."""
    law, tol = scenario.law, learn_tolerance(scenario)
    if law.kind == "qfilter":
        settings = _qfilter_settings(law)
        fixed = (settings.learning_gain is not None and settings.q_cutoff is not None
                 and (settings.lead is not None or settings.inverse_taps is not None))
        try:
            qd = (explicit_qfilter if fixed else design_qfilter)(H, e0, settings, AUTO_TRIALS if not fixed
                                                                 else _informative_trials(H), tol)
        except DesignError as exc:
            raise InputError(f"{scenario.path}: key 'law.kind': {exc}; give the filters (learning_filter, lead or "
                             "inverse_taps, learning_gain, q_cutoff) to run a design as given, or use "
                             "kind = \"norm_optimal\"") from None
        return {"law_design": qd.to_dict()}
    if law.kind == "model_inverse":
        reg = regularisation_rule(H, e0, law.learning_rate)
        if law.regularisation == "auto":
            eps, how = reg.absolute, reg.how
        else:
            eps, how = law.regularisation * reg.h_norm**2, f"eps = {law.regularisation:g} ||H||_2^2 (given)"
        return {"law_design": design_model_inverse(H, e0, law.learning_rate, eps, how, law.q_order, law.q_cutoff,
                                                   _informative_trials(H), tol)}
    if law.r_weight == "auto":
        reg = regularisation_rule(H, e0)
        return {"law_design": {"q_weight": law.q_weight, "r_weight": law.q_weight * reg.absolute,
                               "s_weight": law.s_weight or 0.0, "rule": f"r = q {reg.how}"}}
    return {}


def _resolve_auto(scenario: Scenario, H: LiftedOperator, e0: np.ndarray) -> dict:
    """``law.kind = "auto"``: :func:`~smcilc.cosim.ilc.law_choice.choose_law` on trial 0's data."""
    try:
        gamma_design = design_gains(H, e0, p_direction()).gamma
    except ValueError:
        gamma_design = None
    choice = choose_law(H, e0, gamma_design, learn_tolerance(scenario))
    record = {"law": choice.kind, "auto": choice.record(), "law_design": choice.design, "l_source": "no observer"}
    if choice.kind != "p":
        return {"gamma": None, "l": 0.0, "gamma_source": "no gamma", **record}
    safety = gain_safety(H, choice.gamma)
    theorem3 = choice.gamma == gamma_design  # else the gamma minimising ||I - gamma H||_2
    return {"gamma": choice.gamma, "l": 0.0, "gamma_source": "auto" if theorem3 else "monotone",
            "gamma_rule": "law.kind = auto: P-type ILC with " + (_GAMMA_RULE["auto"] if theorem3 else
                                                               "the gamma minimising ||I - gamma H||_2")
            + ", which makes ||I - gamma H||_2 < 1", **record,
            "safety": {**safety.to_dict(), "run_unsafe": not safety.safe}}
