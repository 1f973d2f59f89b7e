"""Checks of constrained norm-optimal ILC (issue 23) on a co-simulated campaign, with CasADi's own QP solver.

The law (``smcilc.cosim.ilc.constrained``) solves, per trial ``k``, ::

    u_{k+1} = argmin f_k(u) = q ||e_k - H (u - u_k)||^2 + r ||u - u_k||^2 + s ||u||^2   over the bounds

(box ``u_min <= u <= u_max``, rate ``|u(t+1) - u(t)| <= du_max``, predicted output ``y_min <= y_d - e_k +
H (u - u_k) <= y_max``).  These checks take the campaign's arrays and the law's record and decide:

- **bounds respected** -- every applied input within the box and rate bounds, and every predicted output
  within the output bounds (largest violation; tolerance ``1e-9`` of the bounds' scale);
- **solver status** -- every trial's QP record says solved, and each applied ``u_{k+1}`` is the optimum of its
  QP: re-solved here independently with CasADi's DAQP (a dual active-set method; the law uses ADMM with a primal
  active-set refinement), ``f_k(u_{k+1}) <= f_k(u*) (1 + 1e-6)``; so a failure marked as success fails;
- **monotone cost** -- the property the literature proves for the law on its model: since ``u_k`` is
  feasible, ``J_{k+1} = q ||e_{k+1}||^2 + s ||u_{k+1}||^2 <= J_k`` on the co-simulated trials (allowance
  ``1e-9 J_0 + 2 delta J_k`` for an identification uncertainty ``delta``);
- **best feasible error** -- the campaign's last trial against the best error the bounds allow on the
  identified model, ``J* = min q ||e_0 - H (u - u_0)||^2 + s ||u||^2`` over the bounds (CasADi DAQP):
  reached when ``J_K - J* <= 1e-3 (J_0 - J*)``.  ``J*`` is also the floor ``learns`` compares with: the
  error that remains is reported as its RMS.

Dense QPs up to :data:`QP_CHECK_MAX_N` samples; above, the CasADi checks are not applicable (said so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from smcilc.optim.check import Check, not_applicable, status_of

__all__ = ["QP_CHECK_MAX_N", "ConstrainedRecord", "best_feasible_floor", "check_best_feasible",
           "check_bounds_respected", "check_monotone_cost", "check_solver_status", "constrained_checks", "solve_qp"]

QP_CHECK_MAX_N = 500
"""Largest N whose QPs the certificate re-solves with CasADi (dense Hessian N x N)."""
BOUND_RTOL = 1e-9
OBJECTIVE_RTOL = 1e-6
REACHED_FRACTION = 1e-3
SOLVED = ("solved",)
"""Statuses that count as solved; ``solved_inaccurate`` (ADMM met its tolerances, the refinement did not settle,
then a step from the feasible previous input) counts only when the CasADi re-solve confirms its optimality."""


@dataclass(frozen=True)
class ConstrainedRecord:
    """What the law recorded (``manifest["law"]`` of a constrained norm-optimal campaign).

    Attributes
    ----------
    q, r, s : float
        Weights.
    u_min, u_max, du_max, y_min, y_max : float or None
        Bounds.
    statuses : tuple of str
        The QP status of each trial's update.
    """

    q: float
    r: float
    s: float
    u_min: float | None = None
    u_max: float | None = None
    du_max: float | None = None
    y_min: float | None = None
    y_max: float | None = None
    statuses: tuple[str, ...] = ()

    @classmethod
    def from_law(cls, law: dict) -> ConstrainedRecord:
        b = law["bounds"]
        return cls(q=law["q_weight"], r=law["r_weight"], s=law.get("s_weight", 0.0), u_min=b["u_min"],
                   u_max=b["u_max"], du_max=b["du_max"], y_min=b["y_min"], y_max=b["y_max"],
                   statuses=tuple(s["status"] for s in law.get("solves", ())))

    def scale(self) -> float:
        values = [abs(v) for v in (self.u_min, self.u_max, self.du_max) if v is not None]
        return max(values, default=1.0) or 1.0


def _violations(u: NDArray[np.float64], rec: ConstrainedRecord) -> NDArray[np.float64]:
    """Largest box/rate violation of each row of ``u`` (trials, N)."""
    worst = np.zeros(u.shape[0])
    if rec.u_min is not None:
        worst = np.maximum(worst, np.max(rec.u_min - u, axis=1))
    if rec.u_max is not None:
        worst = np.maximum(worst, np.max(u - rec.u_max, axis=1))
    if rec.du_max is not None and u.shape[1] > 1:
        worst = np.maximum(worst, np.max(np.abs(np.diff(u, axis=1)) - rec.du_max, axis=1))
    return np.maximum(worst, 0.0)


def check_bounds_respected(H: NDArray[np.float64], y_d: NDArray[np.float64] | None, e: NDArray[np.float64],
                           u: NDArray[np.float64], rec: ConstrainedRecord) -> Check:
    """Every applied input within the box and rate bounds; every predicted output within the output bounds."""
    name = "constrained ILC: every applied input within the bounds"
    violation = _violations(u, rec)
    out = np.zeros(u.shape[0])
    if (rec.y_min is not None or rec.y_max is not None) and y_d is not None and u.shape[0] > 1:
        pred = (y_d - e[:-1]) + (np.diff(u, axis=0) @ H.T)  # predicted y_{k+1}
        lo = -np.inf if rec.y_min is None else rec.y_min
        hi = np.inf if rec.y_max is None else rec.y_max
        out[1:] = np.maximum(np.max(np.maximum(lo - pred, pred - hi), axis=1), 0.0)
    tol = BOUND_RTOL * rec.scale()
    y_scale = max([abs(v) for v in (rec.y_min, rec.y_max) if v is not None], default=1.0) or 1.0
    ok = bool(np.all(violation <= tol) and np.all(out <= BOUND_RTOL * y_scale))
    worst = int(np.argmax(violation))
    return Check(name=name, equation="QP constraints", answer="cosim_consistent", status=status_of(ok),
                 values={"max_violation": float(violation.max()), "worst_trial": worst,
                         "max_predicted_output_violation": float(out.max()),
                         "violation_per_trial": violation},
                 tolerance=tol,
                 detail=(f"largest bound violation {violation.max():.3g} (trial {worst}), predicted output "
                         f"{out.max():.3g}: " + ("every input the plant got respects the bounds." if ok else
                                                 "an applied input leaves the bounds.")))


def _bounds_rows(n: int, rec: ConstrainedRecord, free: NDArray[np.float64] | None, H: NDArray[np.float64]):
    rows, lba, uba = [np.eye(n)], [np.full(n, -np.inf if rec.u_min is None else rec.u_min)], \
        [np.full(n, np.inf if rec.u_max is None else rec.u_max)]
    if rec.du_max is not None and n > 1:
        rows.append(np.diff(np.eye(n), axis=0))
        lba.append(np.full(n - 1, -rec.du_max))
        uba.append(np.full(n - 1, rec.du_max))
    if free is not None and (rec.y_min is not None or rec.y_max is not None):
        rows.append(H)
        lba.append(np.full(n, -np.inf) if rec.y_min is None else rec.y_min - free)
        uba.append(np.full(n, np.inf) if rec.y_max is None else rec.y_max - free)
    return np.vstack(rows), np.concatenate(lba), np.concatenate(uba)


def solve_qp(P: NDArray[np.float64], g: NDArray[np.float64], A: NDArray[np.float64], lba: NDArray[np.float64],
             uba: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool, str]:
    """``argmin 1/2 x^T P x + g^T x`` s.t. ``lba <= A x <= uba`` by CasADi's DAQP: ``(x, success, status)``."""
    import casadi as ca

    solver = ca.conic("constrained_check", "daqp", {"h": ca.DM(P).sparsity(), "a": ca.DM(A).sparsity()},
                      {"error_on_fail": False})
    big = 1e20  # a side without a bound
    sol = solver(h=P, g=g, a=A, lba=np.clip(lba, -big, big), uba=np.clip(uba, -big, big))
    stats = solver.stats()
    return np.asarray(sol["x"], dtype=float).ravel(), bool(stats["success"]), str(stats.get("return_status", ""))


