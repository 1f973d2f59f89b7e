"""Tests of the predicted-RMS gain design (paper Theorem 3)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcilc.cosim.ilc.gains import (
    GainDesign,
    alpha_for_gamma,
    armstrong_direction,
    design_gains,
    p_direction,
    paper_closed_form,
    predicted_error,
    sig,
    smc_direction,
)


def _smc_f(e, alpha):
    """SMC direction written out independently: tanh(|e|^(1-a)) |e|^a sgn(e)."""
    return np.array([math.tanh(abs(x) ** (1 - alpha)) * abs(x) ** alpha * np.sign(x) for x in e])


def _problem(seed: int, n: int = 8):
    rng = np.random.default_rng(seed)
    H = np.tril(rng.standard_normal((n, n))) + 3.0 * np.eye(n)
    e0 = rng.standard_normal(n)
    z0 = 0.1 * rng.standard_normal(n)
    theta0 = 0.2 * e0 - z0
    return H, e0, theta0


def test_direction_helpers_by_hand():
    np.testing.assert_allclose(sig([4.0, -9.0, 0.0], 0.5), [2.0, -3.0, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        smc_direction(0.5)(np.array([4.0, -1.0])),
        [math.tanh(2.0) * 2.0, -math.tanh(1.0)],
        rtol=1e-14,
        atol=0,
    )
    np.testing.assert_allclose(armstrong_direction(0.5)(np.array([0.25])), [0.5], rtol=1e-15, atol=0)
    np.testing.assert_allclose(p_direction()(np.array([1.5, -2.0])), [1.5, -2.0], rtol=0, atol=0)
    with pytest.raises(ValueError, match="alpha"):
        smc_direction(1.0)


def test_predicted_error_by_hand():
    H = np.array([[1.0, 0.0], [0.5, 1.0]])
    e0 = np.array([1.0, 2.0])
    theta0 = np.array([0.1, -0.2])
    # e0 - 2 H e0 - 3 H theta0 + theta0
    # H e0 = [1, 2.5]; H theta0 = [0.1, -0.15]
    expected = np.array([1.0 - 2.0 - 0.3 + 0.1, 2.0 - 5.0 + 0.45 - 0.2])
    got = predicted_error(H, e0, p_direction(), theta0, 2.0, 3.0)
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-14)
    # no observer: theta0 = None and l = None count as zero
    got = predicted_error(H, e0, p_direction(), None, 2.0, None)
    np.testing.assert_allclose(got, [-1.0, -3.0], rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_two_gain_design_equals_least_squares(seed):
    H, e0, theta0 = _problem(seed)
    alpha = 0.4
    m = H @ _smc_f(e0, alpha)
    b = H @ theta0
    # e1_hat = (e0 + theta0) - gamma m - l b = 0 in the least-squares sense
    # <=> [-m, -b] [gamma, l]^T ~= -(e0 + theta0)
    x, *_ = np.linalg.lstsq(np.column_stack([-m, -b]), -(e0 + theta0), rcond=None)
    design = design_gains(H, e0, smc_direction(alpha), theta0)
    assert design.method == "two-gain"
    assert design.gamma == pytest.approx(x[0], rel=1e-9, abs=1e-12)
    assert design.l == pytest.approx(x[1], rel=1e-9, abs=1e-12)
    residual = (e0 + theta0) - x[0] * m - x[1] * b
    assert design.predicted_rms == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-9, abs=0)
    assert design.initial_rms == pytest.approx(np.sqrt(np.mean(e0**2)), rel=1e-12, abs=0)


@pytest.mark.parametrize("theta0", [None, "zeros"])
def test_one_gain_formula(theta0):
    H, e0, _ = _problem(11)
    th = None if theta0 is None else np.zeros(e0.size)
    m = H @ _smc_f(e0, 0.6)
    gamma = float(m @ e0) / float(m @ m)
    design = design_gains(H, e0, smc_direction(0.6), th)
    assert design.method == "one-gain"
    assert design.l is None
    assert design.gamma == pytest.approx(gamma, rel=1e-12, abs=0)
    # a minimum: perturbing gamma increases the predicted error
    j = np.sum((e0 - gamma * m) ** 2)
    for d in (-1e-3, 1e-3):
        assert np.sum((e0 - (gamma + d) * m) ** 2) > j
    assert design.to_dict() == {
        "gamma": design.gamma,
        "l": None,
        "predicted_rms": design.predicted_rms,
        "initial_rms": design.initial_rms,
        "method": "one-gain",
    }


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), alpha=st.floats(0.05, 0.95))
def test_paper_closed_form_flips_sign_of_l(seed, alpha):
    H, e0, theta0 = _problem(seed, n=6)
    f = smc_direction(alpha)
    gamma_p, l_p = paper_closed_form(H, e0, f, theta0)
    design = design_gains(H, e0, f, theta0)
    assert gamma_p == pytest.approx(design.gamma, rel=1e-7, abs=1e-9)
    assert l_p == pytest.approx(-design.l, rel=1e-7, abs=1e-9)
    # Algebra: (32) is the stationary point of the proof's Phi = gamma a + l b + c ...
    a = -(H @ _smc_f(e0, alpha))
    b = H @ theta0
    c = e0 + theta0
    phi_paper = gamma_p * a + l_p * b + c
    scale = np.linalg.norm(c) * (np.linalg.norm(a) + np.linalg.norm(b))
    assert abs(a @ phi_paper) <= 1e-8 * scale
    assert abs(b @ phi_paper) <= 1e-8 * scale
    # ... while the law-consistent prediction (34) is stationary at (gamma_p, -l_p).
    e1 = predicted_error(H, e0, f, theta0, gamma_p, -l_p)
    assert abs(a @ e1) <= 1e-8 * scale
    assert abs(b @ e1) <= 1e-8 * scale
    np.testing.assert_allclose(e1, phi_paper, rtol=0, atol=1e-9 * scale)


def test_singular_problems_raise():
    H, e0, _ = _problem(5)
    # P direction with theta0 = K e0, K scalar: m = H e0 and H theta0 are collinear
    with pytest.raises(ValueError, match="singular"):
        design_gains(H, e0, p_direction(), 0.2 * e0)
    with pytest.raises(ValueError, match="singular"):
        paper_closed_form(H, e0, p_direction(), 0.2 * e0)
    # e0 = 0 gives m = 0
    with pytest.raises(ValueError, match="singular"):
        design_gains(H, np.zeros(e0.size), smc_direction(0.5))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="H must be square"):
        design_gains(np.eye(3), np.ones(4), p_direction())


def test_alpha_for_gamma_recovers_known_alpha():
    H, e0, theta0 = _problem(21)
    target = design_gains(H, e0, smc_direction(0.37), theta0).gamma
    roots = alpha_for_gamma(H, e0, target, smc_direction, theta0)
    assert any(abs(r - 0.37) < 1e-8 for r in roots)
    for r in roots:
        g = design_gains(H, e0, smc_direction(r), theta0).gamma
        assert g == pytest.approx(target, rel=1e-8, abs=1e-10)


def test_alpha_for_gamma_unreachable_target_is_empty():
    H, e0, _ = _problem(22)
    grid = np.linspace(0.05, 0.95, 19)
    gammas = [design_gains(H, e0, smc_direction(a)).gamma for a in grid]
    target = max(abs(g) for g in gammas) * 1e6
    assert alpha_for_gamma(H, e0, target, smc_direction, alphas=grid) == []


def test_gain_design_is_frozen():
    design = GainDesign(1.0, None, 0.1, 0.2, "one-gain")
    with pytest.raises(AttributeError):
        design.gamma = 2.0


def test_two_gain_conditioning_matches_the_normalised_gram_matrix():
    from smcilc.cosim.ilc.gains import WELL_POSED_MAX_COS2, two_gain_conditioning

    rng = np.random.default_rng(3)
    m = rng.standard_normal(20)
    for b in (rng.standard_normal(20), 3.0 * m + 1e-3 * rng.standard_normal(20)):
        cols = np.column_stack([m / np.linalg.norm(m), b / np.linalg.norm(b)])
        cond, cos2 = two_gain_conditioning(1e4 * m, b)  # independent of the scale of either direction
        assert cond == pytest.approx(np.linalg.cond(cols.T @ cols), rel=1e-6)
        assert cos2 == pytest.approx((m @ b) ** 2 / ((m @ m) * (b @ b)), rel=1e-12)
    assert two_gain_conditioning(m, 2.0 * m)[1] > WELL_POSED_MAX_COS2
    assert two_gain_conditioning(m, np.zeros(20))[0] == math.inf
