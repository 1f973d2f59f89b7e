"""Answers a user can act on, decided by the checks: optimal, converges, monotone, ...

==================  ================================================================
answer              decided by
==================  ================================================================
optimal             closed form (32) vs CasADi/ipopt; gains used equal that optimum
converges           Theorem 1 ``rho(I - gamma H) < 1`` (diagonal vs matrix powers);
                    observer gains ``|1 - k_i| < 1``
monotone            ``||I - gamma H||_2 < 1`` (the error norm decreases every trial)
well_posed          design well-posed (``cos^2(a, b) <= 0.999``; one gain: ``a != 0``)
cosim_consistent    predicted ``e1_hat`` vs co-simulated ``e1``; every trial follows the
                    lifted model; Lemma 1's recursion on the estimates; RMS trend vs
                    the convergence verdict
paper_conditions    the paper's conditions as printed: Theorem 1 (17), Theorem 2 (31),
                    bound (19) finite
==================  ================================================================

Each answer is ``yes`` (every applicable deciding check passed), ``no`` (one failed with a
margin larger than the identification uncertainty), ``undecided`` (a deciding check's margin
does not exceed that uncertainty) or ``n/a`` (no deciding check applies).  ``not_applicable``
never counts as a pass: a required answer that is ``n/a`` fails the certificate.
"""

from __future__ import annotations

from typing import Any

from smcilc.optim.check import FAIL, PASS, Check
from smcilc.optim.theorem_checks import MONOTONE, THEOREM1

__all__ = ["ANSWERS", "DEFAULT_REQUIRED", "NA", "NO", "UNDECIDED", "YES", "decide", "validate_required"]

YES, NO, UNDECIDED, NA = "yes", "no", "undecided", "n/a"
ANSWERS = ("optimal", "converges", "monotone", "well_posed", "cosim_consistent", "paper_conditions")
DEFAULT_REQUIRED = ("optimal", "converges", "well_posed", "cosim_consistent")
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
