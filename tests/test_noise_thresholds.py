"""Linearity and relative-degree thresholds scale with the measured noise floor (issue 9, item 6).

The plants here are continuous-time ODEs integrated between samples by scipy's variable-step RK45 (zero-order
hold on u): a linear plant then breaks superposition by the solver's error, not by a nonlinearity.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from smcilc.cosim.ilc.identify import ROUNDING, SOLVER_ERROR_FACTOR, identify, noise_floor


class OdePlant:
    """``x' = f(x, u)``, ``y = x_1 + D u``, integrated by RK45 per sample, with optional measurement noise."""

    def __init__(self, rhs, D=0.0, rtol=1e-6, noise=0.0, h=0.1):
        self.rhs, self.D, self.rtol, self.noise, self.h = rhs, D, rtol, noise, h
        self.rng = np.random.default_rng(0)

    def trial(self, u, tau=None, k=0, sample="end"):
        x, y = np.zeros(2), np.empty(u.size)
        for t in range(u.size):
            if sample == "start":
                y[t] = x[0] + self.D * u[t]
            x = solve_ivp(self.rhs, (t * self.h, (t + 1) * self.h), x, args=(u[t],), rtol=self.rtol,
                          atol=1e-12).y[:, -1]
            if sample == "end":
                y[t] = x[0] + self.D * u[t]
        return y + self.noise * self.rng.standard_normal(u.size)


def spring(t, x, u):
    return [x[1], -4.0 * x[0] - 0.8 * x[1] + u]


def friction(t, x, u):
    return [x[1], u - 0.5 * x[1] - 0.3 * np.tanh(x[1] / 0.05)]


def test_noise_floor_takes_the_largest_source():
    assert noise_floor(0.0, None, 2.0) == 2.0 * ROUNDING
    assert noise_floor(1e-3, 1e-6, 2.0) == 1e-3
    assert noise_floor(0.0, 1e-6, 2.0) == pytest.approx(SOLVER_ERROR_FACTOR * 2e-6, rel=1e-15)


def test_linear_plant_under_a_variable_step_solver_is_linear_at_its_tolerance():
    with_tol = identify(OdePlant(spring), 20, tolerance=1e-6)
    assert with_tol.linear and with_tol.summary()["H_label"] == "linear"
    assert with_tol.superposition_error > 1e-9  # a fixed 1e-9 threshold calls this plant nonlinear
    # told nothing about the solver, the floor is the rounding of exact arithmetic: the solver error shows
    without = identify(OdePlant(spring), 20)
    assert not without.linear and without.superposition_error > without.superposition_threshold
    assert with_tol.solver_tolerance == 1e-6 and with_tol.noise_floor > 1e5 * without.noise_floor


def test_nonlinear_plant_stays_nonlinear_at_the_solver_tolerance():
    ident = identify(OdePlant(friction), 20, tolerance=1e-6)
    assert not ident.linear and ident.superposition_error > 100 * ident.superposition_threshold
    assert ident.summary()["H_label"].startswith("local linearisation")


def test_measurement_noise_raises_the_floor_to_the_repeatability():
    ident = identify(OdePlant(spring, rtol=1e-10, noise=1e-6), 20, tolerance=1e-10)
    assert not ident.repeatable and ident.noise_floor >= ident.repeatability > 1e-6
    assert ident.linear and ident.relative_degree == 1
    noisy_friction = identify(OdePlant(friction, rtol=1e-10, noise=1e-6), 20, tolerance=1e-10)
    assert not noisy_friction.linear


def test_a_feedthrough_below_the_noise_is_not_a_relative_degree_zero():
    clean = identify(OdePlant(spring, D=1e-6, rtol=1e-10), 20, tolerance=1e-10)
    assert clean.relative_degree == 0 and clean.h0 == pytest.approx(1e-6, rel=1e-9)
    noisy = identify(OdePlant(spring, D=1e-6, rtol=1e-10, noise=1e-4), 20, tolerance=1e-10)
    assert noisy.relative_degree == 1 and noisy.markov_below_degree < noisy.markov_threshold
