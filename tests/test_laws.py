"""Tests of the ILC laws and the disturbance observer (hand-computed, N = 3)."""

import json
import math

import numpy as np
import pytest

from smcilc.cosim.ilc.laws import ArmstrongIlc, NormOptimalIlc, PIlc, SmcIlc
from smcilc.cosim.ilc.observer import DisturbanceObserver

H3 = np.array([[1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.25, 0.5, 1.0]])
TOL = {"rtol": 1e-12, "atol": 1e-12}


def test_p_ilc_first_update():
    update = PIlc(2.0).update(np.array([1.0, -2.0, 0.5]))
    np.testing.assert_allclose(update.du, [2.0, -4.0, 1.0], **TOL)
    assert update.phase == "linear"
    assert update.theta_hat is None


def test_armstrong_first_update():
    # sig^0.5([4, -9, 0.25]) = [2, -3, 0.5]
    update = ArmstrongIlc(2.0, 0.5).update(np.array([4.0, -9.0, 0.25]))
    np.testing.assert_allclose(update.du, [4.0, -6.0, 1.0], **TOL)
    assert update.phase == "linear"
    assert "reconstruction" in ArmstrongIlc.__doc__


def test_smc_boundary_layer_mixes_per_sample():
    law = SmcIlc(2.0, 0.5, rho=1.0)
    # q = 0.5: sample 0 reaching 2*tanh(4**0.5)*4**0.5; sample 1 sliding 2*(-0.25);
    # sample 2 on the boundary |e| = rho -> reaching 2*tanh(1)*1
    update = law.update(np.array([4.0, -0.25, 1.0]))
    expected = [2.0 * math.tanh(2.0) * 2.0, -0.5, 2.0 * math.tanh(1.0)]
    np.testing.assert_allclose(update.du, expected, **TOL)
    assert update.phase == "mixed"
    assert math.isnan(law.delta_v)


def test_smc_boundary_layer_pure_phases():
    law = SmcIlc(1.0, 0.25, rho=0.5)
    reaching = law.update(np.array([-1.0, 2.0, 0.5]))
    assert reaching.phase == "reaching"
    # alpha = 0.25, q = 0.75:
    # -tanh(1)*1, tanh(2**0.75)*2**0.25, tanh(0.5**0.75)*0.5**0.25
    expected = [
        -math.tanh(1.0),
        math.tanh(2.0**0.75) * 2.0**0.25,
        math.tanh(0.5**0.75) * 0.5**0.25,
    ]
    np.testing.assert_allclose(reaching.du, expected, **TOL)
    sliding = law.update(np.array([0.1, -0.2, 0.0]))
    assert sliding.phase == "sliding"
    np.testing.assert_allclose(sliding.du, [0.1, -0.2, 0.0], **TOL)
    # V: 1 + 4 + 0.25 = 5.25 then 0.01 + 0.04 = 0.05
    assert law.delta_v == pytest.approx(0.05 - 5.25, rel=1e-12, abs=1e-12)


def test_smc_lyapunov_switch_latches():
    law = SmcIlc(2.0, 0.5, switching="lyapunov")
    errors = [
        np.array([2.0, 0.0, 0.0]),  # V = 4 (trial 0: reaching, dV = nan)
        np.array([0.0, -1.0, 0.0]),  # V = 1, dV = -3 -> reaching
        np.array([1.0, 0.0, 1.0]),  # V = 2, dV = +1 -> sliding
        np.array([0.0, 0.0, 0.25]),  # V = 0.0625, dV < 0 but latched -> sliding
    ]
    updates = [law.update(e) for e in errors]
    deltas = [law.delta_v]
    assert [u.phase for u in updates] == ["reaching", "reaching", "sliding", "sliding"]
    # reaching du = 2 tanh(|e|^0.5) |e|^0.5 sgn(e); sliding du = 2 e
    s2 = math.sqrt(2.0)
    np.testing.assert_allclose(updates[0].du, [2.0 * math.tanh(s2) * s2, 0, 0], **TOL)
    np.testing.assert_allclose(updates[1].du, [0.0, -2.0 * math.tanh(1.0), 0.0], **TOL)
    np.testing.assert_allclose(updates[2].du, [2.0, 0.0, 2.0], **TOL)
    np.testing.assert_allclose(updates[3].du, [0.0, 0.0, 0.5], **TOL)
    assert deltas[0] == pytest.approx(0.0625 - 2.0, rel=1e-12, abs=1e-12)


def test_smc_lyapunov_delta_v_sequence():
    law = SmcIlc(1.0, 0.5, switching="lyapunov")
    law.update(np.array([1.0, 1.0, 1.0]))
    assert math.isnan(law.delta_v)
    law.update(np.array([1.0, 0.0, 1.0]))
    assert law.delta_v == pytest.approx(-1.0, rel=1e-12, abs=1e-12)


