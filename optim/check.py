"""One check's record and the JSON encoding of its values.

Every check returns a :class:`Check` (plain data: name, paper equation,
values used, tolerance, pass flag, one-sentence detail).  Checks that compare
the paper *as printed* with the law it states may fail on correct data; such a
failure is a finding about the paper, and the detail says which definition
differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def to_jsonable(obj: Any) -> Any:
    """Convert numpy data to plain JSON types.

    Arrays become (nested) lists, numpy scalars become ``float``/``int``/``bool``,
    tuples become lists and non-finite floats become the strings ``"inf"``,
    ``"-inf"`` and ``"nan"`` (plain JSON has no non-finite numbers).

    Parameters
    ----------
    obj : Any
        Object to convert.

    Returns
    -------
    Any
        JSON-serialisable equivalent.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"cannot convert {type(obj).__name__} to JSON")


def from_jsonable(obj: Any) -> Any:
    """Inverse of :func:`to_jsonable` for check values.

    The strings ``"inf"``, ``"-inf"`` and ``"nan"`` are read back as floats; all
    other values are returned unchanged (lists stay lists).

    Parameters
    ----------
    obj : Any
        Parsed JSON value.

    Returns
    -------
    Any
        Value with non-finite floats restored.
    """
    if isinstance(obj, dict):
        return {k: from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    if isinstance(obj, str) and obj in _NONFINITE:
        return _NONFINITE[obj]
    return obj


@dataclass
class Check:
    """Result of one verification step.

    Attributes
    ----------
    name : str
        Short identifier.
    equation : str
        Paper equation number(s), e.g. ``"(32)"``.
    values : dict
        JSON-able numbers/lists the check used (converted on construction).
    tolerance : float
        Tolerance applied (relative unless the detail says otherwise; 0 for strict
        inequalities).
    passed : bool
        Outcome.
    detail : str
        One sentence explaining the outcome.
    """

    name: str
    equation: str
    values: dict[str, Any]
    tolerance: float
    passed: bool
    detail: str

    def __post_init__(self) -> None:
        self.values = to_jsonable(self.values)
        self.tolerance = float(self.tolerance)
        self.passed = bool(self.passed)

    def to_dict(self) -> dict[str, Any]:
        """Return the check as a JSON-able dict."""
        return {
            "name": self.name,
            "equation": self.equation,
            "values": self.values,
            "tolerance": to_jsonable(self.tolerance),
            "passed": self.passed,
            "detail": self.detail,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Check:
        """Build a check from :meth:`to_dict` output."""
        return cls(
            name=d["name"],
            equation=d["equation"],
            values=from_jsonable(d["values"]),
            tolerance=from_jsonable(d["tolerance"]),
            passed=d["passed"],
            detail=d["detail"],
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Check):
            return NotImplemented
        return self.to_dict() == other.to_dict()


def _close(x: float, y: float, rtol: float, atol: float = 0.0) -> bool:
    return bool(abs(x - y) <= atol + rtol * max(abs(x), abs(y)))


def _rel(x: float, y: float) -> float:
    den = max(abs(x), abs(y))
    return 0.0 if den == 0.0 else abs(x - y) / den
