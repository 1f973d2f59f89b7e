"""Linearity and relative-degree thresholds scale with the measured noise floor (issue 9, item 6; issue 19).

The plants here are continuous-time ODEs integrated between samples by scipy's variable-step RK45 (zero-order
hold on u): a linear plant then breaks superposition by the solver's error, not by a nonlinearity.  The floor is
measured from the trials (repeatability, the superposition residual at a tenth of the amplitude, rounding of the
output's variation), and the automatic amplitude grows or shrinks on what it measures.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from smcilc.cosim.ilc.amplitude import InputRange
from smcilc.cosim.ilc.identify import NoResponseError, identify
from smcilc.cosim.ilc.noise import OFFSET_ULPS, ROUNDING, SOLVER_ERROR_FACTOR, NoiseFloor, rounding, solver_error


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


class StaticPlant:
    """``y(t + 1) = f(u(t))`` (memoryless, one sample late) plus seeded measurement noise."""

    def __init__(self, f, noise=0.0):
        self.f, self.noise, self.rng = f, noise, np.random.default_rng(1)

    def trial(self, u, tau=None, k=0, sample="end"):
        y = np.concatenate([[0.0], self.f(u[:-1])]) if sample == "start" else self.f(u)
        return y + self.noise * self.rng.standard_normal(u.size)


def test_noise_floor_takes_the_largest_measured_term():
    assert rounding(0.0, 288.15) == OFFSET_ULPS * np.spacing(288.15)  # an offset costs ulps, not 1e4 eps x 288
    assert rounding(2.0, 1.0) == pytest.approx(2.0 * ROUNDING + OFFSET_ULPS * np.spacing(1.0), rel=1e-15)
    assert solver_error(None, 5.0) == 0.0 and solver_error(1e-6, 5.0) == pytest.approx(SOLVER_ERROR_FACTOR * 5e-6)
    floor = NoiseFloor(repeatability=1e-3, superposition=2e-3, rounding=1e-12, solver=0.0)
    assert floor.value == 2e-3 and floor.source == "superposition"


def test_linear_plant_under_a_variable_step_solver_is_linear_at_its_measured_floor():
    with_tol = identify(OdePlant(spring), 20, tolerance=1e-6)
    assert with_tol.linear and with_tol.summary()["H_label"] == "linear"
    assert with_tol.superposition_error > 1e-9  # a fixed 1e-9 threshold calls this plant nonlinear
    # told nothing about the solver, the floor is measured: the superposition residual at a tenth of the amplitude
    without = identify(OdePlant(spring), 20)
    assert without.linear and without.noise["source"] == "superposition"
    assert without.noise["superposition"] > 100 * without.noise["rounding"]
    assert with_tol.solver_tolerance == 1e-6 and with_tol.noise_floor > without.noise_floor


def test_a_quadratic_term_is_not_taken_for_noise():
    """Its residual at a tenth of the amplitude is small enough to count as noise, but it grows 100 times over
    the tenfold amplitude where noise grows at most 10 times: nonlinear."""
    quadratic = identify(StaticPlant(lambda u: u + 1e-3 * u**2), 20)
    assert quadratic.noise["superposition"] > 0  # counted as noise at a tenth ...
    assert not quadratic.linear and quadratic.superposition_error > 2 * quadratic.superposition_threshold
    assert quadratic.superposition_error == pytest.approx(10 * quadratic.superposition_error_low, rel=0.2)  # relative
    assert identify(StaticPlant(lambda u: 1.0 * u), 20).linear


def test_auto_amplitude_grows_until_the_response_stands_out():
    plant = StaticPlant(lambda u: 1e-5 * u, noise=1e-7)  # an impulse of 1 moves y by 1e-5: 25 x the noise
    ident = identify(plant, 20, "auto", input_range=InputRange(name="u"))
    assert ident.amplitude == 100.0 and list(ident.amplitudes_tried) == [1.0, 10.0, 100.0]
    assert 1e-5 * ident.amplitude >= 1e3 * ident.noise_floor > 1e-5 * ident.amplitude / 10  # and not at 10
    assert ident.linear and ident.amplitude_source.startswith("auto: started at 1")
    # the declared range caps it: the nearer bound of [-20, 200] is 20, where the response is short of 1e3 x
    capped = identify(StaticPlant(lambda u: 1e-5 * u, noise=1e-7), 20, "auto",
                      input_range=InputRange(name="u", min=-20.0, max=200.0))
    assert capped.amplitude == 20.0 and "the declared range allows no larger impulse" in capped.amplitude_source


def test_auto_amplitude_stops_growing_when_the_floor_grows_with_the_response():
    """A solver tolerance of 1e-3 puts the floor at 1 % of any response: no amplitude gets 1000 x above it."""
    ident = identify(OdePlant(spring), 20, "auto", tolerance=1e-3, input_range=InputRange(name="u"))
    assert ident.amplitude == 1.0 and list(ident.amplitudes_tried) == [1.0, 10.0]
    assert "a larger impulse did not help" in ident.amplitude_source


def test_auto_amplitude_shrinks_where_a_smooth_nonlinearity_fades_into_the_noise():
    saturating = StaticPlant(np.tanh, noise=1e-7)
    assert not identify(saturating, 20, 1.0).linear
    ident = identify(StaticPlant(np.tanh, noise=1e-7), 20, "auto", input_range=InputRange(name="u"))
    assert ident.amplitude == pytest.approx(0.01) and ident.linear and "shrunk to 0.01" in ident.amplitude_source


def test_an_output_is_constant_only_if_two_amplitudes_leave_it_unmoved():
    """A dead zone of 5 hides an impulse of 1 but not one of 10: not constant; auto finds the response."""
    dead_zone = StaticPlant(lambda u: np.sign(u) * np.maximum(np.abs(u) - 5.0, 0.0))
    with pytest.raises(NoResponseError) as err:
        identify(dead_zone, 20, 1.0)
    assert not err.value.constant and "identification_amplitude = 10 (that impulse stands out" in str(err.value)
    assert "impulses of 1 and 10 at t = 0" in str(err.value) and "within the noise floor's reach" in str(err.value)
    assert identify(dead_zone, 20, "auto", input_range=InputRange(name="u")).amplitude == 10.0
    with pytest.raises(NoResponseError) as err:
        identify(StaticPlant(lambda u: 0.0 * u + 3.0), 20, 1.0)
    assert err.value.constant and "bit-identical to the free response" in str(err.value)


def test_refusal_names_what_was_tried_the_floor_and_the_next_step():
    with pytest.raises(NoResponseError) as err:
        identify(StaticPlant(lambda u: 1e-9 * u, noise=1e-6), 20, 1.0)
    text = str(err.value)
    for part in ("impulses of 1 and 10 at t = 0 (explicit: identification_amplitude = 1)", "move y(0..20) by at most",
                 "from the largest difference between identical trials", "next: a larger identification_amplitude",
                 "another output", "a longer horizon"):
        assert part in text, text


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
