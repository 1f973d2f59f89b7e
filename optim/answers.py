"""Answers a user can act on, decided by the checks: optimal, converges, monotone, learns, ...

==================  ================================================================
answer              decided by
==================  ================================================================
optimal             gamma-laws: closed form (32) vs CasADi/ipopt for the law that runs;
                    the gains used equal that optimum (a convention such as P-ILC with the
                    SMC law's gamma* is reported, not certified as optimal)
converges           the law's trial map ``M``: ``rho(M) < 1`` (gamma-laws: Theorem 1,
                    diagonal vs matrix powers); observer gains ``|1 - k_i| < 1``
monotone            ``||M||_2 < 1`` (the error norm decreases every trial)
learns              the co-simulated campaign reached its tolerance (default 1e-3 of the
                    initial RMS, above a Q-filtered law's floor) and its RMS never exceeded
                    the growth bound (default 10 x the initial RMS)
well_posed          the design is determined (gamma-laws: ``cos^2(a, b) <= 0.999``, one
                    gain ``a != 0``; other laws: ``K H != 0``, what they invert well conditioned)
cosim_consistent    predicted ``e1_hat`` vs co-simulated ``e1``; every trial follows the
                    lifted model and the law's update; Lemma 1's recursion on the estimates;
                    the RMS trend within the certified transient growth
paper_conditions    the paper's conditions as printed: Theorem 1 (17), Theorem 2 (31),
                    bound (19) finite
==================  ================================================================

Each answer is ``yes`` (every applicable deciding check passed), ``no`` (one failed with a
margin larger than the identification uncertainty), ``undecided`` (a deciding check's margin
does not exceed that uncertainty) or ``n/a`` (no deciding check applies).  ``not_applicable``
never counts as a pass: a required answer that is ``n/a`` fails the certificate.

The default required set (:func:`default_required`) is ``optimal`` (gamma-laws: the only laws with a
gain optimum), ``converges``, ``learns``, ``well_posed`` and ``cosim_consistent``.
"""

from __future__ import annotations

from typing import Any

from smcilc.optim.check import FAIL, PASS, Check
from smcilc.optim.theorem_checks import MONOTONE, THEOREM1

__all__ = ["ANSWERS", "DEFAULT_REQUIRED", "NA", "NO", "UNDECIDED", "YES", "decide", "default_required",
           "validate_required"]

YES, NO, UNDECIDED, NA = "yes", "no", "undecided", "n/a"
ANSWERS = ("optimal", "converges", "monotone", "learns", "well_posed", "cosim_consistent", "paper_conditions")
DEFAULT_REQUIRED = ("optimal", "converges", "learns", "well_posed", "cosim_consistent")
"""The default required set of a gamma-law; other laws drop ``optimal`` (:func:`default_required`)."""


def default_required(gamma_law: bool) -> tuple[str, ...]:
    """The answers a certificate requires unless the scenario says otherwise (``optimal`` only for gamma-laws)."""
    return DEFAULT_REQUIRED if gamma_law else tuple(n for n in DEFAULT_REQUIRED if n != "optimal")
# checks that decide an answer besides the one naming it as their own
_ALSO = {"paper_conditions": (THEOREM1, MONOTONE)}


def validate_required(required: Any) -> tuple[str, ...]:
    """Return ``required`` as a tuple after checking every name is an answer.

    Raises
    ------
    ValueError
        On an unknown name (the message lists the allowed ones).
    """
    names = tuple(required)
    bad = [n for n in names if n not in ANSWERS]
    if bad:
        raise ValueError(f"unknown answer(s) {', '.join(map(repr, bad))} in require; allowed: {', '.join(ANSWERS)}")
    return names


def _deciding(checks: list[Check], name: str) -> list[Check]:
    own = [c for c in checks if c.answer == name]
    shared = [c for c in checks if c.name in _ALSO.get(name, ())]
    return own + shared


def decide(checks: list[Check], name: str) -> dict[str, Any]:
    """The answer ``name`` from its deciding checks.

    Parameters
    ----------
    checks : list of Check
        All checks of a certificate.
    name : str
        One of :data:`ANSWERS`.

    Returns
    -------
    dict
        ``answer`` (yes/no/undecided/n/a), ``checks`` (deciding check names) and ``detail``.
    """
    deciding = [c for c in _deciding(checks, name) if c.applicable]
    names = [c.name for c in _deciding(checks, name)]
    if not deciding:
        return {"answer": NA, "checks": names, "detail": "no deciding check applies"}
    failed = [c for c in deciding if c.status == FAIL and c.decided]
    undecided = [c for c in deciding if not c.decided]
    if failed:
        return {"answer": NO, "checks": names, "detail": "fails: " + "; ".join(c.name for c in failed)}
    if undecided:
        return {"answer": UNDECIDED, "checks": names,
                "detail": "within the identification uncertainty: " + "; ".join(c.name for c in undecided)}
    assert all(c.status == PASS for c in deciding)
    return {"answer": YES, "checks": names, "detail": "every applicable deciding check passed"}