def _trial_qp(H, y_d, e_k, u_k, rec: ConstrainedRecord):
    """``(P, g, A, lba, uba, f)`` of trial k's QP, ``f(u)`` its cost ``f_k``."""
    n = u_k.size
    P = 2.0 * (rec.q * H.T @ H + (rec.r + rec.s) * np.eye(n))
    c = e_k + H @ u_k
    g = -2.0 * (rec.q * H.T @ c + rec.r * u_k)
    free = None if y_d is None else y_d - e_k - H @ u_k
    A, lba, uba = _bounds_rows(n, rec, free, H)

    def f(u):
        return float(rec.q * np.sum((c - H @ u) ** 2) + rec.r * np.sum((u - u_k) ** 2) + rec.s * np.sum(u**2))

    return P, g, A, lba, uba, f


def check_solver_status(H: NDArray[np.float64], y_d: NDArray[np.float64] | None, e: NDArray[np.float64],
                        u: NDArray[np.float64], rec: ConstrainedRecord) -> Check:
    """Every trial's QP record says solved, and CasADi confirms each applied input is its QP's optimum."""
    name = "constrained ILC: every trial's QP solved (CasADi DAQP confirms the optimum)"
    n, k = u.shape[1], u.shape[0] - 1
    statuses = list(rec.statuses[:k])
    bad = [i for i, s in enumerate(statuses) if s not in SOLVED and s != "solved_inaccurate"]
    if n > QP_CHECK_MAX_N:
        ok = not bad and len(statuses) >= k
        return Check(name=name, equation="QP", answer="cosim_consistent", status=status_of(ok),
                     values={"statuses": statuses, "not_solved": bad, "rechecked": False}, tolerance=0.0,
                     detail=f"N = {n} > {QP_CHECK_MAX_N}: the records only (not re-solved); "
                            + ("every trial solved." if ok else f"trials {bad} not solved."))
    gaps, casadi_failed = [], []
    for i in range(k):
        P, g, A, lba, uba, f = _trial_qp(H, y_d, e[i], u[i], rec)
        x, success, status = solve_qp(P, g, A, lba, uba)
        if not success:
            casadi_failed.append((i, status))
        best, applied = f(x), f(u[i + 1])
        gaps.append((applied - best) / max(best, 1e-300 + 1e-12 * f(u[i])))
    worst = int(np.argmax(gaps)) if gaps else 0
    gap = float(max(gaps, default=0.0))
    inaccurate = [i for i, s in enumerate(statuses) if s == "solved_inaccurate"]
    ok = not bad and len(statuses) >= k and gap <= OBJECTIVE_RTOL and not casadi_failed
    decided = not casadi_failed
    return Check(name=name, equation="QP", answer="cosim_consistent", status=status_of(ok), decided=decided,
                 values={"statuses": statuses, "not_solved": bad, "solved_inaccurate": inaccurate,
                         "max_relative_cost_gap": gap, "worst_trial": worst, "casadi_failed": casadi_failed,
                         "rechecked": True},
                 tolerance=OBJECTIVE_RTOL,
                 detail=(f"statuses {sorted(set(statuses))}; applied inputs' cost above DAQP's optimum by at most "
                         f"{gap:.2g} relative (trial {worst})"
                         + ("." if ok else f": {'not solved: ' + str(bad) if bad else 'an input is not its optimum'}"
                            + (f"; CasADi failed on {casadi_failed}" if casadi_failed else "") + ".")))


