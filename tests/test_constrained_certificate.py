"""Issue 23: the certificate's checks of constrained norm-optimal ILC, each fed a campaign that must fail it.

The campaigns here are the law run on an exact linear model (lifted, no FMU: the checks read arrays only);
the saturating FMU's campaign is certified in tests/test_constrained.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from smcilc.cosim.ilc.constrained import ConstrainedNormOptimalIlc, InputBounds
from smcilc.optim.constrained_checks import (
    ConstrainedRecord,
    check_best_feasible,
    check_bounds_respected,
    check_monotone_cost,
    check_solver_status,
    constrained_checks,
)

N, TRIALS = 24, 6


def _campaign(bounds: InputBounds, r: float = 1e-4, trials: int = TRIALS):
    t = np.arange(N)
    markov = 0.2 * 0.8**t
    H = np.array([[markov[i - j] if i >= j else 0.0 for j in range(N)] for i in range(N)])
    y_d = 1.3 * np.sin(2 * np.pi * (t + 1) / N)
    law = ConstrainedNormOptimalIlc(H, 1.0, r, bounds=bounds, y_d=y_d)
    u = np.zeros(N)
    us, es = [], []
    for _ in range(trials):
        e = y_d - H @ u
        us.append(u)
        es.append(e)
        u = u + law.update(e).du
    return H, y_d, np.array(es), np.array(us), law.parameters()


@pytest.fixture(scope="module")
def box_campaign():
    return _campaign(InputBounds(lower=-1.0, upper=1.0))


@pytest.fixture(scope="module")
def rate_campaign():
    return _campaign(InputBounds(lower=-1.0, upper=1.0, rate=0.15, y_upper=0.9))


@pytest.mark.parametrize("which", ["box_campaign", "rate_campaign"])
def test_a_constrained_campaign_passes_every_check(request, which):
    H, y_d, e, u, law = request.getfixturevalue(which)
    checks = constrained_checks(H, y_d, e, u, law)
    assert [c.status for c in checks] == ["pass"] * 4, [c.detail for c in checks]
    best = checks[3].values
    assert best["best_feasible_rms"] > 0.1 and best["final_rms"] == pytest.approx(best["best_feasible_rms"], rel=1e-4)


def test_a_violated_bound_fails(box_campaign):
    H, y_d, e, u, law = box_campaign
    bad = u.copy()
    bad[3, 7] = 1.0 + 1e-6
    check = check_bounds_respected(H, y_d, e, bad, ConstrainedRecord.from_law(law))
    assert check.status == "fail" and check.values["worst_trial"] == 3
    rate_law = {**law, "bounds": {**law["bounds"], "du_max": 0.05}}  # the same inputs under a tighter rate
    assert check_bounds_respected(H, y_d, e, u, ConstrainedRecord.from_law(rate_law)).status == "fail"


def test_a_predicted_output_beyond_its_bound_fails(rate_campaign):
    H, y_d, e, u, law = rate_campaign
    tight = {**law, "bounds": {**law["bounds"], "y_max": 0.5}}
    assert check_bounds_respected(H, y_d, e, u, ConstrainedRecord.from_law(tight)).status == "fail"


def test_a_non_monotone_cost_fails(box_campaign):
    H, y_d, e, u, law = box_campaign
    bad = e.copy()
    bad[3] = 1.5 * e[1]
    check = check_monotone_cost(bad, u, ConstrainedRecord.from_law(law))
    assert check.status == "fail" and check.values["worst_trial"] == 2


def test_a_solver_failure_marked_as_success_fails(box_campaign):
    H, y_d, e, u, law = box_campaign
    rec = ConstrainedRecord.from_law(law)
    assert rec.statuses == ("solved",) * TRIALS
    bad = u.copy()
    bad[2] = 0.97 * u[2]  # feasible, not the optimum of trial 1's QP, recorded as solved
    check = check_solver_status(H, y_d, e, bad, rec)
    assert check.status == "fail" and check.values["worst_trial"] in (1, 2)
    solves = [{**s, "status": "max_iterations"} if k == 2 else s for k, s in enumerate(law["solves"])]
    failed = {**law, "solves": solves}
    check = check_solver_status(H, y_d, e, u, ConstrainedRecord.from_law(failed))
    assert check.status == "fail" and check.values["not_solved"] == [2]


def test_a_campaign_that_stops_short_of_the_best_feasible_error_fails():
    H, y_d, e, u, law = _campaign(InputBounds(lower=-1.0, upper=1.0), r=30.0, trials=3)  # slow learning
    check = check_best_feasible(H, y_d, e, u, ConstrainedRecord.from_law(law))
    assert check.status == "fail" and check.values["excess_over_span"] > 1e-3
