"""A law's trial-to-trial map from its ``trial_map`` record and ``H``, computed here (never by cosim's laws).

The record (``manifest["law"]["trial_map"]``, the contract between the laws and the certificate) is one of

``{"form": "filter", "Q": F_Q, "L": F_L}``
    ``u_(k+1) = Q (u_k + L e_k)``, each ``F = {"taps": [c_0, ..., c_(m-1)], "center": j}`` the finite
    convolution ``(F x)(t) = sum_i c_i x(t + j - i)`` with zeros outside ``0..N-1``.  P-type ILC is
    ``Q = {"taps": [1.0], "center": 0}``, ``L = {"taps": [gamma], "center": 0}``.
``{"form": "model_inverse", "learning_rate": beta, "regularisation": eps, "Q": F_Q}``
    ``u_(k+1) = Q (u_k + beta (H'H + eps I)^-1 H' e_k)``.
``{"form": "norm_optimal", "q_weight": q, "r_weight": r, "s_weight": s}``
    ``u_(k+1) = (q H'H + (r + s) I)^-1 (q H'H u_k + r u_k + q H' e_k)``.

plus ``"nonlinear": true`` for a law whose record is only its linear phase (SMC: ``gamma e``).

Every form is affine in the trial data: ``u_(k+1) = U u_k + K e_k`` (:class:`LiftedMap`), so on a
linear time-invariant plant ``y_k = H u_k + omega`` (``r = y_d - omega = e_k + H u_k`` fixed)
``u_(k+1) = M u_k + K r`` with the **trial map** ``M = U - K H``: the law converges iff
``rho(M) < 1``, the input approaches its limit monotonically in l2 iff ``||M||_2 < 1``, and the
limit leaves the error ``e_inf = r - H (I - M)^-1 K r`` (zero when ``U = I``: ``Q = 1`` leaves no floor).
Where ``U = I`` the error itself obeys ``e_(k+1) = (I - H K) e_k``, whose powers have the norms of
``M``'s for a scalar ``L`` (and for the symmetric maps of the model-inverse and norm-optimal laws).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["FORMS", "Filter", "LiftedMap", "TrialMap", "gamma_map", "parse_trial_map"]

FORMS = ("filter", "model_inverse", "norm_optimal")
MAX_TAPS = 100_000
_KEYS = {"filter": {"form", "Q", "L", "nonlinear"},
         "model_inverse": {"form", "learning_rate", "regularisation", "Q", "nonlinear"},
         "norm_optimal": {"form", "q_weight", "r_weight", "s_weight", "nonlinear"}}


@dataclass(frozen=True)
class Filter:
    """``(F x)(t) = sum_i c_i x(t + j - i)`` on ``t = 0..N-1`` with zeros outside (``c = taps``, ``j = center``)."""

    taps: tuple[float, ...]
    center: int

    @property
    def identity(self) -> bool:
        """``F = I``."""
        return self.taps == (1.0,) and self.center == 0

    @property
    def scalar(self) -> float | None:
        """The gain of a one-tap, zero-shift filter (``None`` otherwise)."""
        return self.taps[0] if len(self.taps) == 1 and self.center == 0 else None

    @property
    def causal(self) -> bool:
        """Reads no future sample (``center <= 0``: lower-triangular)."""
        return self.center <= 0

    def apply(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``F x`` for a vector of length N (by convolution)."""
        x = np.asarray(x, dtype=float)
        n, c = x.size, np.asarray(self.taps)
        full = np.convolve(x, c)
        idx = np.arange(n) + self.center
        ok = (idx >= 0) & (idx < full.size)
        out = np.zeros(n)
        out[ok] = full[idx[ok]]
        return out

    def apply_transpose(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``F' x`` (the adjoint: taps reversed, center mirrored)."""
        return Filter(tuple(reversed(self.taps)), len(self.taps) - 1 - self.center).apply(x)

    def matrix(self, n: int) -> NDArray[np.float64]:
        """The ``n x n`` matrix: ``F[t, s] = c_(t + j - s)``."""
        c = np.asarray(self.taps)
        d = np.subtract.outer(np.arange(n), np.arange(n)) + self.center
        ok = (d >= 0) & (d < c.size)
        return np.where(ok, c[np.clip(d, 0, c.size - 1)], 0.0)

    def symbol(self, w: NDArray[np.float64]) -> NDArray[np.complex128]:
        """``F(e^(jw)) = sum_i c_i e^(jw(j - i))``."""
        i = np.arange(len(self.taps))
        return np.exp(1j * np.outer(w, self.center - i)) @ np.asarray(self.taps, dtype=complex)

    def to_dict(self) -> dict[str, Any]:
        """The record's form."""
        return {"taps": list(self.taps), "center": self.center}


IDENTITY = Filter((1.0,), 0)


@dataclass(frozen=True)
class TrialMap:
    """A validated ``trial_map`` record (module docstring)."""

    form: str
    Q: Filter = IDENTITY
    L: Filter | None = None
    learning_rate: float | None = None
    regularisation: float | None = None
    q_weight: float | None = None
    r_weight: float | None = None
    s_weight: float = 0.0
    nonlinear: bool = False

    @property
    def gamma(self) -> float | None:
        """The scalar gain of a P-type record (``Q = I``, one-tap ``L``), else ``None``."""
        return self.L.scalar if self.form == "filter" and self.Q.identity and self.L is not None else None

    @property
    def input_identity(self) -> bool:
        """``U = I``: the update only adds to ``u_k`` (no floor; the error has its own map ``I - H K``)."""
        if self.form == "norm_optimal":
            return self.s_weight == 0.0
        return self.Q.identity

    @property
    def error_map_is_trial_map(self) -> bool:
        """The error's powers have the norms of ``M``'s (``U = I`` with a scalar ``L``, or a symmetric map)."""
        if not self.input_identity:
            return False
        return self.form != "filter" or self.L.scalar is not None

    def describe(self) -> str:
        """The update in one line."""
        if self.form == "filter":
            g = self.gamma
            if g is not None:
                return f"u_(k+1) = u_k + gamma e_k, gamma = {g:.6g}"
            return (f"u_(k+1) = Q (u_k + L e_k), Q {len(self.Q.taps)} taps (center {self.Q.center}), "
                    f"L {len(self.L.taps)} taps (center {self.L.center})")
        if self.form == "model_inverse":
            return (f"u_(k+1) = Q (u_k + beta (H'H + eps I)^-1 H' e_k), beta = {self.learning_rate:.6g}, "
                    f"eps = {self.regularisation:.6g}, Q {len(self.Q.taps)} taps")
        return (f"u_(k+1) minimises q ||e_(k+1)||^2 + r ||u_(k+1) - u_k||^2 + s ||u_(k+1)||^2, "
                f"q = {self.q_weight:.6g}, r = {self.r_weight:.6g}, s = {self.s_weight:.6g}")

    def to_dict(self) -> dict[str, Any]:
        """The record, normalised."""
        out: dict[str, Any] = {"form": self.form}
        if self.form == "filter":
            out.update(Q=self.Q.to_dict(), L=self.L.to_dict())
        elif self.form == "model_inverse":
            out.update(learning_rate=self.learning_rate, regularisation=self.regularisation, Q=self.Q.to_dict())
        else:
            out.update(q_weight=self.q_weight, r_weight=self.r_weight, s_weight=self.s_weight)
        if self.nonlinear:
            out["nonlinear"] = True
        return out


def gamma_map(gamma: float, nonlinear: bool = False) -> TrialMap:
    """The record of P-type ILC (or of a law's linear phase ``gamma e``)."""
    return TrialMap("filter", IDENTITY, Filter((float(gamma),), 0), nonlinear=nonlinear)


def _number(rec: dict, key: str, where: str, low: float | None = None, strict: bool = False) -> float:
    if key not in rec:
        raise ValueError(f"{where}: key '{key}' is missing")
    v = rec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"{where}: key '{key}': expected a finite number, found {v!r}")
    v = float(v)
    if low is not None and (v <= low if strict else v < low):
        raise ValueError(f"{where}: key '{key}': expected a number {'>' if strict else '>='} {low:g}, found {v:g}")
    return v


