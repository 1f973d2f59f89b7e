"""Tests of references, expressions, CSV input and disturbances."""

import math

import numpy as np
import pytest

from smcilc.cosim.signals import (
    Disturbance,
    csv_column,
    expression_reference,
    gantry_reference,
    injection_reference,
    paper_example1_disturbance,
    paper_example2_disturbance,
    trial_rng,
)


def test_gantry_reference_by_hand():
    yd = gantry_reference()
    assert yd.shape == (11,)
    # t = 1, 3, 11 (samples 1..N)
    assert yd[0] == pytest.approx(0.06 * math.sin(2.0 - math.pi / 3.0), rel=1e-14, abs=0)
    assert yd[2] == pytest.approx(0.06 * math.sin(6.0 - math.pi / 3.0), rel=1e-14, abs=0)
    assert yd[10] == pytest.approx(0.06 * math.sin(22.0 - math.pi / 3.0), rel=1e-14, abs=0)


def test_injection_reference_by_hand():
    yd = injection_reference()
    assert yd.shape == (200,)
    at = {t: yd[t - 1] for t in (1, 100, 101, 110, 120, 121, 200)}
    expected = {
        1: 200.0,
        100: 200.0,
        101: 205.0,
        110: 250.0,
        120: 300.0,
        121: 300.0,
        200: 300.0,
    }
    for t, value in expected.items():
        assert at[t] == pytest.approx(value, rel=0, abs=1e-12), t


def test_expression_matches_reference():
    t = np.arange(1, 12, dtype=float)
    got = expression_reference("0.06*sin(2*t - pi/3)", t)
    expected = np.array([0.06 * math.sin(2 * x - math.pi / 3) for x in range(1, 12)])
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-16)


def test_expression_features():
    t = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(
        expression_reference("where(t > 2, 1, -1) * 2**2", t),
        [-4, -4, 4, 4],
        rtol=0,
        atol=0,
    )
    np.testing.assert_allclose(expression_reference("3", t), [3, 3, 3, 3], rtol=0, atol=0)
    np.testing.assert_allclose(
        expression_reference("(t >= 2) * (t < 4) + maximum(t, 3.5)", t),
        [3.5, 4.5, 4.5, 4.0],
        rtol=0,
        atol=0,
    )
    # big powers stay floating point (no unbounded integer arithmetic), and inf is refused
    with pytest.raises(ValueError, match="not finite at sample 1 of 4"):
        expression_reference("9**9**9", t)


@pytest.mark.parametrize(
    ("expr", "pattern"),
    [
        ("__import__('os')", "__import__"),
        ("t.real", "Attribute"),
        ("().__class__", "Attribute|Tuple"),
        ("np.sin(t)", "np.sin"),
        ("open('x')", "open"),
        ("x + 1", "'x'"),
        ("(lambda: 1)()", "lambda|Lambda"),
        ("'abc'", "abc"),
        ("sin(t", "invalid expression"),
    ],
)
def test_expression_rejects(expr, pattern):
    with pytest.raises(ValueError, match=pattern):
        expression_reference(expr, np.arange(3.0))


def test_csv_column(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_text("t,yd\n1,0.5\n2,-1.25\n")
    np.testing.assert_allclose(csv_column(path, "yd"), [0.5, -1.25], rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"ref\.csv.*'ydd'.*available columns: 't', 'yd'"):
        csv_column(path, "ydd")
    with pytest.raises(ValueError, match="missing.csv: CSV file is missing"):
        csv_column(tmp_path / "missing.csv", "yd")
    bad = tmp_path / "bad.csv"
    bad.write_text("yd\n1\nabc\n")
    with pytest.raises(ValueError, match=r"bad\.csv, line 3, column 1 \('yd'\): not a number$"):
        csv_column(bad, "yd")


def test_example1_reproducible_bounded_and_varying():
    N = 11
    a = paper_example1_disturbance(N, 3, trial_rng(42, 3))
    b = paper_example1_disturbance(N, 3, trial_rng(42, 3))
    np.testing.assert_array_equal(a, b)
    c = paper_example1_disturbance(N, 4, trial_rng(42, 4))
    assert not np.allclose(a, c, rtol=0, atol=1e-6)
    t = np.arange(N)
    for k in range(20):
        tau = paper_example1_disturbance(N, k, trial_rng(7, k))
        dv = (tau - np.sin(0.05 * np.pi * t) - 0.5 * np.cos(0.02 * np.pi * k)) / 2.0
        assert np.all(np.abs(dv) <= 0.05 + 1e-15)
        assert np.all(np.abs(tau) <= 1.6 + 1e-12)


def test_example2_bounded_and_per_trial_constants():
    N = 200
    for k in range(20):
        w = paper_example2_disturbance(N, k, trial_rng(1, k))
        assert np.all(np.abs(w) <= 5.0 + 1e-12)
    # at t = 0, w = 5 sin(0.2 k v2) with v2 in [0, 1]: trial 0 is identically sin(0)
    w0 = paper_example2_disturbance(N, 0, trial_rng(1, 0))
    assert w0[0] == pytest.approx(0.0, rel=0, abs=1e-15)


def test_disturbance_independent_of_trial_order():
    dist = Disturbance("paper_example1", 11, seed=5)
    late_first = dist.trial(5)
    for k in range(5):
        dist.trial(k)
    np.testing.assert_array_equal(dist.trial(5), late_first)
    other = Disturbance("paper_example1", 11, seed=6)
    assert not np.allclose(other.trial(5), late_first, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(Disturbance("none", 4).trial(9), np.zeros(4))


def test_disturbance_csv(tmp_path):
    path = tmp_path / "tau.csv"
    path.write_text("k0,k1\n1,4\n2,5\n3,6\n")
    per_trial = Disturbance("csv", 3, csv_path=str(path))
    np.testing.assert_array_equal(per_trial.trial(1), [4.0, 5.0, 6.0])
    with pytest.raises(ValueError, match="only 2 trial columns"):
        per_trial.trial(2)
    repeated = Disturbance("csv", 3, csv_path=str(path), csv_column="k0")
    np.testing.assert_array_equal(repeated.trial(17), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="expected 4 data rows"):
        Disturbance("csv", 4, csv_path=str(path))
    assert repeated.to_dict()["csv_column"] == "k0"


def test_disturbance_validation():
    with pytest.raises(ValueError, match="kind"):
        Disturbance("gaussian", 3)
    with pytest.raises(ValueError, match="csv_path"):
        Disturbance("csv", 3)
    with pytest.raises(ValueError, match="seed"):
        Disturbance("paper_example2", 3, seed=-1)
