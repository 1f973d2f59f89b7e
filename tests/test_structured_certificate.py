"""Certificates from Markov parameters (smcilc.optim.structured): agree with the dense certificate, stay O(N)."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from json_schemas import check_file

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.cosim.verification import DENSE_CERTIFICATE_MAX_N, verification_data
from smcilc.optim import VerificationData, recheck, verify
from smcilc.optim.powers import norm2
from smcilc.optim.problem import PredictedRmsProblem
from smcilc.optim.structured import StructuredPredictedRmsProblem, ToeplitzLinearOperator, norm_bounds
from smcilc.optim.structured_checks import (
    check_monotone_structured,
    check_theorem1_structured,
    powers_of,
    symbol_norm_interval,
)
from smcilc.optim.theorem_checks import norm_interval
from smcilc.reports.verification_report import render_report


def _lifted(h: np.ndarray) -> np.ndarray:
    n = h.size
    i, j = np.indices((n, n))
    return np.where(i >= j, h[np.clip(i - j, 0, None)], 0.0)


def _random_markov(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.standard_normal(n) * 0.8 ** np.arange(n) + np.r_[1.5, np.zeros(n - 1)]


# -- the operator and the bounds ------------------------------------------------------------------------------
def test_toeplitz_linear_operator_products():
    rng = np.random.default_rng(1)
    h = _random_markov(rng, 700)
    H, D = ToeplitzLinearOperator(h), _lifted(h)
    x, X = rng.standard_normal(700), rng.standard_normal((700, 3))
    scale = np.abs(D).sum(axis=1).max() * 4.0
    for got, want in ((H @ x, D @ x), (H.T @ x, D.T @ x), (H @ X, D @ X), (H.T @ X, D.T @ X)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * scale)
    with pytest.raises(ValueError, match="finite non-empty"):
        ToeplitzLinearOperator([1.0, np.inf])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_norm_bounds_bracket_the_dense_norm(seed):
    rng = np.random.default_rng(seed)
    h = _random_markov(rng, 300)
    D = _lifted(h)
    for gamma in (0.05, 0.4, -0.2):
        b = norm_bounds(ToeplitzLinearOperator(h), gamma)
        exact = norm2(np.eye(300) - gamma * D)
        assert b["lower"] <= exact * (1 + 1e-12) and exact <= b["upper"] * (1 + 1e-12)
        assert b["lower"] >= 0.99 * exact  # the sparse SVD is a tight lower bound


def test_power_bounds_bound_the_dense_powers():
    rng = np.random.default_rng(3)
    h = _random_markov(rng, 80)
    gamma = 0.5
    A = np.eye(80) - gamma * _lifted(h)
    powers = powers_of(ToeplitzLinearOperator(h), gamma)
    P = np.eye(80)
    for k in range(1, 40):
        P = P @ A
        assert powers.log_bound(k) >= math.log(norm2(P)) - 1e-9, k
    np.testing.assert_allclose(powers.power(5)[0] * math.exp(powers.power(5)[1]),
                               np.linalg.matrix_power(A, 5)[:, 0], rtol=0, atol=1e-10)


def test_theorem1_structured_passes_fails_and_detects_inconsistent_powers():
    h = 0.5 ** np.arange(50)
    H = ToeplitzLinearOperator(h)
    ok = check_theorem1_structured(H, 0.5)
    assert ok.status == "pass" and ok.decided and ok.values["rho_diagonal"] == pytest.approx(0.5, rel=1e-15)
    bad = check_theorem1_structured(H, 2.5)  # rho = |1 - 2.5| = 1.5
    assert bad.status == "fail" and not bad.values["relations_broken"]
    # powers of another gain: a contracting bound while the diagonal says rho >= 1 -> the relation breaks
    mixed = check_theorem1_structured(H, 2.5, powers=powers_of(H, 0.5))
    assert mixed.status == "fail" and mixed.values["relations_broken"]
    assert "DISAGREE" in mixed.detail


def test_monotone_structured_against_the_dense_interval():
    h = np.r_[1.0, 0.6 * 0.7 ** np.arange(199)]  # a low-pass plant: monotone for small gamma
    H = ToeplitzLinearOperator(h)
    dense = norm_interval(_lifted(h))
    sym = symbol_norm_interval(H)
    assert not sym.empty and 0.0 < sym.hi <= dense.hi * (1 + 1e-9)  # the symbol's set is inside the exact one
    inside = check_monotone_structured(H, 0.5 * sym.hi)
    assert inside.status == "pass" and inside.decided
    outside = check_monotone_structured(H, 3.0 * dense.hi)
    assert outside.status == "fail" and outside.decided and outside.values["norm2_lower_svds"] >= 1.0


@pytest.mark.parametrize("law, mode, observer", [("smc", "reaching", False), ("smc", "boundary_layer", True),
                                                ("armstrong", "reaching", True), ("p", "reaching", False)])
def test_structured_problem_equals_the_dense_problem(law, mode, observer):
    rng = np.random.default_rng(4)
    n = 60
    h = _random_markov(rng, n)
    e0 = rng.standard_normal(n)
    kw = dict(law=law, alpha=None if law == "p" else 0.6, rho=0.5 if mode == "boundary_layer" else None, mode=mode)
    if observer:
        kw.update(K=np.full(n, 0.3), z0=0.1 * rng.standard_normal(n))
    dense = PredictedRmsProblem(_lifted(h), e0, **kw)
    structured = StructuredPredictedRmsProblem(ToeplitzLinearOperator(h), e0, **kw)
    for g, lv in ((0.0, 0.0), (0.3, -0.2), (1.1, 0.5)):
        a, b = dense.evaluate(g, lv), structured.evaluate(g, lv)
        for key in ("J", "grad", "hess", "e1_hat", "du"):
            np.testing.assert_allclose(b[key], a[key], rtol=1e-10, atol=1e-12, err_msg=key)
    np.testing.assert_allclose(structured.delta_v_coefficients(0.1), dense.delta_v_coefficients(0.1), rtol=1e-10)
    sa, sb = dense.solve(), structured.solve()
    assert sb.success and sb.gamma == pytest.approx(sa.gamma, rel=1e-9)


# -- whole certificates ---------------------------------------------------------------------------------------
CASES = ["gantry_nominal_smc", "gantry_disturbed_smc", "gantry_nominal_p", "gantry_disturbed_armstrong",
         "injection_nominal_smc", "injection_disturbed_smc_boundary"]


@pytest.mark.parametrize("name", CASES)
def test_structured_certificate_agrees_with_the_dense_certificate(name):
    scenario = load_scenario(bundled_scenarios()[name])
    short = scenario.replace(trials=8, horizon=min(scenario.horizon, 60))
    result = run_campaign(short, in_process=True)
    kwargs, _ = verification_data(result, bundled_scenarios()[name])
    assert kwargs["H"].ndim == 2  # N <= DENSE_CERTIFICATE_MAX_N: the dense certificate
    dense = verify(VerificationData(**kwargs))
    structured = verify(VerificationData(**{**kwargs, "H": result.identification.H.markov}))
    for answer in dense.answers:
        if answer != "transient_growth":
            assert structured.answers[answer]["answer"] == dense.answers[answer]["answer"], answer
    statuses = {c.name: c.status for c in dense.checks}
    assert {c.name: c.status for c in structured.checks} == statuses
    g_dense, g_struct = dense.answers["transient_growth"], structured.answers["transient_growth"]
    if math.isnan(g_dense["factor"]):  # not applicable (Armstrong-type law)
        assert math.isnan(g_struct["factor"])
    elif math.isfinite(g_dense["factor"]):
        assert g_struct["upper_bound"] and g_struct["factor"] >= g_dense["factor"] * (1 - 1e-12)
    else:
        assert g_struct["factor"] == math.inf


def test_large_n_certificate_is_o_of_n_and_rechecks(tmp_path):
    """N = 20000 from synthetic data: no N x N matrix (a dense H alone would take 3.2 GB)."""
    n = 20_000
    rng = np.random.default_rng(5)
    h = np.r_[1.0, 0.6 * 0.7 ** np.arange(n - 1)]
    H = ToeplitzLinearOperator(h)
    e0 = np.sin(np.linspace(0.0, 30.0, n))
    u1 = 0.3 * (np.tanh(np.abs(e0) ** 0.5) * np.abs(e0) ** 0.5 * np.sign(e0))
    e1 = e0 - H @ u1 + 1e-3 * rng.standard_normal(n) * 0  # a nominal, noise-free second trial
    data = VerificationData(H=h, e0=e0, law="smc", gamma=0.3, alpha=0.5, e=np.vstack([e0, e1]),
                            u=np.vstack([np.zeros(n), u1]), theta=np.zeros((2, n)), linear_from=None)
    tracemalloc.start()
    try:
        certificate = verify(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    assert certificate.answers["converges"]["answer"] == "yes"
    assert certificate.check("co-simulation: every trial follows the lifted model (8)").status == "pass"
    assert certificate.answers["transient_growth"]["upper_bound"]
    certificate.save(tmp_path, data)
    with np.load(tmp_path / "arrays.npz") as npz:
        assert npz["H"].shape == (n,)
    assert recheck(tmp_path / "certificate.json").ok
    check_file(tmp_path / "certificate.json", "certificate")  # the structured certificate's bounds, as the schema says


def test_verify_uses_markov_parameters_above_the_dense_limit(tmp_path):
    base = load_scenario(bundled_scenarios()["injection_nominal_p"])
    n = DENSE_CERTIFICATE_MAX_N + 100
    scenario = base.replace(trials=3, horizon=n, law=base.law.__class__(**{**base.law.__dict__, "gamma": 0.01}))
    result = run_campaign(scenario, in_process=True)
    kwargs, _ = verification_data(result, bundled_scenarios()["injection_nominal_p"])
    assert kwargs["H"].shape == (n,)
    assert kwargs["identification"]["shifted_impulse_rel_error"] < 1e-12  # the shifted impulse, into delta
    data = VerificationData(**kwargs)
    shifted = VerificationData(**{**kwargs, "identification": {**kwargs["identification"],
                                                                "shifted_impulse_rel_error": 0.25}})
    assert shifted.uncertainty == 0.25 and data.uncertainty < 1e-9
    certificate = verify(data)
    html = render_report(certificate, data)
    assert "for every k (largest bound at trial" in html
    wrong = VerificationData(**{**kwargs, "H": 1.3 * kwargs["H"]})  # an H that does not describe the plant
    assert verify(wrong).check("co-simulation: every trial follows the lifted model (8)").status == "fail"