def _filter(rec: Any, where: str) -> Filter:
    if not isinstance(rec, dict) or set(rec) != {"taps", "center"}:
        raise ValueError(f"{where}: expected {{\"taps\": [...], \"center\": j}}, found {rec!r:.120}")
    taps, center = rec["taps"], rec["center"]
    if (not isinstance(taps, (list, tuple)) or not 1 <= len(taps) <= MAX_TAPS
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(float(c))
                       for c in taps)):
        raise ValueError(f"{where}.taps: expected 1..{MAX_TAPS} finite numbers, found {taps!r:.120}")
    if isinstance(center, bool) or not isinstance(center, int):
        raise ValueError(f"{where}.center: expected an integer, found {center!r}")
    return Filter(tuple(float(c) for c in taps), int(center))


def parse_trial_map(record: Any, where: str = "trial_map") -> TrialMap:
    """Validate a ``trial_map`` record (module docstring).

    Raises
    ------
    ValueError
        Naming the key, what was expected and what was found.
    """
    if not isinstance(record, dict):
        raise ValueError(f"{where}: expected a table, found {record!r:.120}")
    form = record.get("form")
    if form not in FORMS:
        raise ValueError(f"{where}: key 'form': expected one of {', '.join(FORMS)}, found {form!r}")
    unknown = sorted(set(record) - _KEYS[form])
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)} for form {form!r}; "
                         f"allowed: {', '.join(sorted(_KEYS[form]))}")
    nonlinear = record.get("nonlinear", False)
    if not isinstance(nonlinear, bool):
        raise ValueError(f"{where}: key 'nonlinear': expected true or false, found {nonlinear!r}")
    if form == "filter":
        for key in ("Q", "L"):
            if key not in record:
                raise ValueError(f"{where}: key '{key}' is missing")
        return TrialMap("filter", _filter(record["Q"], f"{where}.Q"), _filter(record["L"], f"{where}.L"),
                        nonlinear=nonlinear)
    if form == "model_inverse":
        q = _filter(record["Q"], f"{where}.Q") if "Q" in record else IDENTITY
        return TrialMap("model_inverse", q, learning_rate=_number(record, "learning_rate", where, 0.0, True),
                        regularisation=_number(record, "regularisation", where, 0.0), nonlinear=nonlinear)
    s = _number(record, "s_weight", where, 0.0) if "s_weight" in record else 0.0
    return TrialMap("norm_optimal", q_weight=_number(record, "q_weight", where, 0.0, True),
                    r_weight=_number(record, "r_weight", where, 0.0, True), s_weight=s, nonlinear=nonlinear)