def _costs(e: NDArray[np.float64], u: NDArray[np.float64], rec: ConstrainedRecord) -> NDArray[np.float64]:
    return rec.q * np.sum(e**2, axis=1) + rec.s * np.sum(u**2, axis=1)


def check_monotone_cost(e: NDArray[np.float64], u: NDArray[np.float64], rec: ConstrainedRecord,
                        uncertainty: float = 0.0) -> Check:
    """``J_{k+1} <= J_k`` on the co-simulated trials (module docstring)."""
    name = "constrained ILC: tracking cost J_k = q ||e_k||^2 + s ||u_k||^2 never increases"
    if e.shape[0] < 2:
        return not_applicable(name, "QP", "monotone", "fewer than two trials.")
    J = _costs(e, u, rec)
    allowance = 1e-9 * J[0] + 2.0 * uncertainty * J[:-1]
    rise = np.diff(J) - allowance
    ok = bool(np.all(rise <= 0.0))
    worst = int(np.argmax(rise))
    return Check(name=name, equation="QP", answer="monotone", status=status_of(ok),
                 values={"J": J, "largest_rise_over_allowance": float(rise.max()), "worst_trial": worst},
                 tolerance=float(allowance.max()),
                 detail=(f"J from {J[0]:.4g} to {J[-1]:.4g}; " + ("it never rises beyond the allowance." if ok else
                         f"it rises from trial {worst} to {worst + 1} by {np.diff(J)[worst]:.3g}.")))


