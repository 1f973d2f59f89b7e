"""Tests of optim: answers computed independently of the CasADi problem."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from optim import gain_checks
from optim.certificate import Certificate, verify
from optim.check import Check, from_jsonable
from optim.curves import delta_v_curve, j_grid, spectral_curves
from optim.gain_checks import closed_form_gains
from optim.observer_checks import check_lemma1, lemma1_ratios
from optim.problem import PredictedRmsProblem
from optim.theorem_checks import check_theorem1, check_theorem2, delta_v_interval, norm_interval, theorem1_interval


# ---------------------------------------------------------------- helpers
def toeplitz_lower(markov: np.ndarray) -> np.ndarray:
    """Lower-triangular Toeplitz matrix from Markov parameters (hand-made)."""
    n = markov.size
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            H[i, j] = markov[i - j]
    return H


def law_shape(e: np.ndarray, alpha: float, rho: float | None = None) -> np.ndarray:
    """Independent per-sample coefficient of gamma in the law (14)/(15)."""
    out = np.empty_like(e)
    for i, ei in enumerate(e):
        if rho is not None and abs(ei) < rho:
            out[i] = ei
        else:
            out[i] = math.tanh(abs(ei) ** (1 - alpha)) * abs(ei) ** alpha * np.sign(ei)
    return out


def random_problem(seed: int, n: int, off_scale: float = 0.5, h0: float | None = None):
    rng = np.random.default_rng(seed)
    mk = off_scale * rng.normal(size=n)
    mk[0] = h0 if h0 is not None else rng.choice([-1, 1]) * rng.uniform(0.5, 2.0)
    H = toeplitz_lower(mk)
    e0 = rng.normal(size=n)
    K = rng.uniform(0.05, 1.95, size=n)
    alpha = float(rng.uniform(0.1, 0.9))
    return H, e0, K, alpha


def lstsq_optimum(H, e0, K, z0, alpha, rho=None):
    """Minimiser of ||e0 - H(gamma s + l th) + th||^2 by numpy least squares."""
    th = K * e0 - z0
    s = law_shape(e0, alpha, rho)
    A = np.column_stack([-H @ s, -H @ th])
    c = e0 + th
    x, *_ = np.linalg.lstsq(A, -c, rcond=None)
    r = A @ x + c
    return x[0], x[1], float(r @ r) / e0.size


# ---------------------------------------------------------------- Theorem 3
@pytest.mark.parametrize("seed,n", [(0, 5), (1, 11), (2, 11), (3, 30), (4, 60)])
def test_exact_and_nlp_equal_lstsq(seed, n):
    H, e0, K, alpha = random_problem(seed, n)
    g, l_opt, J = lstsq_optimum(H, e0, K, 0.0, alpha)
    sol = PredictedRmsProblem(H, e0, K, 0.0, alpha).solve()
    assert not sol.one_gain
    assert sol.stationarity_linear
    np.testing.assert_allclose([sol.gamma, sol.l, sol.J], [g, l_opt, J], rtol=1e-8)
    assert sol.nlp_success
    np.testing.assert_allclose([sol.nlp_gamma, sol.nlp_l], [g, l_opt], rtol=1e-5)
    np.testing.assert_allclose(sol.nlp_J, J, rtol=1e-8)
    np.testing.assert_allclose(sol.gradient, 0.0, atol=1e-9)
    assert np.all(sol.eigenvalues > 0)


@pytest.mark.parametrize("seed,n", [(10, 7), (11, 11), (12, 25)])
def test_closed_form_gamma_agrees_and_paper_l_has_opposite_sign(seed, n):
    H, e0, K, alpha = random_problem(seed, n)
    g, l_opt, _ = lstsq_optimum(H, e0, K, 0.0, alpha)
    cf = closed_form_gains(H, e0, K * e0, alpha)
    np.testing.assert_allclose(cf.gamma, g, rtol=1e-8)
    np.testing.assert_allclose(cf.l_paper, -l_opt, rtol=1e-8)
    np.testing.assert_allclose(cf.l_law, l_opt, rtol=1e-8)
    # Pi from the vectors equals the Hessian-derived Pi
    sol = PredictedRmsProblem(H, e0, K, 0.0, alpha).solve()
    np.testing.assert_allclose(sol.Pi, cf.Pi, rtol=1e-8)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 15))
def test_property_exact_equals_lstsq(seed, n):
    H, e0, K, alpha = random_problem(seed, n)
    g, l_opt, J = lstsq_optimum(H, e0, K, 0.0, alpha)
    prob = PredictedRmsProblem(H, e0, K, 0.0, alpha)
    sol = prob.solve()
    cond = np.linalg.cond(sol.hessian)
    rtol = 1e-12 * cond + 1e-9
    np.testing.assert_allclose([sol.gamma, sol.l], [g, l_opt], rtol=rtol)
    np.testing.assert_allclose(sol.J, J, rtol=1e-8, atol=1e-14)


def test_boundary_layer_mode_matches_lstsq():
    H, e0, K, alpha = random_problem(20, 12)
    rho = float(np.median(np.abs(e0)))
    prob = PredictedRmsProblem(H, e0, K, 0.0, alpha, rho=rho, mode="boundary_layer")
    assert 0 < prob.sliding.sum() < e0.size
    g, l_opt, J = lstsq_optimum(H, e0, K, 0.0, alpha, rho=rho)
    sol = prob.solve()
    np.testing.assert_allclose([sol.gamma, sol.l, sol.J], [g, l_opt, J], rtol=1e-8)


def test_nominal_one_gain():
    H, e0, K, alpha = random_problem(30, 11)
    prob = PredictedRmsProblem(H, e0, K, K * e0, alpha)
    assert prob.one_gain
    sol = prob.solve()
    m = H @ law_shape(e0, alpha)
    g = float(m @ e0 / (m @ m))  # hand formula: minimiser of ||e0 - gamma m||
    np.testing.assert_allclose(sol.gamma, g, rtol=1e-10)
    np.testing.assert_allclose(sol.nlp_gamma, g, rtol=1e-6)
    assert math.isnan(sol.l)
    cf = closed_form_gains(H, e0, np.zeros_like(e0), alpha)
    assert cf.one_gain and cf.Pi == 0.0
    np.testing.assert_allclose(cf.gamma, g, rtol=1e-10)


def test_invalid_inputs_raise():
    H, e0, K, alpha = random_problem(31, 5)
    with pytest.raises(ValueError, match="lower-triangular"):
        PredictedRmsProblem(H.T, e0, K, 0.0, alpha)
    with pytest.raises(ValueError, match="alpha"):
        PredictedRmsProblem(H, e0, K, 0.0, 1.5)
    with pytest.raises(ValueError, match="rho"):
        PredictedRmsProblem(H, e0, K, 0.0, alpha, mode="boundary_layer")


# ---------------------------------------------------------------- Theorem 1 / (19)
@pytest.mark.parametrize("h0", [0.5, 2.0, -0.8])
def test_theorem1_interval_by_hand(h0):
    H, *_ = random_problem(40, 9, h0=h0)
    iv = theorem1_interval(H)
    lo, hi = (0.0, 2.0 / h0) if h0 > 0 else (2.0 / h0, 0.0)
    np.testing.assert_allclose([iv.lo, iv.hi], [lo, hi], rtol=1e-15, atol=0.0)
    np.testing.assert_allclose(iv.excluded, [1.0 / h0], rtol=1e-15)
    assert not iv.contains(1.0 / h0)  # rho = 0 is excluded by the strict 0 < rho
    c1, c2 = check_theorem1(H, 0.5 / h0)
    assert c1.passed and c2.passed
    np.testing.assert_allclose(c1.values["rho"], 0.5, rtol=1e-12)
    assert not check_theorem1(H, 2.2 / h0)[0].passed


def test_norm_interval_endpoint_and_curves():
    H, *_ = random_problem(41, 8, off_scale=0.1, h0=1.0)
    iv = norm_interval(H)
    assert iv.lo == 0.0 and iv.hi > 0.0
    eye = np.eye(8)
    np.testing.assert_allclose(np.linalg.norm(eye - iv.hi * H, 2), 1.0, rtol=1e-9)
    grid = np.linspace(-0.5, 2.5, 31)
    cv = spectral_curves(H, grid)
    inside = cv.series["norm2"] < 1.0
    np.testing.assert_array_equal(inside, (grid > 0) & (grid < iv.hi))
    np.testing.assert_allclose(cv.series["rho_eigvals"], cv.series["rho"], atol=1e-12)
    # strongly non-normal H: the norm condition holds nowhere, (17) still does
    Hbad = toeplitz_lower(np.array([1.0, 3.0, 0.0, 0.0, 0.0]))
    assert norm_interval(Hbad).empty
    assert not theorem1_interval(Hbad).empty


# ---------------------------------------------------------------- Theorem 2
@pytest.mark.parametrize("seed,l_fixed", [(50, 0.0), (51, 0.7), (52, -1.3)])
def test_delta_v_roots_equal_numpy_roots(seed, l_fixed):
    H, e0, K, alpha = random_problem(seed, 10)
    prob = PredictedRmsProblem(H, e0, K, 0.0, alpha)
    th = K * e0
    m = H @ law_shape(e0, alpha)
    r = e0 + th - l_fixed * (H @ th)
    # ||r - gamma m||^2 - ||e0||^2 expanded by hand
    poly = [m @ m, -2.0 * (m @ r), r @ r - e0 @ e0]
    iv, coeffs = delta_v_interval(prob, l_fixed)
    np.testing.assert_allclose(coeffs, poly, rtol=1e-10, atol=1e-12)
    roots = np.sort(np.roots(poly))
    if np.iscomplexobj(roots):
        assert iv.empty
    else:
        np.testing.assert_allclose([iv.lo, iv.hi], roots, rtol=1e-9)
        mid = 0.5 * (iv.lo + iv.hi)
        curve = delta_v_curve(prob, [iv.lo - 1.0, mid, iv.hi + 1.0], l_fixed)
        assert curve.series["dV0"][1] < 0 < min(curve.series["dV0"][0], curve.series["dV0"][2])


def test_theorem2_reports_disagreement_with_exact_set():
    H, e0, K, alpha = random_problem(53, 10, off_scale=0.2, h0=1.0)
    prob = PredictedRmsProblem(H, e0, K, K * e0, alpha)
    gamma = prob.solve().gamma
    c31, c26 = check_theorem2(prob, gamma, None)
    m = H @ law_shape(e0, alpha)
    np.testing.assert_allclose(c31.values["bound_31"], np.linalg.norm(e0) / np.linalg.norm(m),
                               rtol=1e-12)
    # nominal: the exact set is (0, 2 m'e0 / m'm) by hand
    np.testing.assert_allclose(c26.values["interval"], [0.0, 2 * (m @ e0) / (m @ m)],
                               rtol=1e-9, atol=1e-12)
    # (31) alone admits gamma <= 0, where dV(0) >= 0
    bad = from_jsonable(c31.values["admitted_by_31_alone_but_dV_ge_0"])
    assert bad[0][0] == -math.inf and bad[0][1] == pytest.approx(0.0, abs=1e-12)
    assert c31.passed and c26.passed


# ---------------------------------------------------------------- Lemma 1
def simulate_observer(theta: np.ndarray, K: np.ndarray, theta_hat0: np.ndarray) -> np.ndarray:
    """theta_hat_(k+1) = (I - K) theta_hat_k + K theta_k (proof of Lemma 1)."""
    out = np.empty_like(theta)
    out[0] = theta_hat0
    for k in range(theta.shape[0] - 1):
        out[k + 1] = (1 - K) * out[k] + K * theta[k]
    return out


def test_lemma1_checks_on_simulated_observer():
    rng = np.random.default_rng(60)
    T, n = 80, 6
    K = np.full(n, 0.2)
    theta = 2.0 + np.sin(0.05 * np.arange(T))[:, None] + 0.05 * rng.uniform(-1, 1, (T, n))
    theta_hat = simulate_observer(theta, K, np.zeros(n))
    rec, inter, asym = check_lemma1(theta, theta_hat, K)
    assert rec.passed
    assert rec.values["observer_recursion_residual"] == pytest.approx(0.0, abs=1e-14)
    beta = max(np.linalg.norm(theta[k + 1] - theta[k]) for k in range(T - 1))
    assert rec.values["beta_theta_measured"] == pytest.approx(beta, rel=1e-14)
    r = lemma1_ratios(theta, theta_hat, K)
    assert r.asymptotic.shape == (T,) and math.isnan(r.intermediate[0])
    assert len(asym.values["worst_ratio_per_trial"]) == T
    # kappa = ||theta_hat_0|| = 0 although theta_tilde_0 = theta_0 != 0: the printed
    # bounds fail at the start of the campaign (finding about the paper)
    assert not asym.passed and asym.values["first_violating_trial"] == 0
    assert not inter.passed


# ---------------------------------------------------------------- certificate
def nominal_case():
    H, e0, K, alpha = random_problem(70, 11, off_scale=0.05, h0=1.0)
    z0 = K * e0
    gamma = PredictedRmsProblem(H, e0, K, z0, alpha).solve().gamma
    return H, e0, K, z0, alpha, gamma


def test_nominal_certificate_passes_and_wrong_gain_fails():
    H, e0, K, z0, alpha, gamma = nominal_case()
    cert = verify(H, e0, K, z0, alpha, None, gamma, None, inputs={"scenario": "unit"})
    assert cert.passed, [c.detail for c in cert.failures()]
    wrong = 2.5 / H[0, 0]  # outside the Theorem 1 interval (0, 2/h0)
    bad = verify(H, e0, K, z0, alpha, None, wrong, None, require_optimal=False)
    assert not bad.passed
    names = {c.name for c in bad.failures()}
    assert "spectral radius 0 < rho(I - gamma H) < 1" in names


def test_corrupted_closed_form_fails(monkeypatch):
    H, e0, K, z0, alpha, gamma = nominal_case()
    real = gain_checks.closed_form_gains

    def corrupted(*args, **kwargs):
        cf = real(*args, **kwargs)
        return gain_checks.ClosedFormGains(**{**cf.__dict__, "gamma": cf.gamma * 1.01})

    monkeypatch.setattr(gain_checks, "closed_form_gains", corrupted)
    cert = verify(H, e0, K, z0, alpha, None, gamma, None)
    assert not cert.passed
    assert [c.name for c in cert.failures()] == ["gamma: closed form vs exact stationarity",
                                                 "J: closed form vs exact stationarity"]


def test_disturbed_certificate_flags_paper_l_sign_and_round_trips():
    H, e0, K, alpha = random_problem(80, 9, off_scale=0.05, h0=1.0)
    sol = PredictedRmsProblem(H, e0, K, 0.0, alpha).solve()
    rng = np.random.default_rng(81)
    theta = 0.1 * rng.normal(size=(20, 9))
    theta_hat = simulate_observer(theta, K, K * e0)
    cert = verify(H, e0, K, 0.0, alpha, None, sol.gamma, sol.l, theta=theta,
                  theta_hat=theta_hat, inputs={"scenario": "rt", "hashes": {"fmu": "abc"}})
    sign = next(c for c in cert.checks if c.name == "paper l* vs law-consistent l*")
    assert not sign.passed and "DISAGREEMENT" in sign.detail
    np.testing.assert_allclose(sign.values["ratio"], -1.0, rtol=1e-9)
    assert not cert.passed
    text = cert.to_json()
    json.loads(text)  # strict JSON: no NaN/Infinity literals (allow_nan=False on write)
    assert "NaN" not in text and "Infinity" not in text
    back = Certificate.from_json(text)
    assert back == cert
    assert back.to_json() == text
    assert back.inputs.hashes["fmu"] == "abc" and back.inputs.N == 9
    # non-finite values round-trip as the strings "inf"/"nan"
    c = Check("x", "(0)", {"a": math.inf, "b": [math.nan, 1.0]}, 0.0, True, "d")
    c2 = Check.from_dict(json.loads(json.dumps(c.to_dict(), allow_nan=False)))
    assert c2 == c and c2.values["a"] == "inf"  # stored form; decoded by from_jsonable
    assert from_jsonable(c2.values)["a"] == math.inf


def test_j_grid_matches_objective():
    H, e0, K, alpha = random_problem(90, 8)
    prob = PredictedRmsProblem(H, e0, K, 0.0, alpha)
    grid = j_grid(prob, [-1.0, 0.3, 2.0], [0.5, -0.25])
    for i, lv in enumerate(grid.l):
        for j, gv in enumerate(grid.gamma):
            np.testing.assert_allclose(grid.J[i, j], prob.objective(gv, lv), rtol=1e-10)