def _solve(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A^-1 B``, or the least-squares solution when ``A`` is singular (the well-posed check then fails)."""
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, B, rcond=None)[0]


@dataclass
class LiftedMap:
    """The dense lifted update ``u_(k+1) = U u_k + K e_k`` of a record on an ``N x N`` ``H``, and ``M = U - K H``.

    Attributes
    ----------
    U, K, M : numpy.ndarray
        As in the module docstring.
    normal_condition : float or None
        Condition number of the matrix the law inverts (model-inverse, norm-optimal), else None.
    """

    tm: TrialMap
    H: NDArray[np.float64]
    U: NDArray[np.float64] = None  # type: ignore[assignment]
    K: NDArray[np.float64] = None  # type: ignore[assignment]
    M: NDArray[np.float64] = None  # type: ignore[assignment]
    normal_condition: float | None = None

    def __post_init__(self) -> None:
        H = np.asarray(self.H, dtype=float)
        n = H.shape[0]
        tm = self.tm
        eye = np.eye(n)
        if tm.form == "norm_optimal":
            q, r, s = tm.q_weight, tm.r_weight, tm.s_weight
            normal = q * (H.T @ H) + (r + s) * eye
            self.normal_condition = float(np.linalg.cond(normal))
            self.U = _solve(normal, q * (H.T @ H) + r * eye)
            self.K = _solve(normal, q * H.T)
        else:
            Qm = eye if tm.Q.identity else tm.Q.matrix(n)
            if tm.form == "filter":
                g = tm.L.scalar
                L = g * eye if g is not None else tm.L.matrix(n)
            else:
                normal = H.T @ H + tm.regularisation * eye
                self.normal_condition = float(np.linalg.cond(normal))
                L = tm.learning_rate * _solve(normal, H.T)
            self.U = Qm
            self.K = Qm @ L
        self.M = self.U - self.K @ H

    def update(self, u: NDArray[np.float64], e: NDArray[np.float64]) -> NDArray[np.float64]:
        """``u_(k+1)`` from ``u_k`` and ``e_k``."""
        return self.U @ u + self.K @ e

    def fixed_point(self, r: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """``(u_inf, e_inf)`` for ``r = e_k + H u_k`` (``None`` when ``I - M`` is singular)."""
        n = self.M.shape[0]
        try:
            u = np.linalg.solve(np.eye(n) - self.M, self.K @ r)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(u)):
            return None
        return u, r - self.H @ u