def best_feasible(H: NDArray[np.float64], y_d: NDArray[np.float64] | None, e0: NDArray[np.float64],
                  u0: NDArray[np.float64], rec: ConstrainedRecord) -> tuple[float, NDArray[np.float64], bool]:
    """``(J*, u*, success)``: the least cost ``q ||e||^2 + s ||u||^2`` the bounds allow on the model."""
    n = u0.size
    c = e0 + H @ u0
    P = 2.0 * (rec.q * H.T @ H + max(rec.s, 1e-12 * rec.q * float(np.max(np.abs(H))) ** 2) * np.eye(n))
    g = -2.0 * rec.q * H.T @ c
    free = None if y_d is None else y_d - c
    A, lba, uba = _bounds_rows(n, rec, free, H)
    x, success, _ = solve_qp(P, g, A, lba, uba)
    return float(rec.q * np.sum((c - H @ x) ** 2) + rec.s * np.sum(x**2)), x, success


def check_best_feasible(H: NDArray[np.float64], y_d: NDArray[np.float64] | None, e: NDArray[np.float64],
                        u: NDArray[np.float64], rec: ConstrainedRecord) -> Check:
    """The last trial's cost within :data:`REACHED_FRACTION` of the way from ``J_0`` to the best feasible ``J*``."""
    name = "constrained ILC: reaches the best error the bounds allow (CasADi DAQP on the identified model)"
    n = u.shape[1]
    if n > QP_CHECK_MAX_N:
        return not_applicable(name, "QP", "converges", f"N = {n} > {QP_CHECK_MAX_N} (dense QP not re-solved).")
    J = _costs(e, u, rec)
    j_star, x, success = best_feasible(H, y_d, e[0], u[0], rec)
    floor_rms = math.sqrt(max(j_star - rec.s * float(np.sum(x**2)), 0.0) / rec.q / n)
    span = max(J[0] - j_star, 0.0)
    excess = float(J[-1] - j_star)
    ok = success and excess <= REACHED_FRACTION * span + 1e-12 * J[0]
    return Check(name=name, equation="QP", answer="converges", status=status_of(ok), decided=success,
                 values={"J_final": float(J[-1]), "J_best": j_star, "J_initial": float(J[0]),
                         "best_feasible_rms": floor_rms, "final_rms": math.sqrt(np.sum(e[-1] ** 2) / n),
                         "excess_over_span": excess / span if span > 0 else 0.0},
                 tolerance=REACHED_FRACTION,
                 detail=(f"the error that remains inside the bounds: RMS {floor_rms:.4g} (best feasible); the last "
                         f"trial's cost is {excess:.3g} above it"
                         + (" -- reached." if ok else " -- NOT reached" + ("" if success else
                                                                             " (CasADi did not solve)") + ".")))


def constrained_checks(H: NDArray[np.float64], y_d: NDArray[np.float64] | None, e: NDArray[np.float64],
                       u: NDArray[np.float64], law: dict, uncertainty: float = 0.0) -> list[Check]:
    """The four checks of the module docstring for a constrained norm-optimal campaign.

    Parameters
    ----------
    H : numpy.ndarray
        Identified lifted matrix (N, N).
    y_d : numpy.ndarray or None
        Reference (needed for output bounds).
    e, u : numpy.ndarray
        Co-simulated errors and inputs, (trials, N).
    law : dict
        ``manifest["law"]`` of the campaign (:meth:`ConstrainedNormOptimalIlc.parameters`).
    uncertainty : float
        Relative identification uncertainty ``delta``.
    """
    rec = ConstrainedRecord.from_law(law)
    H = np.asarray(H, dtype=float)
    e, u = np.atleast_2d(np.asarray(e, float)), np.atleast_2d(np.asarray(u, float))
    return [check_bounds_respected(H, y_d, e, u, rec), check_solver_status(H, y_d, e, u, rec),
            check_monotone_cost(e, u, rec, uncertainty), check_best_feasible(H, y_d, e, u, rec)]


def best_feasible_floor(checks: list[Check], floor: dict | None, outcome: dict | None) -> dict | None:
    """The error floor ``learns`` uses for a constrained campaign: the best feasible error's RMS (when computed)."""
    best = next((c for c in checks if c.name.startswith("constrained ILC: reaches")), None)
    if best is None or best.status == "not_applicable" or not best.values.get("best_feasible_rms"):
        return floor
    rms = max(float(best.values["best_feasible_rms"]), float((floor or {}).get("rms") or 0.0))
    r0 = float(outcome["initial_rms"]) if outcome else math.nan
    return {"rms": rms, "over_initial": rms / r0 if r0 > 0 else math.nan,
            "how": "the best error the bounds allow on the identified model (CasADi DAQP): the reference is "
                   "unreachable inside them" if rms > 0 else "the bounds allow zero error"}
