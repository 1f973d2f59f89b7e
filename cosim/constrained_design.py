"""Constrained ILC in a campaign: the bounds in effect, the law that respects them, their metrics and summary.

:func:`campaign_bounds` resolves the scenario's constraint keys (:mod:`smcilc.cosim.constraints`) against the
control input's declared ``min``/``max`` once the FMU is open; :func:`constrain` turns the scenario's law into
the constrained norm-optimal law or a projected law; :func:`bound_columns` are the per-trial columns of
``metrics.csv`` (the applied input's largest bound violation and its active-constraint count, for every law
while bounds are in effect: an unconstrained law shows how far it leaves them); :func:`constraint_lines` is
what the run summary says about them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smcilc.cosim.constraints import effective_constraints
from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.constrained import ConstrainedNormOptimalIlc, InputBounds, ProjectedLaw, bound_metrics
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator
from smcilc.cosim.scenario import Scenario

__all__ = ["BOUND_COLUMNS", "CampaignBounds", "bound_columns", "campaign_bounds", "constrain", "constraint_lines",
           "record_bound_metrics"]

BOUND_COLUMNS = ("bound_violation", "active_constraints")
"""Columns ``metrics.csv`` gains while bounds are in effect (after the columns every campaign writes)."""


@dataclass(frozen=True)
class CampaignBounds:
    """The bounds of a campaign and where each came from.

    Attributes
    ----------
    bounds : InputBounds
        The bounds (may be empty).
    sources : dict
        ``{"u_min": "given" | "declared min of input 'u'", ...}`` for each bound.
    project : bool
        Whether an unconstrained law's update is projected onto them (``[law] project``).
    enforced : bool
        False when the bounds are only the input's declared range, watched (metrics) but not enforced: the
        scenario's law takes no bounds, or its keys say ``"none"``.
    """

    bounds: InputBounds
    sources: dict = field(default_factory=dict)
    project: bool = False
    enforced: bool = True

    @property
    def empty(self) -> bool:
        return self.bounds.empty

    def record(self) -> dict:
        """Plain data for the manifest (``gains.constraints``)."""
        return {**self.bounds.to_dict(), "sources": dict(self.sources), "project": self.project,
                "enforced": self.enforced}


def campaign_bounds(scenario: Scenario, input_attributes: dict | None) -> CampaignBounds:
    """The bounds in effect: the scenario's constraint keys, ``"declared"`` read from the input's declared range.

    Raises
    ------
    InputError
        When the declared range and a given bound leave no input (``u_min > u_max``), naming the keys.
    """
    law = scenario.law
    if scenario.plant.mimo:  # bounds are for single-input plants (the scenario refuses constraint keys there)
        return CampaignBounds(bounds=InputBounds(), enforced=False)
    cfg = effective_constraints(law.kind, law.constraints, scenario.observer is not None)
    attrs = input_attributes or {}
    name = attrs.get("name", scenario.plant.input)
    values, sources = {}, {}
    for key, attr in (("u_min", "min"), ("u_max", "max")):
        value = getattr(cfg, key)
        if value == "declared":
            declared = attrs.get(attr)
            if declared is not None and np.isfinite(declared):
                values[key], sources[key] = float(declared), f"declared {attr} of input '{name}'"
        elif value != "none":
            values[key], sources[key] = float(value), "given"
    for key in ("du_max", "y_min", "y_max"):
        if getattr(cfg, key) is not None:
            values[key], sources[key] = getattr(cfg, key), "given"
    if "u_min" in values and "u_max" in values and values["u_min"] > values["u_max"]:
        raise InputError(f"{scenario.path}: key 'law.u_min': u_min = {values['u_min']:g} ({sources['u_min']}) is "
                         f"above u_max = {values['u_max']:g} ({sources['u_max']}): no input fits")
    enforced = bool(values)
    if not values:  # nothing enforced: watch the declared range (an unconstrained law's input may leave it)
        for key, attr in (("u_min", "min"), ("u_max", "max")):
            declared = attrs.get(attr)
            if declared is not None and np.isfinite(declared):
                values[key], sources[key] = float(declared), f"declared {attr} of input '{name}', not enforced"
    bounds = InputBounds(lower=values.get("u_min"), upper=values.get("u_max"), rate=values.get("du_max"),
                         y_lower=values.get("y_min"), y_upper=values.get("y_max"))
    return CampaignBounds(bounds=bounds, sources=sources, project=cfg.project, enforced=enforced)


def constrain(law: IlcLaw, scenario: Scenario, H: LiftedOperator, bounds: CampaignBounds, y_d: np.ndarray,
              e0: np.ndarray | None = None) -> IlcLaw:
    """The law that respects ``bounds``: norm-optimal becomes constrained, others projected when asked.

    ``e0`` (trial 0's error, at design) is checked: output bounds no input within the bounds can meet on the
    model are bad input.

    Raises
    ------
    InputError
        If the bounds leave no feasible input at trial 0 (one line naming the keys).
    """
    if bounds.empty or not bounds.enforced:
        return law
    if scenario.law.kind == "norm_optimal":
        constrained = ConstrainedNormOptimalIlc(H, law.q_weight, law.r_weight, getattr(law, "s_weight", 0.0),
                                                bounds=bounds.bounds, y_d=y_d)
        constrained.auto = getattr(law, "auto", None)
        if e0 is not None and constrained.feasibility(e0) == "primal_infeasible":
            keys = [k for k in ("u_min", "u_max", "du_max", "y_min", "y_max") if k in bounds.sources]
            raise InputError(f"{scenario.path}: keys {', '.join('law.' + k for k in keys)}: no input within the "
                             "bounds keeps the predicted output of trial 1 within y_min .. y_max (the reference is "
                             "unreachable inside them); widen the bounds")
        return constrained
    if bounds.project:
        return ProjectedLaw(law, bounds.bounds, scenario.horizon)
    return law


def bound_columns(metrics: dict, trials: int) -> None:
    """Add the :data:`BOUND_COLUMNS` (nan) to a campaign's metrics when they are missing."""
    for column in BOUND_COLUMNS:
        if column not in metrics:
            metrics[column] = np.full(trials, np.nan)


def record_bound_metrics(metrics: dict, k: int, u: np.ndarray, bounds: CampaignBounds) -> None:
    """Trial ``k``'s applied input ``u`` against the bounds, into the metrics."""
    violation, active = bound_metrics(u, bounds.bounds)
    metrics["bound_violation"][k] = violation
    metrics["active_constraints"][k] = active


def constraint_lines(manifest: dict) -> list[str]:
    """The run summary's lines about the bounds (none without bounds)."""
    record = (manifest.get("gains") or {}).get("constraints")
    if not record or not record["sources"]:
        return []
    parts = [f"{key} = {record[key]:g} ({source})" for key, source in record["sources"].items()]
    law = manifest.get("law") or {}
    if law.get("law") == "constrained_norm_optimal":
        solves = law.get("solves", [])
        bad = [k for k, s in enumerate(solves) if s["status"] != "solved"]
        how = (f"constrained norm-optimal ILC, a QP per trial ({law.get('structure')}): "
               + (f"{len(solves)} solved" if not bad else f"{len(bad)} of {len(solves)} not solved exactly "
                  f"(first at trial {bad[0]}: {solves[bad[0]]['status']})"))
    elif "projection" in law:
        how = f"{law.get('law')} ILC projected onto them (a heuristic)"
    elif record.get("enforced", True):  # pragma: no cover - every enforced bound has a law that enforces it
        how = "enforced"
    else:
        how = f"not enforced by the {law.get('law')} law (metrics.csv shows how far its input leaves them)"
    return ["bounds: " + ", ".join(parts) + f"; {how}"]
