"""The bounded QP of constrained norm-optimal ILC (cosim/ilc/qp.py) against CasADi's DAQP, solved independently.

Box, rate and output rows on a decaying oscillatory Toeplitz H, dense and matrix-free; infeasible bounds; a warm
start; the projection of the projected laws.
"""

from __future__ import annotations

import numpy as np
import pytest

from smcilc.cosim.ilc.constrained import InputBounds, ProjectedLaw
from smcilc.cosim.ilc.laws import PIlc
from smcilc.cosim.ilc.lifted import ToeplitzOperator
from smcilc.cosim.ilc.qp import BoundedQp, QpBounds
from smcilc.optim.constrained_checks import solve_qp

N = 40


def _problem(n: int = N):
    t = np.arange(n)
    H = ToeplitzOperator(0.1 * 0.9**t * np.cos(0.3 * t))
    e = 3.0 * np.sin(np.linspace(0.0, 6.0, n))
    return H, 1.0, 1e-3, -H.rmatvec(e)


def _reference(H, q, c, g, lo, hi, rate, out_lo, out_hi):
    """The same QP by CasADi DAQP (dense rows)."""
    n = H.n
    Hd = H.toarray()
    rows, lba, uba = [np.eye(n)], [lo], [hi]
    if rate is not None:
        rows.append(np.diff(np.eye(n), axis=0))
        lba.append(np.full(n - 1, -rate))
        uba.append(np.full(n - 1, rate))
    if out_lo is not None:
        rows.append(Hd)
        lba.append(out_lo)
        uba.append(out_hi)
    x, ok, _ = solve_qp(q * Hd.T @ Hd + c * np.eye(n), g, np.vstack(rows), np.concatenate(lba), np.concatenate(uba))
    assert ok
    return x


# output rows are refined on the dense path only (matrix-free, they are met to ADMM's tolerance)
@pytest.mark.parametrize(("structure", "rate", "output"), [
    ("dense", None, False), ("dense", 0.05, False), ("dense", None, True), ("dense", 0.05, True),
    ("operator", None, False), ("operator", 0.05, False)])
def test_bounded_qp_matches_casadi(structure, rate, output):
    H, q, c, g = _problem()
    lo, hi = -np.ones(N), np.ones(N)
    out_lo, out_hi = (np.full(N, -1.5), np.full(N, 1.5)) if output else (None, None)
    qp = BoundedQp(H, q, c, lo, hi, rate=rate, output=output, structure=structure)
    sol = qp.solve(g, QpBounds(out_lower=out_lo, out_upper=out_hi), anchor=np.zeros(N))
    x = _reference(H, q, c, g, lo, hi, rate, out_lo, out_hi)
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, x, rtol=0, atol=1e-8)
    assert sol.violation <= 1e-12 and sol.active_count > 0
    assert sol.objective <= qp.objective(x, g) + 1e-12 * abs(sol.objective)


def test_infeasible_output_bounds_are_detected():
    H, q, c, g = _problem()
    qp = BoundedQp(H, q, c, -np.ones(N) * 0.1, np.ones(N) * 0.1, output=True, structure="dense")
    big = 10.0 * np.ones(N)  # |H u| <= ||H||_inf 0.1 < 10: no input reaches it
    assert qp.solve(g, QpBounds(out_lower=big, out_upper=2 * big)).status == "primal_infeasible"


def test_warm_start_from_the_previous_solution_takes_fewer_iterations():
    H, q, c, g = _problem()
    qp = BoundedQp(H, q, c, -np.ones(N), np.ones(N), rate=0.05, structure="dense")
    cold = qp.solve(g, anchor=np.zeros(N))
    warm = qp.solve(1.01 * g, warm=cold, anchor=cold.x)
    assert warm.status == "solved" and warm.iterations < cold.iterations


def test_projection_is_the_nearest_input_within_box_and_rate():
    bounds = InputBounds(lower=-1.0, upper=1.0, rate=0.2)
    law = ProjectedLaw(PIlc(1.0), bounds, N)
    v = 3.0 * np.sin(np.linspace(0.0, 6.0, N))
    x = law.project(v)
    A = np.vstack([np.eye(N), np.diff(np.eye(N), axis=0)])
    ref, ok, _ = solve_qp(2.0 * np.eye(N), -2.0 * v, A, np.r_[-np.ones(N), np.full(N - 1, -0.2)],
                          np.r_[np.ones(N), np.full(N - 1, 0.2)])
    assert ok
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-8)
    box_only = ProjectedLaw(PIlc(1.0), InputBounds(lower=-1.0, upper=1.0), N)
    np.testing.assert_array_equal(box_only.project(v), np.clip(v, -1.0, 1.0))
