"""One check's record.

Every check returns a :class:`Check` (plain data): its name, the paper
equation, the answer it helps decide, a three-valued ``status`` (``"pass"``,
``"fail"`` or ``"not_applicable"``; not applicable is never counted as a pass),
the values used (plain JSON data, :func:`smcilc.cosim.io.to_json_data`), the
tolerance, whether the verdict holds with a margin larger than the
identification uncertainty (``decided``) and a one-sentence detail.

A check either compares two independently obtained quantities or tests a
condition that a plausible design violates; each has a mutation test in
``tests/test_optim_mutations.py`` that makes it fail.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from smcilc.cosim.io import from_json_data, to_json_data

__all__ = ["FAIL", "NOT_APPLICABLE", "PASS", "STATUSES", "Check"]

PASS = "pass"
FAIL = "fail"
NOT_APPLICABLE = "not_applicable"
STATUSES = (PASS, FAIL, NOT_APPLICABLE)

@dataclass
class Check:
    """Result of one verification step.

    Attributes
    ----------
    name : str
        Short identifier (unique within a certificate).
    equation : str
        Paper equation number(s), e.g. ``"(32)"``.
    answer : str or None
        The answer (:data:`smcilc.optim.answers.ANSWERS`) this check helps decide; ``None`` for a
        finding about the paper as printed that decides no answer.
    status : {"pass", "fail", "not_applicable"}
        Outcome; ``not_applicable`` when the check's subject is absent (e.g. no observer).
    values : dict
        JSON-able numbers/lists the check used (converted on construction).
    tolerance : float
        Tolerance applied (its meaning is stated in the detail; 0 for strict inequalities).
    detail : str
        One sentence explaining the outcome.
    decided : bool
        False when the verdict does not hold with a margin larger than the identification
        uncertainty (or the independent computation could not settle it); the answer it
        decides is then ``undecided``.
    """

    name: str
    equation: str
    answer: str | None
    status: str
    values: dict[str, Any]
    tolerance: float
    detail: str
    decided: bool = True

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"check {self.name!r}: status must be one of {STATUSES}, got {self.status!r}")
        self.values = to_json_data(self.values)
        self.tolerance = float(self.tolerance)
        self.decided = bool(self.decided)

    @property
    def applicable(self) -> bool:
        """True unless the status is ``not_applicable``."""
        return self.status != NOT_APPLICABLE

    def to_dict(self) -> dict[str, Any]:
        """Return the check as a JSON-able dict."""
        return {
            "name": self.name,
            "equation": self.equation,
            "answer": self.answer,
            "status": self.status,
            "decided": self.decided,
            "values": self.values,
            "tolerance": to_json_data(self.tolerance),
            "detail": self.detail,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Check:
        """Build a check from :meth:`to_dict` output."""
        return cls(
            name=d["name"],
            equation=d["equation"],
            answer=d["answer"],
            status=d["status"],
            values=from_json_data(d["values"]),
            tolerance=from_json_data(d["tolerance"]),
            detail=d["detail"],
            decided=d["decided"],
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Check):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def not_applicable(name: str, equation: str, answer: str | None, why: str) -> Check:
    """A check whose subject is absent; ``why`` completes "Not applicable: ..."."""
    return Check(name, equation, answer, NOT_APPLICABLE, {}, 0.0, f"Not applicable: {why}")


def status_of(ok: bool) -> str:
    """``"pass"`` if ``ok`` else ``"fail"``."""
    return PASS if ok else FAIL


def rel_diff(x: float, y: float) -> float:
    """``|x - y| / max(|x|, |y|)`` (0 when both are 0)."""
    den = max(abs(x), abs(y))
    return 0.0 if den == 0.0 else abs(x - y) / den
