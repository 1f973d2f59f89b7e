"""Tests of optim: every quantity compared with one computed independently here."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lifted_campaign import data_kwargs, gantry_H, gantry_reference, simulate, toeplitz_lower

import smcilc.cosim.ilc.gains as cosim_gains
from smcilc.cosim.io import from_json_data
from smcilc.cosim.scenario import VERIFY_ANSWERS, VERIFY_DEFAULT_REQUIRE
from smcilc.optim import ANSWERS, DEFAULT_REQUIRED, Certificate, VerificationData, recheck, verify
from smcilc.optim.check import Check
from smcilc.optim.curves import j_grid, power_norms
from smcilc.optim.gain_checks import WELL_POSED_MAX_COS2, closed_form_gains, two_gain_conditioning
from smcilc.optim.growth import dense_growth
from smcilc.optim.powers import MatrixPowers, log_triangular_power_bound
from smcilc.optim.problem import PredictedRmsProblem, law_coefficient
from smcilc.optim.theorem_checks import delta_v_interval, markov_symbol, norm_interval, theorem1_interval


def random_problem(seed: int, n: int, off_scale: float = 0.5, h0: float | None = None):
    rng = np.random.default_rng(seed)
    mk = off_scale * rng.normal(size=n)
    mk[0] = h0 if h0 is not None else rng.choice([-1, 1]) * rng.uniform(0.5, 2.0)
    return toeplitz_lower(mk), rng.normal(size=n), rng.uniform(0.05, 1.95, size=n), float(rng.uniform(0.1, 0.9))


def shape_by_hand(e: np.ndarray, law: str, alpha: float, rho: float | None = None) -> np.ndarray:
    out = np.empty_like(e)
    for i, ei in enumerate(e):
        if law == "p" or (rho is not None and abs(ei) < rho):
            out[i] = ei
        elif law == "armstrong":
            out[i] = abs(ei) ** alpha * np.sign(ei)
        else:
            out[i] = math.tanh(abs(ei) ** (1 - alpha)) * abs(ei) ** alpha * np.sign(ei)
    return out


def lstsq_optimum(H, e0, th, s):
    """Minimiser of ||e0 - H (gamma s + l th) + th||^2 by numpy least squares."""
    A = np.column_stack([-H @ s, -H @ th])
    x, *_ = np.linalg.lstsq(A, -(e0 + th), rcond=None)
    r = A @ x + e0 + th
    return x[0], x[1], float(r @ r) / e0.size


# ---------------------------------------------------------------- Theorem 3
@pytest.mark.parametrize("law", ["smc", "armstrong", "p"])
@pytest.mark.parametrize("seed,n", [(0, 5), (1, 11), (3, 30)])
def test_ipopt_and_closed_form_equal_lstsq(law, seed, n):
    H, e0, K, alpha = random_problem(seed, n)
    s = shape_by_hand(e0, law, alpha)
    g, l_opt, J = lstsq_optimum(H, e0, K * e0, s)
    prob = PredictedRmsProblem(H, e0, law=law, alpha=alpha, K=K, z0=0.0)
    sol = prob.solve()
    assert sol.success and not sol.one_gain
    np.testing.assert_allclose([sol.gamma, sol.l], [g, l_opt], rtol=1e-6)
    np.testing.assert_allclose(sol.J, J, rtol=1e-9)
    cf = closed_form_gains(H, e0, K * e0, law_coefficient(e0, law, alpha))
    np.testing.assert_allclose([cf.gamma, cf.l_law, -cf.l_paper], [g, l_opt, l_opt], rtol=1e-8)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 12))
def test_property_ipopt_equals_lstsq(seed, n):
    H, e0, K, alpha = random_problem(seed, n)
    g, l_opt, J = lstsq_optimum(H, e0, K * e0, shape_by_hand(e0, "smc", alpha))
    sol = PredictedRmsProblem(H, e0, alpha=alpha, K=K, z0=0.0).solve()
    np.testing.assert_allclose(sol.J, J, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose([sol.gamma, sol.l], [g, l_opt], rtol=1e-12 * np.linalg.cond(sol.hessian) + 1e-6)


def test_boundary_layer_one_gain_and_no_observer():
    H, e0, K, alpha = random_problem(20, 12)
    rho = float(np.median(np.abs(e0)))
    prob = PredictedRmsProblem(H, e0, alpha=alpha, rho=rho, mode="boundary_layer", K=K, z0=0.0)
    assert 0 < prob.sliding.sum() < e0.size
    g, l_opt, _ = lstsq_optimum(H, e0, K * e0, shape_by_hand(e0, "smc", alpha, rho))
    np.testing.assert_allclose([prob.solve().gamma, prob.solve().l], [g, l_opt], rtol=1e-6)
    m = H @ shape_by_hand(e0, "smc", alpha)
    for prob in (PredictedRmsProblem(H, e0, alpha=alpha), PredictedRmsProblem(H, e0, alpha=alpha, K=K, z0=K * e0)):
        assert prob.one_gain
        np.testing.assert_allclose(prob.solve().gamma, m @ e0 / (m @ m), rtol=1e-8)


def test_invalid_inputs_raise():
    H, e0, K, alpha = random_problem(31, 5)
    with pytest.raises(ValueError, match="alpha"):
        PredictedRmsProblem(H, e0, alpha=1.5)
    with pytest.raises(ValueError, match="rho"):
        PredictedRmsProblem(H, e0, alpha=alpha, mode="boundary_layer")
    with pytest.raises(ValueError, match="both observer"):
        PredictedRmsProblem(H, e0, alpha=alpha, K=K)
    with pytest.raises(ValueError, match="e\\[0\\] must equal e0"):
        VerificationData(H=H, e0=e0, law="p", gamma=1.0, e=np.vstack([e0 + 1, e0]))
    with pytest.raises(ValueError, match="needs an observer"):
        VerificationData(H=H, e0=e0, law="p", gamma=1.0, l=2.0)


def test_well_posed_rule_is_the_campaigns():
    assert WELL_POSED_MAX_COS2 == cosim_gains.WELL_POSED_MAX_COS2
    rng = np.random.default_rng(5)
    for eps in (0.0, 1e-4, 0.01, 0.0316, 0.0317, 0.1, 1.0):  # cos^2 = 0.999 near eps = 0.0316
        m = rng.normal(size=9)
        b = m + eps * np.linalg.norm(m) * rng.normal(size=9)
        ours, theirs = two_gain_conditioning(m, b), cosim_gains.two_gain_conditioning(m, b)
        np.testing.assert_allclose(ours, theirs, rtol=1e-12)
        assert (ours[1] <= WELL_POSED_MAX_COS2) == (theirs[1] <= cosim_gains.WELL_POSED_MAX_COS2)
    assert VERIFY_ANSWERS == ANSWERS and VERIFY_DEFAULT_REQUIRE == DEFAULT_REQUIRED


# ---------------------------------------------------------------- Theorem 1, powers, transient growth
@pytest.mark.parametrize("h0", [0.5, 2.0, -0.8])
def test_theorem1_interval_by_hand(h0):
    H = random_problem(40, 9, h0=h0)[0]
    iv = theorem1_interval(H)
    np.testing.assert_allclose(iv.to_list(), [0.0, 2.0 / h0] if h0 > 0 else [2.0 / h0, 0.0], rtol=1e-15)
    assert iv.excluded == (1.0 / h0,) and not iv.contains(1.0 / h0)


def test_powers_equal_brute_force_and_obey_the_triangular_bound():
    H = gantry_H()
    A = np.eye(11) - 727.0 * H
    pw = MatrixPowers(A)
    brute = [np.linalg.norm(np.linalg.matrix_power(A, k), 2) for k in range(1, 70)]
    np.testing.assert_allclose([math.exp(pw.log_norm(k)) for k in range(1, 70)], brute, rtol=1e-9)
    rho = float(np.max(np.abs(np.diag(A))))
    nl = float(np.linalg.norm(np.tril(A, -1), 2))
    for k in (1, 5, 11, 40):
        assert math.log(brute[k - 1]) <= log_triangular_power_bound(k, rho, nl, 11) + 1e-12
        assert brute[k - 1] >= rho**k * (1 - 1e-12)
    growth = dense_growth(A, powers=pw)
    assert growth.exact and growth.trial == int(np.argmax(brute)) + 1
    np.testing.assert_allclose(growth.factor, max(brute), rtol=1e-9)
    np.testing.assert_allclose(power_norms(H, 727.0, 30).series["norm"], brute[:30], rtol=1e-9)


def test_transient_growth_beyond_a_power_of_two():
    # slowly decaying Jordan-like dynamics: the peak lies far beyond k = 64, between two powers of two
    H = toeplitz_lower([0.01] + [-0.02] * 19)
    A = np.eye(20) - 1.0 * H
    growth = dense_growth(A, powers=MatrixPowers(A))
    assert growth.exact and growth.trial > 64 and growth.trial & (growth.trial - 1) != 0
    brute = np.array([np.linalg.norm(np.linalg.matrix_power(A, k), 2) for k in range(1, growth.contracting_power + 1)])
    assert brute[-1] < 1.0 and growth.trial == int(np.argmax(brute)) + 1
    np.testing.assert_allclose(growth.factor, brute.max(), rtol=1e-9)


def test_norm_interval_and_symbol():
    H = toeplitz_lower([1.0, 0.05, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    iv = norm_interval(H)
    np.testing.assert_allclose(np.linalg.norm(np.eye(8) - iv.hi * H, 2), 1.0, rtol=1e-9)
    w, G = markov_symbol(H[:, 0], 64)
    by_hand = np.array([sum(H[k, 0] * np.exp(-1j * k * x) for k in range(8)) for x in w])
    np.testing.assert_allclose(G, by_hand, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("seed,l_fixed", [(50, 0.0), (51, 0.7), (52, -1.3)])
def test_delta_v_roots_equal_numpy_roots(seed, l_fixed):
    H, e0, K, alpha = random_problem(seed, 10)
    prob = PredictedRmsProblem(H, e0, alpha=alpha, K=K, z0=0.0)
    th, m = K * e0, H @ shape_by_hand(e0, "smc", alpha)
    r = e0 + th - l_fixed * (H @ th)
    poly = [m @ m, -2.0 * (m @ r), r @ r - e0 @ e0]
    iv, coeffs = delta_v_interval(prob, l_fixed)
    np.testing.assert_allclose(coeffs, poly, rtol=1e-10, atol=1e-12)
    roots = np.sort(np.roots(poly))
    if np.iscomplexobj(roots):
        assert iv.empty
    else:
        np.testing.assert_allclose(iv.to_list(), roots, rtol=1e-9)


# ---------------------------------------------------------------- certificate
def gantry_nominal_data(**extra) -> VerificationData:
    H = gantry_H()
    sim = simulate(H, gantry_reference(), trials=100)  # 1e-3 of the initial RMS at trial 86
    return VerificationData(**data_kwargs(sim, H, **extra))


def test_gantry_nominal_answers_converges_not_monotone():
    cert = verify(gantry_nominal_data())
    ans = {k: v["answer"] for k, v in cert.answers.items() if k != "transient_growth"}
    assert ans == {"optimal": "yes", "converges": "yes", "monotone": "no", "learns": "yes", "well_posed": "yes",
                   "cosim_consistent": "yes", "paper_conditions": "no"}
    assert cert.passed
    A = np.eye(11) - cert.inputs["gamma"] * gantry_H()
    brute = [np.linalg.norm(np.linalg.matrix_power(A, k), 2) for k in range(1, 200)]
    growth = cert.answers["transient_growth"]
    np.testing.assert_allclose(growth["factor"], max(brute), rtol=1e-9)
    assert growth["trial"] == int(np.argmax(brute)) + 1
    # no fake observer: neither observer inputs nor observer verdicts
    assert "K" not in cert.inputs["arrays"] and "z0" not in cert.inputs["arrays"]
    assert cert.check("observer gains |1 - k_i| < 1").status == "not_applicable"
    gamma = cert.inputs["gamma"]
    np.testing.assert_allclose(cert.margins["converges_max_relative_error_of_CBu"],
                               min(1.0, 2.0 / (gamma * gantry_H()[0, 0]) - 1.0), rtol=1e-12)


def test_required_answers_decide_passed_and_not_applicable_is_not_yes():
    data = gantry_nominal_data()
    assert not verify(data, require=["monotone"]).passed
    no_cosim = VerificationData(**{**data.scalars(), **{k: v for k, v in data.arrays().items() if k not in ("e", "u")}})
    cert = verify(no_cosim)
    assert cert.answers["cosim_consistent"]["answer"] == "n/a" and not cert.passed
    assert verify(no_cosim, require=["optimal", "converges"]).passed
    with pytest.raises(ValueError, match="unknown answer"):
        verify(data, require=["fast"])


def test_certificate_json_round_trip_and_recheck(tmp_path):
    data = gantry_nominal_data()
    cert = verify(data)
    text = cert.to_json()
    assert "NaN" not in text and "Infinity" not in text
    assert Certificate.from_json(text) == cert
    cert.save(tmp_path, data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz", "certificate.json"]
    assert recheck(tmp_path / "certificate.json").ok
    c = Check("x", "(0)", None, "pass", {"a": math.inf, "b": [math.nan, 1.0]}, 0.0, "d")
    c2 = Check.from_dict(json.loads(json.dumps(c.to_dict(), allow_nan=False)))
    assert c2 == c and from_json_data(c2.values)["a"] == math.inf
    with pytest.raises(ValueError, match="status"):
        Check("x", "(0)", None, "passed", {}, 0.0, "d")


def test_j_grid_matches_objective():
    H, e0, K, alpha = random_problem(90, 8)
    prob = PredictedRmsProblem(H, e0, alpha=alpha, K=K, z0=0.0)
    grid = j_grid(prob, [-1.0, 0.3, 2.0], [0.5, -0.25])
    for i, lv in enumerate(grid.l):
        for j, gv in enumerate(grid.gamma):
            np.testing.assert_allclose(grid.J[i, j], prob.objective(gv, lv), rtol=1e-10)
