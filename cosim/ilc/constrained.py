"""Constrained ILC: bounds the learned input must respect, the constrained norm-optimal law and projection.

:class:`InputBounds` holds the bounds of a campaign: the actuator's range ``lower <= u(t) <= upper``, the
per-sample rate ``|u(t+1) - u(t)| <= rate`` and bounds on the predicted output ``y_min <= y(t) <= y_max``.

:class:`ConstrainedNormOptimalIlc` is norm-optimal ILC with the bounds as constraints: trial ``k``'s update
solves the quadratic program ::

    u_{k+1} = argmin  q ||e_k - H (u - u_k)||^2 + r ||u - u_k||^2 + s ||u||^2
              subject to the bounds on u (box, rate) and on the predicted output y_k + H (u - u_k)

i.e. ``1/2 u^T (q H^T H + (r + s) I) u + g^T u`` with ``g = -(q H^T (e_k + H u_k) + r u_k)``, by
:class:`~smcilc.cosim.ilc.qp.BoundedQp` (ADMM with an exact active-set refinement; dense up to
:data:`~smcilc.cosim.ilc.qp.DENSE_MAX_N`, matrix-free with O(N) memory above), warm-started from the
previous trial.  Since ``u_k`` is feasible, ``J_{k+1} = q ||e_{k+1}||^2 + s ||u_{k+1}||^2 <= J_k`` on the
model (the property the certificate checks on the co-simulated trials), and ``e_k`` converges to the best
error the bounds allow.

:class:`ProjectedLaw` wraps an unconstrained law (P-type, Q-filtered, ...): ``u_{k+1}`` is its update
projected onto the box and rate bounds (the nearest input in the 2-norm).  A **heuristic**: nothing about
the projected iteration is proved here, and the certificate does not claim it converges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator, ToeplitzOperator, as_lifted_operator
from smcilc.cosim.ilc.qp import BoundedQp, QpBounds, QpSolution

__all__ = ["ACTIVE_RTOL", "ConstrainedNormOptimalIlc", "InputBounds", "ProjectedLaw", "bound_metrics"]

ACTIVE_RTOL = 1e-7
"""A row counts as active when its value is within this fraction of the bounds' scale of the bound."""


