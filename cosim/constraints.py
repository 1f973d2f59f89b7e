"""The ``[law]`` keys of constrained ILC, read and validated (scenario side; no FMU opened).

Keys (README, section "Constrained ILC")::

    u_min = "declared"     # a number, "declared" (the input variable's declared min, if any) or "none"
    u_max = "declared"     # likewise with the declared max
    du_max = 0.1           # |u(t+1) - u(t)| <= du_max within a trial (optional)
    y_min = -1.0           # bounds on the predicted output (norm_optimal only, optional)
    y_max = 1.0
    project = false        # other laws: project their update onto the bounds (a heuristic)

For ``kind = "norm_optimal"`` the bounds default to the declared range: with a bound in effect the law is
the constrained norm-optimal law (:class:`~smcilc.cosim.ilc.constrained.ConstrainedNormOptimalIlc`), else the
plain one.  Other laws take bounds only with ``project = true`` (then ``u_min``/``u_max`` default to
``"declared"`` too).  The declared range is read when the FMU is opened
(:func:`smcilc.cosim.constrained_design.resolve_bounds`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["CONSTRAINT_KEYS", "ConstraintConfig", "effective_constraints", "read_constraints"]

CONSTRAINT_KEYS = frozenset({"u_min", "u_max", "du_max", "y_min", "y_max", "project"})
_RANGE_WORDS = ("declared", "none")


@dataclass(frozen=True)
class ConstraintConfig:
    """The constraint keys of ``[law]``: ``u_min``/``u_max`` a number, ``"declared"`` or ``"none"``."""

    u_min: float | str = "none"
    u_max: float | str = "none"
    du_max: float | None = None
    y_min: float | None = None
    y_max: float | None = None
    project: bool = False

    @property
    def active(self) -> bool:
        """True when any bound may be in effect (a declared range counts until the FMU says)."""
        return (self.u_min != "none" or self.u_max != "none" or self.du_max is not None or self.y_min is not None
                or self.y_max is not None)


def _number(fail, t: dict, key: str) -> float | None:
    value = t.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail(f"law.{key}", f"expected a finite number, found {value!r}")
    return float(value)


def _range(fail, t: dict, key: str, default: str) -> float | str:
    value = t.get(key, default)
    if value in _RANGE_WORDS:
        return value
    if isinstance(value, str):
        raise fail(f"law.{key}", f"expected a finite number, \"declared\" or \"none\", found {value!r}")
    return _number(fail, {key: value}, key)


def read_constraints(t: dict, kind: str, has_observer: bool,
                     fail: Callable[[str, str], Exception]) -> ConstraintConfig | None:
    """The constraint keys of the ``[law]`` table ``t`` of a law of ``kind`` (None when none is given).

    None keeps the identity of a scenario without constraint keys as it was before they existed
    (:mod:`smcilc.cosim.identity` drops None); :func:`effective_constraints` gives its defaults.

    ``fail(key, message)`` returns the scenario's error for a key (``law.u_min``, ...).

    Raises
    ------
    ScenarioError
        One line naming the key: a bound that is not a number, ``u_min > u_max``, ``y_min > y_max``,
        ``du_max <= 0``, bounds on a law that takes none, output bounds on a projected law, bounds with the
        disturbance observer.
    """
    project = t.get("project", False)
    if not isinstance(project, bool):
        raise fail("law.project", f"expected true or false, found {project!r}")
    constrained_kind = kind == "norm_optimal"
    if project and constrained_kind:
        raise fail("law.project", "norm_optimal solves the constrained problem itself; remove project")
    given = sorted(CONSTRAINT_KEYS & set(t) - {"project"})
    if not constrained_kind and not project:
        if given:
            raise fail(f"law.{given[0]}", f"law kind {kind!r} takes bounds only with project = true (its update "
                                        "projected onto them: a heuristic), or use kind = \"norm_optimal\"")
        return None
    if not given and not project:
        return None
    default = "declared" if not has_observer else "none"
    cfg = ConstraintConfig(u_min=_range(fail, t, "u_min", default), u_max=_range(fail, t, "u_max", default),
                           du_max=_number(fail, t, "du_max"), y_min=_number(fail, t, "y_min"),
                           y_max=_number(fail, t, "y_max"), project=project)
    if isinstance(cfg.u_min, float) and isinstance(cfg.u_max, float) and cfg.u_min > cfg.u_max:
        raise fail("law.u_min", f"u_min = {cfg.u_min:g} is above u_max = {cfg.u_max:g}: no input fits")
    if cfg.y_min is not None and cfg.y_max is not None and cfg.y_min > cfg.y_max:
        raise fail("law.y_min", f"y_min = {cfg.y_min:g} is above y_max = {cfg.y_max:g}: no output fits")
    if cfg.du_max is not None and not cfg.du_max > 0:
        raise fail("law.du_max", f"expected du_max > 0, found {cfg.du_max:g}")
    if project and (cfg.y_min is not None or cfg.y_max is not None):
        raise fail("law.y_min" if cfg.y_min is not None else "law.y_max",
                    "output bounds need a model of the plant: use kind = \"norm_optimal\" (projection takes u_min, "
                    "u_max, du_max)")
    if has_observer and given:
        raise fail(f"law.{given[0]}", "bounds and the disturbance observer do not go together (its l theta_hat term "
                                    "would leave the bounds); remove [observer] or the bounds")
    return cfg


def effective_constraints(kind: str, config: ConstraintConfig | None, has_observer: bool) -> ConstraintConfig:
    """The constraints in effect: ``config``, else the defaults (norm_optimal without observer: the declared range)."""
    if config is not None:
        return config
    if kind == "norm_optimal" and not has_observer:
        return ConstraintConfig(u_min="declared", u_max="declared")
    return ConstraintConfig()
