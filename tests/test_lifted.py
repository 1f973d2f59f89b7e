"""Tests of smcilc.cosim.ilc.lifted against direct time-domain simulation."""

import numpy as np
import pytest

from smcilc.cosim.ilc.lifted import (
    free_response_matrix,
    lifted_matrix,
    markov_parameters,
    rms,
    simulate_lifted,
)


def _random_plant(rng: np.random.Generator, nx: int):
    A = rng.standard_normal((nx, nx))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))  # scaled to spectral radius 0.9
    Bu = rng.standard_normal(nx)
    Btau = rng.standard_normal(nx)
    C = rng.standard_normal(nx)
    return A, Bu, Btau, C


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lifted_matrix_equals_simulated_impulse_responses(seed):
    rng = np.random.default_rng(seed)
    nx, N = 4, 9
    A, Bu, Btau, C = _random_plant(rng, nx)
    H = lifted_matrix(markov_parameters(A, Bu, C, N))
    # column j of H = response y(1..N) to a unit impulse u(j) = 1 from x0 = 0
    expected = np.column_stack([simulate_lifted(A, Bu, Btau, C, np.zeros(nx), np.eye(N)[j]) for j in range(N)])
    np.testing.assert_allclose(H, expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_lifted_output_equals_simulation(seed):
    rng = np.random.default_rng(seed)
    nx, N = 5, 12
    A, Bu, Btau, C = _random_plant(rng, nx)
    x0 = rng.standard_normal(nx)
    u = rng.standard_normal(N)
    tau = rng.standard_normal(N)
    H = lifted_matrix(markov_parameters(A, Bu, C, N))
    Htau = lifted_matrix(markov_parameters(A, Btau, C, N))
    H0 = free_response_matrix(A, C, N)
    y_lifted = H @ u + H0 @ x0 + Htau @ tau
    y_sim = simulate_lifted(A, Bu, Btau, C, x0, u, tau)
    np.testing.assert_allclose(y_lifted, y_sim, rtol=1e-12, atol=1e-12)


def test_markov_parameters_by_hand():
    A = np.array([[0.5, 1.0], [0.0, 0.25]])
    B = np.array([[0.0], [2.0]])
    C = np.array([[1.0, 0.0]])
    # CB = 0, CAB = 1*2 = 2, CA^2B: A^2 = [[0.25, 0.75], [0, 0.0625]] -> 0.75*2 = 1.5
    np.testing.assert_allclose(markov_parameters(A, B, C, 3), [0.0, 2.0, 1.5], rtol=0, atol=1e-15)


def test_lifted_matrix_structure():
    H = lifted_matrix([1.0, 2.0, 3.0])
    expected = np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.0], [3.0, 2.0, 1.0]])
    np.testing.assert_allclose(H, expected, rtol=0, atol=0)


def test_free_response_rows():
    A = np.array([[0.0, 1.0], [-0.5, 0.0]])
    C = np.array([1.0, 0.0])
    # C A = [0, 1]; C A^2 = [0, 1] A = [-0.5, 0]
    np.testing.assert_allclose(free_response_matrix(A, C, 2), [[0.0, 1.0], [-0.5, 0.0]], rtol=0, atol=0)


def test_rms():
    assert rms([3.0, -4.0]) == pytest.approx(np.sqrt(12.5), rel=1e-15, abs=0)
    with pytest.raises(ValueError, match="empty"):
        rms([])


def test_shape_errors():
    with pytest.raises(ValueError, match="square"):
        markov_parameters(np.ones((2, 3)), [1, 1], [1, 1], 2)
    with pytest.raises(ValueError, match="Bu"):
        simulate_lifted(np.eye(2), [1, 1, 1], [1, 1], [1, 1], [0, 0], [1.0])