def test_observer_two_steps_by_hand():
    K = np.array([0.5, 0.2, 1.5])
    obs = DisturbanceObserver(H3, K, z0=[0.1, 0.0, -0.1])
    # theta_hat_0 = K e0 - z0 = [0.5 - 0.1, 0.4 - 0, -1.5 + 0.1]
    theta0 = obs.estimate(np.array([1.0, 2.0, -1.0]))
    np.testing.assert_allclose(theta0, [0.4, 0.4, -1.4], **TOL)
    # H du0 = [1, 0.5, -0.75]; z1 = z0 + K (-H du0 + theta0)
    #   = [0.1 + 0.5*(-0.6), 0 + 0.2*(-0.1), -0.1 + 1.5*(-0.65)]
    obs.advance(np.array([1.0, 0.0, -1.0]))
    np.testing.assert_allclose(obs.state(), [-0.2, -0.02, -1.075], **TOL)
    theta1 = obs.estimate(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(theta1, [0.2, 0.22, 4.075], **TOL)


def test_law_with_observer_adds_compensation_and_advances():
    obs = DisturbanceObserver(H3, [0.5, 0.2, 1.5], z0=[0.1, 0.0, -0.1])
    law = PIlc(2.0, observer=obs, l=0.5)
    update = law.update(np.array([1.0, 2.0, -1.0]))
    # du0 = 2 e0 + 0.5 theta0 = [2, 4, -2] + [0.2, 0.2, -0.7]
    np.testing.assert_allclose(update.theta_hat, [0.4, 0.4, -1.4], **TOL)
    np.testing.assert_allclose(update.du, [2.2, 4.2, -2.7], **TOL)
    # H du0 = [2.2, 5.3, -0.05]; -H du0 + theta0 = [-1.8, -4.9, -1.35]
    np.testing.assert_allclose(obs.state(), [-0.8, -0.98, -2.125], **TOL)


def test_observer_scalar_gain_and_order():
    obs = DisturbanceObserver(H3, 0.2)
    np.testing.assert_allclose(obs.gains, [0.2, 0.2, 0.2], **TOL)
    np.testing.assert_allclose(obs.state(), np.zeros(3), **TOL)
    with pytest.raises(RuntimeError, match="before estimate"):
        obs.advance(np.zeros(3))


def test_norm_optimal_matches_normal_equations():
    rng = np.random.default_rng(7)
    H = np.tril(rng.standard_normal((6, 6))) + 2.0 * np.eye(6)
    e = rng.standard_normal(6)
    q, r = 3.0, 0.4
    law = NormOptimalIlc(H, q, r)
    expected = np.linalg.solve(q * H.T @ H + r * np.eye(6), q * H.T @ e)
    update = law.update(e)
    np.testing.assert_allclose(update.du, expected, rtol=1e-10, atol=1e-12)
    assert update.phase == "linear"


def test_norm_optimal_with_observer():
    obs = DisturbanceObserver(H3, 0.5)
    law = NormOptimalIlc(H3, 1.0, 1.0, observer=obs, l=-2.0)
    e = np.array([1.0, -1.0, 0.5])
    nominal = np.linalg.solve(H3.T @ H3 + np.eye(3), H3.T @ e)
    update = law.update(e)
    np.testing.assert_allclose(update.du, nominal - 2.0 * 0.5 * e, **TOL)


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.2, 1.5])
def test_invalid_alpha(alpha):
    with pytest.raises(ValueError, match="alpha"):
        SmcIlc(1.0, alpha, rho=0.1)
    with pytest.raises(ValueError, match="alpha"):
        ArmstrongIlc(1.0, alpha)


@pytest.mark.parametrize("rho", [None, 0.0, -1.0, math.inf])
def test_invalid_rho(rho):
    with pytest.raises(ValueError, match="rho"):
        SmcIlc(1.0, 0.5, rho=rho)


def test_invalid_switching_and_rho_with_lyapunov():
    with pytest.raises(ValueError, match="switching"):
        SmcIlc(1.0, 0.5, rho=0.1, switching="sometimes")
    with pytest.raises(ValueError, match="rho"):
        SmcIlc(1.0, 0.5, rho=0.1, switching="lyapunov")


@pytest.mark.parametrize(
    ("gains", "pattern"),
    [(2.0, r"k\[0\]"), (0.0, r"k\[0\]"), ([0.5, 1.0, 2.5], r"k\[2\] = 2\.5")],
)
def test_invalid_observer_gain(gains, pattern):
    with pytest.raises(ValueError, match=pattern):
        DisturbanceObserver(H3, gains)


def test_compensation_without_observer_rejected():
    with pytest.raises(ValueError, match="observer"):
        PIlc(1.0, l=0.3)


def test_invalid_weights():
    with pytest.raises(ValueError, match="r_weight"):
        NormOptimalIlc(H3, 1.0, 0.0)


def test_parameters_are_json_able():
    obs = DisturbanceObserver(H3, 0.2)
    laws = [
        PIlc(1.0),
        ArmstrongIlc(1.0, 0.3),
        SmcIlc(1.0, 0.5, rho=0.01, observer=obs, l=-1.0),
        SmcIlc(1.0, 0.5, switching="lyapunov"),
        NormOptimalIlc(H3, 1.0, 0.1),
    ]
    for law in laws:
        params = json.loads(json.dumps(law.parameters()))
        assert params["law"] == law.name
    smc = json.loads(json.dumps(laws[2].parameters()))
    assert smc["observer"]["gains"] == [0.2, 0.2, 0.2]
    assert smc["l"] == -1.0
    assert smc["rho"] == 0.01