@dataclass(frozen=True)
class InputBounds:
    """The bounds of a constrained campaign (None: that side or kind of bound is absent).

    Attributes
    ----------
    lower, upper : float or None
        ``lower <= u(t) <= upper`` for every sample.
    rate : float or None
        ``|u(t+1) - u(t)| <= rate`` within a trial (``rate > 0``).
    y_lower, y_upper : float or None
        Bounds on the predicted output (constrained norm-optimal law only).
    """

    lower: float | None = None
    upper: float | None = None
    rate: float | None = None
    y_lower: float | None = None
    y_upper: float | None = None

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "rate", "y_lower", "y_upper"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise ValueError(f"bound {name} must be finite or None, got {v}")
        if self.lower is not None and self.upper is not None and self.lower > self.upper:
            raise ValueError(f"lower bound {self.lower} > upper bound {self.upper}")
        if self.y_lower is not None and self.y_upper is not None and self.y_lower > self.y_upper:
            raise ValueError(f"output lower bound {self.y_lower} > upper bound {self.y_upper}")
        if self.rate is not None and not self.rate > 0:
            raise ValueError(f"rate bound must be > 0, got {self.rate}")

    @property
    def has_box(self) -> bool:
        return self.lower is not None or self.upper is not None

    @property
    def has_output(self) -> bool:
        return self.y_lower is not None or self.y_upper is not None

    @property
    def empty(self) -> bool:
        """True when no bound is given."""
        return not (self.has_box or self.rate is not None or self.has_output)

    def box(self, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Per-sample ``(lower, upper)`` arrays (``-inf``/``inf`` where free), or ``(None, None)`` without box."""
        if not self.has_box:
            return None, None
        lo = np.full(n, -np.inf if self.lower is None else float(self.lower))
        hi = np.full(n, np.inf if self.upper is None else float(self.upper))
        return lo, hi

    def scale(self) -> float:
        """The bounds' magnitude (tolerances are relative to it)."""
        values = [abs(v) for v in (self.lower, self.upper, self.rate) if v is not None]
        return max(values, default=1.0) or 1.0

    def to_dict(self) -> dict:
        return {"u_min": self.lower, "u_max": self.upper, "du_max": self.rate, "y_min": self.y_lower,
                "y_max": self.y_upper}


def bound_metrics(u: np.ndarray, bounds: InputBounds) -> tuple[float, int]:
    """``(largest violation, active count)`` of an applied input against the box and rate bounds.

    The violation is in the input's units (0 when feasible); a box row counts as active when ``u(t)`` is within
    :data:`ACTIVE_RTOL` x :meth:`InputBounds.scale` of its bound (or beyond it), a rate row likewise.
    """
    u = np.asarray(u, dtype=float)
    tol = ACTIVE_RTOL * bounds.scale()
    worst, active = 0.0, 0
    if bounds.lower is not None:
        worst = max(worst, float(np.max(bounds.lower - u, initial=0.0)))
        active += int(np.count_nonzero(u <= bounds.lower + tol))
    if bounds.upper is not None:
        worst = max(worst, float(np.max(u - bounds.upper, initial=0.0)))
        active += int(np.count_nonzero(u >= bounds.upper - tol))
    if bounds.rate is not None and u.size > 1:
        du = np.abs(np.diff(u))
        worst = max(worst, float(np.max(du - bounds.rate, initial=0.0)))
        active += int(np.count_nonzero(du >= bounds.rate - tol))
    return worst, active


def _record(sol: QpSolution, seconds: float) -> dict:
    return {"status": sol.status, "iterations": sol.iterations, "objective": sol.objective,
            "violation": sol.violation, "active": sol.active_count, "stationarity": sol.stationarity,
            "seconds": seconds}


class ConstrainedNormOptimalIlc(IlcLaw):
    """Norm-optimal ILC with bounds on the input, its rate and the predicted output (module docstring).

    Parameters
    ----------
    H : LiftedOperator or array_like
        The identified lifted operator.
    q_weight, r_weight : float
        Error and input-change weights (``> 0``).
    s_weight : float, default 0
        Input weight (``>= 0``).
    bounds : InputBounds
        The bounds (not empty).
    y_d : array_like, shape (N,), optional
        The reference: needed for output bounds (``y_k = y_d - e_k``).
    structure : {"auto", "dense", "operator"}
        :class:`~smcilc.cosim.ilc.qp.BoundedQp`'s structure.

    Attributes
    ----------
    u_k : numpy.ndarray
        The input of the next trial (``u_0 = 0``), kept as the campaign keeps it (``u_k + du_k``).
    solves : list of dict
        One record per trial: the QP's ``status``, ``iterations``, ``objective``, ``violation``, ``active``
        count, ``stationarity`` and wall ``seconds``.
    """

    name = "constrained_norm_optimal"
    trial_state = ("u_k", "solves", "_warm_x")

    def __init__(self, H: LiftedOperator | np.ndarray, q_weight: float, r_weight: float, s_weight: float = 0.0, *,
                 bounds: InputBounds, y_d: np.ndarray | None = None, structure: str = "auto") -> None:
        super().__init__()
        h = as_lifted_operator(H)
        for name, value, low in (("q_weight", q_weight, 0.0), ("r_weight", r_weight, 0.0)):
            if not (math.isfinite(float(value)) and float(value) > low):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not (math.isfinite(float(s_weight)) and float(s_weight) >= 0.0):
            raise ValueError(f"s_weight must be a finite number >= 0, got {s_weight}")
        if bounds.empty:
            raise ValueError("constrained norm-optimal ILC needs at least one bound")
        if bounds.has_output and y_d is None:
            raise ValueError("output bounds need the reference y_d")
        self.q_weight, self.r_weight, self.s_weight = float(q_weight), float(r_weight), float(s_weight)
        self.bounds = bounds
        self.n = h.n
        self._H = h
        self._y_d = None if y_d is None else np.asarray(y_d, dtype=float)
        lo, hi = bounds.box(h.n)
        self._qp = BoundedQp(h, self.q_weight, self.r_weight + self.s_weight, lo, hi, rate=bounds.rate,
                             output=bounds.has_output, structure=structure)
        self.u_k = np.zeros(h.n)
        self.solves: list[dict] = []
        self._warm_x: np.ndarray | None = None
        self._warm: QpSolution | None = None

    @property
    def structure(self) -> str:
        """``"dense"`` or ``"operator"`` (:class:`~smcilc.cosim.ilc.qp.BoundedQp`)."""
        return self._qp.structure

    def _qp_terms(self, e: np.ndarray) -> tuple[np.ndarray, QpBounds]:
        """The linear term and the output bounds of trial ``k``'s QP in ``u = u_{k+1}``."""
        hu = self._H.matvec(self.u_k)
        g = -(self.q_weight * self._H.rmatvec(e + hu) + self.r_weight * self.u_k)
        if not self.bounds.has_output:
            return g, QpBounds()
        free = self._y_d - e - hu  # predicted y_{k+1} = free + H u
        lo = None if self.bounds.y_lower is None else self.bounds.y_lower - free
        hi = None if self.bounds.y_upper is None else self.bounds.y_upper - free
        return g, QpBounds(out_lower=lo, out_upper=hi)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        import time

        if e.shape != (self.n,):
            raise ValueError(f"e must have length {self.n}, got {e.shape}")
        g, out = self._qp_terms(e)
        start = time.perf_counter()
        sol = self._qp.solve(g, out, warm=self._warm, x0=self._warm_x if self._warm is None else None,
                             anchor=self.u_k)
        self.solves.append(_record(sol, time.perf_counter() - start))
        if sol.status == "primal_infeasible":  # no input meets the bounds: keep u_k (the record says so)
            return np.zeros(self.n), "linear"
        self._warm, self._warm_x = sol, sol.x
        x = sol.x
        if sol.status != "solved" and self._qp.violation(self.u_k, out) <= 1e-12 * self.bounds.scale():
            # ADMM's point meets the bounds only to its tolerance: step from the feasible u_k toward it as far as
            # the bounds allow (exactly feasible; the cost stays at most J(u_k) by convexity)
            x, theta = self._qp.toward(self.u_k, x, out)
            self.solves[-1].update(violation=self._qp.violation(x, out), step=theta,
                                   objective=self._qp.objective(x, g))
        du = x - self.u_k
        self.u_k = self.u_k + du  # as the campaign adds it
        return du, "linear"

    def feasibility(self, e: np.ndarray) -> str:
        """The status of the QP trial ``k`` would solve for ``e`` (``"primal_infeasible"``: no input fits).

        Box and rate bounds alone always leave a constant input; only output bounds are solved for.
        """
        if not self.bounds.has_output:
            return "solved"
        g, out = self._qp_terms(np.asarray(e, dtype=float))
        return self._qp.solve(g, out).status

    def state(self) -> dict:
        """The base state plus the warm start (the last solution, its active set, multipliers and ADMM's rho), so
        that a resumed campaign solves the next QP from the same start: bit for bit."""
        out = super().state()
        warm = self._warm if self._warm is not None and self._warm._state is not None else None
        out["warm_status"] = "" if warm is None else warm.status
        if warm is not None:
            xs, _, ys, rho = warm._state
            out["warm_x"], out["warm_xs"] = warm.x.copy(), xs.copy()
            out["warm_stationarity"], out["warm_iterations"] = warm.stationarity, warm.iterations
            for name, y in ys:
                out[f"warm_y_{name}"] = y.copy()
                out[f"warm_rho_{name}"] = rho.get(name)
            for name, a in warm.active.items():
                out[f"warm_active_{name}"] = a.astype(float)
        return out

    def restore(self, state: dict) -> None:
        super().restore(state)
        self._warm = None
        if state.get("warm_status"):
            names = [n for n in ("box", "rate", "output") if f"warm_y_{n}" in state]
            ys = [(n, np.asarray(state[f"warm_y_{n}"], dtype=float)) for n in names]
            rho = {n: state[f"warm_rho_{n}"] for n in names if state.get(f"warm_rho_{n}") is not None}
            active = {n: np.asarray(state[f"warm_active_{n}"]).astype(np.int8) for n in ("box", "rate", "output")
                      if f"warm_active_{n}" in state}
            x = np.asarray(state["warm_x"], dtype=float)
            self._warm = QpSolution(x=x, status=state["warm_status"], iterations=int(state["warm_iterations"]),
                                    refinements=0, objective=float("nan"), violation=float("nan"),
                                    stationarity=float(state["warm_stationarity"]), active=active,
                                    _state=(np.asarray(state["warm_xs"], dtype=float), None, ys, rho))

    def qp_problem(self) -> dict:
        """The QP's data as plain values: weights, bounds and structure (for the manifest and the certificate)."""
        return {"q_weight": self.q_weight, "r_weight": self.r_weight, "s_weight": self.s_weight,
                "bounds": self.bounds.to_dict(), "structure": self.structure}

    def _gains(self) -> dict:
        statuses = [s["status"] for s in self.solves]
        return {**self.qp_problem(), "n_samples": self.n, "solver": "ADMM + active-set refinement (cosim.ilc.qp)",
                "solves": list(self.solves), "all_solved": all(s == "solved" for s in statuses)}

    def trial_map(self) -> dict:
        """The norm-optimal map of its interior (no bound active), marked nonlinear: the bounds make the update
        piecewise affine; the certificate checks them separately (``manifest["law"]["bounds"]``, ``solves``)."""
        return {"form": "norm_optimal", "q_weight": self.q_weight, "r_weight": self.r_weight,
                "s_weight": self.s_weight, "nonlinear": True}


class ProjectedLaw(IlcLaw):
    """An unconstrained law whose next input is projected onto the box and rate bounds: a **heuristic**.

    ``u_{k+1} = argmin ||u - (u_k + du_k)||_2`` over the box and rate bounds, ``du_k`` the inner law's update
    (exactly a clip for box bounds alone).  The inner law must not carry an observer.

    Parameters
    ----------
    inner : IlcLaw
        The law whose update is projected.
    bounds : InputBounds
        Box and/or rate bounds (output bounds need a model: use the constrained norm-optimal law).
    n : int
        Trial length.
    """

    trial_state = ("u_k", "projections")

    def __init__(self, inner: IlcLaw, bounds: InputBounds, n: int) -> None:
        super().__init__()
        if inner.observer is not None:
            raise ValueError("projection needs a law without disturbance observer")
        if bounds.has_output:
            raise ValueError("projection takes box and rate bounds only; output bounds need the constrained "
                             "norm-optimal law")
        if not (bounds.has_box or bounds.rate is not None):
            raise ValueError("projection needs a box or rate bound")
        self.inner, self.bounds, self.n = inner, bounds, int(n)
        self.name = inner.name
        self.u_k = np.zeros(self.n)
        self.projections: list[float] = []  # ||projected - unprojected||_inf per trial
        self._qp = None
        if bounds.rate is not None:  # the nearest point: a QP with P = 2 I (H = identity, O(N))
            lo, hi = bounds.box(self.n)
            identity = ToeplitzOperator(np.eye(1, self.n).ravel())
            self._qp = BoundedQp(identity, 1.0, 1.0, lo, hi, rate=bounds.rate)

    def state(self) -> dict:
        """The projection's state and the inner law's, flat (``inner.<name>``: a checkpoint keeps arrays apart)."""
        return {**super().state(), **{f"inner.{k}": v for k, v in self.inner.state().items()}}

    def restore(self, state: dict) -> None:
        super().restore(state)
        self.inner.restore({k[len("inner."):]: v for k, v in state.items() if k.startswith("inner.")})

    def project(self, v: np.ndarray) -> np.ndarray:
        """The nearest input to ``v`` within the bounds."""
        if self._qp is None:
            lo, hi = self.bounds.box(self.n)
            return np.clip(v, lo, hi)
        lo = -np.inf if self.bounds.lower is None else self.bounds.lower
        hi = np.inf if self.bounds.upper is None else self.bounds.upper
        constant = np.full(self.n, min(max(0.0, lo), hi))  # a constant input meets every rate bound
        sol = self._qp.solve(-2.0 * v, x0=np.clip(v, lo, hi), anchor=constant)
        if sol.status != "solved" and self._qp.violation(constant) == 0.0:
            return self._qp.toward(constant, sol.x)[0]
        return sol.x

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        inner = self.inner.update(e)
        target = self.u_k + inner.du
        projected = self.project(target)
        self.projections.append(float(np.max(np.abs(projected - target), initial=0.0)))
        if getattr(self.inner, "u", None) is not None:
            self.inner.u = projected  # a law that keeps u_k continues from the input the plant gets
        du = projected - self.u_k
        self.u_k = self.u_k + du
        return du, inner.phase

    def parameters(self) -> dict:
        params = self.inner.parameters()
        params["projection"] = {"bounds": self.bounds.to_dict(), "heuristic": True,
                                "max_projection": max(self.projections, default=0.0)}
        return params

    def trial_map(self) -> dict:
        return self.inner.trial_map()

    def _gains(self) -> dict:  # parameters() is the inner law's
        return {}
