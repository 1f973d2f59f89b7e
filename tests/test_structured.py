"""The structured lifted model: Toeplitz operator, its identification, the dense fallback and its ceiling."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from smcilc.cosim.campaign import open_plant, run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.ilc.gains import WELL_POSED_MAX_COS2, design_gains, smc_direction, two_gain_conditioning
from smcilc.cosim.ilc.identify import identify
from smcilc.cosim.ilc.laws import NormOptimalIlc
from smcilc.cosim.ilc.lifted import (
    BLAS_DOT_MAX_N,
    DIRECT_CONVOLUTION_MAX_N,
    DenseOperator,
    ToeplitzOperator,
    check_dense_memory,
    dense_limit_bytes,
    energy,
    lifted_matrix,
    markov_parameters,
)
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.scenario import ScenarioError, bundled_scenarios, load_scenario
from smcilc.fmus.build import build_fmu
from smcilc.fmus.spec import load_spec

DATA = Path(__file__).parent / "data"
LINEAR_PLANTS = ("gantry_x", "injection_molding")


@pytest.fixture(scope="module")
def time_varying_fmu(tmp_path_factory):
    """A plant linear in u whose input gain oscillates with time (tests/data/time_varying.toml)."""
    spec = load_spec(DATA / "time_varying.toml")
    return build_fmu(spec, 2, tmp_path_factory.mktemp("tv")).path


class CountingPlant:
    """Counts the trials asked of a plant."""

    def __init__(self, plant) -> None:
        self.plant, self.trials = plant, 0

    def trial(self, u, tau=None, k=0, sample="end"):
        self.trials += 1
        return self.plant.trial(u, tau, k, sample=sample)


# -- the operator -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 7, DIRECT_CONVOLUTION_MAX_N, DIRECT_CONVOLUTION_MAX_N + 1, 3001])
def test_toeplitz_products_equal_the_dense_matrix(n):
    rng = np.random.default_rng(n)
    h = rng.standard_normal(n) * 0.97 ** np.arange(n)
    v = rng.standard_normal(n)
    T, H = ToeplitzOperator(h), lifted_matrix(h)
    scale = np.abs(H).sum(axis=1).max() * np.max(np.abs(v))  # bound on |(H v)_i|
    np.testing.assert_allclose(T @ v, H @ v, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(T.rmatvec(v), H.T @ v, rtol=0, atol=1e-14 * scale)
    np.testing.assert_allclose(T.aslinearoperator() @ v, H @ v, rtol=0, atol=1e-14 * scale)
    np.testing.assert_array_equal(np.asarray(T), H)
    np.testing.assert_array_equal(T.diagonal(), np.diag(H))
    assert T.max_abs() == np.max(np.abs(H))
    assert T.nbytes <= 64 * n  # O(N): first column and its transform only


@pytest.mark.parametrize("n", [1, BLAS_DOT_MAX_N, BLAS_DOT_MAX_N + 1, 10**5])
def test_energy_is_the_squared_norm(n):
    e = np.random.default_rng(n).standard_normal(n)
    expected = float(np.sum(np.square(e, dtype=np.longdouble)))  # extended-precision sum of squares
    assert energy(e) == pytest.approx(expected, rel=1e-13, abs=0)
    if n <= BLAS_DOT_MAX_N:
        assert energy(e) == float(e @ e)  # unchanged where BLAS's dot is single-threaded


def test_operators_refuse_wrong_shapes_and_values():
    T = ToeplitzOperator([1.0, 0.5, 0.25])
    with pytest.raises(ValueError, match="3 x 3"):
        T @ np.ones(4)
    with pytest.raises(ValueError, match="finite"):
        ToeplitzOperator([1.0, np.nan])
    with pytest.raises(ValueError, match="square"):
        DenseOperator(np.ones((2, 3)))
    caller = np.tril(np.ones((3, 3)))
    D = DenseOperator(caller, copy=False)
    caller[0, 0] = 5.0  # the caller's array stays writable; the operator holds a read-only view
    with pytest.raises(ValueError, match="read-only"):
        D.matrix[0, 0] = 1.0
    np.testing.assert_array_equal(D @ np.ones(3), caller @ np.ones(3))


def test_dense_memory_ceiling(monkeypatch):
    assert dense_limit_bytes() == 2**30
    check_dense_memory(11585, "test")  # 8 * 11585^2 B < 1 GiB
    with pytest.raises(InputError, match=r"N = 11586: test needs a dense 11586 x 11586 matrix of 1\.0 GiB, above"):
        check_dense_memory(11586, "test")
    monkeypatch.setenv("SMCILC_DENSE_MAX_MB", "1")
    with pytest.raises(InputError, match=r"N = 400: a dense copy of the Toeplitz H needs .* 1\.2 MiB, above the "
                                         r"ceiling of 1\.0 MiB"):
        ToeplitzOperator(np.ones(400)).toarray()
    monkeypatch.setenv("SMCILC_DENSE_MAX_MB", "lots")
    with pytest.raises(InputError, match="SMCILC_DENSE_MAX_MB: expected a positive number of MiB, got 'lots'"):
        dense_limit_bytes()


# -- identification -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", LINEAR_PLANTS)
def test_lti_plant_gets_a_toeplitz_operator_from_thirteen_trials(fmu_paths, specs, name):
    spec, n = specs[name], 300
    with FmuPlant(fmu_paths[name, 3]) as fmu:
        plant = CountingPlant(fmu)
        ident = identify(plant, n)
    assert plant.trials == ident.trials == 13  # 3 relative-degree probes + 10
    assert isinstance(ident.H, ToeplitzOperator) and ident.structure == "toeplitz"
    h = markov_parameters(spec.A, spec.Bu, spec.C, n)
    np.testing.assert_allclose(ident.H.markov, h, rtol=0, atol=1e-12 * np.max(np.abs(h)))
    assert ident.linear and ident.time_invariant and ident.shift == n // 2
    assert ident.prediction_error < 1e-12 and ident.toeplitz_error < 1e-12 and ident.causality_error == 0.0
    summary = ident.summary()
    assert summary["structure"] == "toeplitz" and summary["H_bytes"] <= 64 * n
    assert summary["time_invariant"] and "one impulse" in summary["structure_reason"]


def test_time_varying_plant_falls_back_to_dense_H(time_varying_fmu):
    n = 40
    with FmuPlant(time_varying_fmu) as fmu:
        plant = CountingPlant(fmu)
        ident = identify(plant, n)
        forced = identify(fmu, n, structure="toeplitz")
    assert isinstance(ident.H, DenseOperator) and plant.trials == ident.trials == n + 11
    assert ident.linear and not ident.time_invariant  # linear in u, but the shifted impulse differs
    assert ident.toeplitz_error > 0.1 and "time-invariance test failed" in ident.structure_reason
    assert ident.prediction_error < 1e-12  # the dense H predicts a random input exactly
    H = np.asarray(ident.H)
    assert not np.allclose(H[1:, 1], H[:-1, 0], rtol=1e-3)  # the columns are not shifts of each other
    # forcing the Toeplitz model keeps the first impulse and records how badly it predicts
    assert forced.structure == "toeplitz" and forced.prediction_error > 0.05
    assert "forced" in forced.structure_reason


def test_dense_fallback_beyond_the_ceiling_is_an_input_error(time_varying_fmu, monkeypatch):
    monkeypatch.setenv("SMCILC_DENSE_MAX_MB", "0.01")  # 10 KiB: N = 40 needs 12.5 KiB
    with FmuPlant(time_varying_fmu) as fmu:
        plant = CountingPlant(fmu)
        with pytest.raises(InputError) as err:
            identify(plant, 40)
    message = str(err.value)
    assert message.startswith("N = 40: the plant failed the time-invariance test (superposition error")
    assert "so H needs a dense 40 x 40 matrix of 12.5 KiB, above the ceiling of 10.2 KiB" in message
    assert 'lifted_model = "toeplitz"' in message
    assert plant.trials == 13  # refused before the remaining N - 2 impulse trials


def test_nonlinear_plant_stays_dense(fmu_paths):
    with FmuPlant(fmu_paths["positioning_stage", 2]) as plant:
        ident = identify(plant, 30, amplitude=0.5)
    assert ident.structure == "dense" and not ident.linear and "linearity test failed" in ident.structure_reason


def test_run_refuses_a_time_varying_plant_beyond_the_ceiling(time_varying_fmu, tmp_path, monkeypatch, capsys):
    scenario = tmp_path / "tv.toml"
    scenario.write_text(f'trials = 2\nhorizon = 40\n[plant]\nfmu = "{time_varying_fmu}"\n'
                        '[reference]\nkind = "expression"\nexpression = "1 - exp(-t)"\n'
                        '[law]\nkind = "p"\ngamma = 0.5\n', encoding="utf-8")
    monkeypatch.setenv("SMCILC_DENSE_MAX_MB", "0.01")
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "N = 40: the plant failed the time-invariance test" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_lifted_model_key_is_validated(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('trials = 2\nhorizon = 5\n[plant]\nbundled = "gantry_x"\nlifted_model = "sparse"\n'
                    '[reference]\nkind = "paper_gantry"\n[law]\nkind = "p"\ngamma = 1.0\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"plant\.lifted_model.*expected one of auto, toeplitz, dense, "
                                            r"found 'sparse'"):
        load_scenario(path)


# -- everything on the operator -----------------------------------------------------------------------------
def _assert_close_on_scale(x, y, rtol: float, key: str) -> None:
    """x equals y within rtol, and within rtol x the largest |y| absolutely (NaN where both are NaN)."""
    scale = float(np.nanmax(np.abs(y), initial=0.0))
    np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale, equal_nan=True, err_msg=key)


def _compare(a, b, rtol: float) -> None:
    """Two campaigns agree: every metric and signal within rtol (atol = rtol x the array's largest value)."""
    assert a.summary["trials_run"] == b.summary["trials_run"]
    assert a.summary["diverged_at"] == b.summary["diverged_at"]
    np.testing.assert_array_equal(a.metrics["phase"], b.metrics["phase"])
    # atol on the scale of the campaign: once a P campaign has learned to 1e-5 of its initial RMS, the two paths'
    # last-bit differences in u reach the FMU's rounding floor of y (~1e-16 absolute) and no longer shrink with e
    for key in ("rms", "max_abs_error", "observer_rms_error"):
        _assert_close_on_scale(a.metrics[key], b.metrics[key], rtol, key)
    # dV(k) = ||e_k+1||^2 - ||e_k||^2 cancels: compared on the scale of ||e||^2
    energy = a.scenario.horizon * float(np.max(b.metrics["rms"])) ** 2
    np.testing.assert_allclose(a.metrics["delta_v"], b.metrics["delta_v"], rtol=0, atol=rtol * energy, equal_nan=True)
    for key in ("u", "y", "e", "theta_hat", "theta"):
        _assert_close_on_scale(a.signals[key], b.signals[key], rtol, key)
    for key in ("gamma", "l"):
        ga, gb = a.manifest["gains"][key], b.manifest["gains"][key]
        assert (ga is None) == (gb is None) and (ga is None or abs(ga - gb) <= rtol * abs(gb)), key


LINEAR_SCENARIOS = sorted(name for name, path in bundled_scenarios().items()
                          if load_scenario(path).plant.bundled in LINEAR_PLANTS)


@pytest.mark.parametrize("name", LINEAR_SCENARIOS)
def test_structured_and_dense_campaigns_agree(name):
    """Every bundled scenario on a linear plant: the same campaign with the Toeplitz and the dense H (rtol 1e-10).

    Two of them (gantry_disturbed_smc, injection_disturbed_smc) design two gains from nearly collinear
    directions (cos^2 > WELL_POSED_MAX_COS2, condition number 9e4 and 6e5) and diverge within seven
    trials: there the 1e-16 difference between a convolution and a matrix product is amplified by the
    condition number and then by the divergence (the observer state z grows 1e6-fold and theta_hat = K e - z
    cancels), so their tolerance is 1e-12 x the condition number.
    """
    scenario = load_scenario(bundled_scenarios()[name])
    with open_plant(scenario) as plant:
        idents = [identify(plant, scenario.horizon, scenario.plant.identification_amplitude, seed=scenario.seed,
                           structure=s) for s in ("auto", "dense")]
        toeplitz, dense = (run_campaign(scenario, plant=plant, identification=i) for i in idents)
    assert idents[0].structure == "toeplitz" and idents[1].structure == "dense"
    np.testing.assert_array_equal(np.asarray(idents[0].H), np.asarray(idents[1].H))
    rtol = 1e-10
    if scenario.observer is not None and scenario.law.kind == "smc":
        e0, th0 = dense.signals["e"][0], dense.signals["theta_hat"][0]
        cond, cos2 = two_gain_conditioning(idents[1].H @ smc_direction(scenario.law.alpha)(e0), idents[1].H @ th0)
        if cos2 > WELL_POSED_MAX_COS2:
            rtol = 1e-12 * cond
    _compare(toeplitz, dense, rtol)


def test_fft_path_campaign_agrees_with_dense():
    """N above the direct-convolution size: P law with observer, and norm-optimal ILC by CG vs Cholesky."""
    n = 700
    base = load_scenario(bundled_scenarios()["injection_disturbed_p"])
    cases = [base.replace(horizon=n, trials=15, law=dataclasses.replace(base.law, gamma=0.01)),
             load_scenario(bundled_scenarios()["injection_disturbed_norm_optimal"]).replace(horizon=n, trials=15)]
    with open_plant(cases[0]) as plant:
        toeplitz = identify(plant, n, structure="auto")
        dense = identify(plant, n, structure="dense")
        for scenario in cases:
            a = run_campaign(scenario, plant=plant, identification=toeplitz)
            b = run_campaign(scenario, plant=plant, identification=dense)
            _compare(a, b, 1e-10)
    assert n > DIRECT_CONVOLUTION_MAX_N


def test_norm_optimal_cg_matches_cholesky_and_reports_failure(monkeypatch):
    rng = np.random.default_rng(3)
    h = markov_parameters([[0.9, 0.2], [0.0, 0.7]], [1.0, 0.5], [1.0, 0.0], 800)
    T = ToeplitzOperator(h)
    e = rng.standard_normal(800)
    chol = NormOptimalIlc(T, 1.0, 1e-6, solver="cholesky")
    cg = NormOptimalIlc(T, 1.0, 1e-6, solver="cg")
    expected = chol.update(e).du
    np.testing.assert_allclose(cg.update(e).du, expected, rtol=0, atol=1e-9 * np.max(np.abs(expected)))
    assert 0 < cg.cg_iterations[0] < 100 and cg.parameters()["solver"] == "cg"
    assert NormOptimalIlc(T, 1.0, 1e-6).solver == "cholesky"  # auto: N <= CHOLESKY_MAX_N
    dense_cg = NormOptimalIlc(DenseOperator(lifted_matrix(h)), 1.0, 1e-6, solver="cg")  # no preconditioner
    monkeypatch.setattr("smcilc.cosim.ilc.normal_equations.CG_MAXITER", 2)
    with pytest.raises(RuntimeError, match="conjugate gradients did not reach relative residual"):
        dense_cg.update(e)
    with pytest.raises(ValueError, match="solver must be one of"):
        NormOptimalIlc(T, 1.0, 1e-6, solver="qr")


def test_norm_optimal_cg_converges_on_an_integrating_plant():
    """Markov parameters that do not decay (a mass: position after a force impulse) need a good preconditioner."""
    n = 3000
    h = 1e-3 * (1.0 - 0.95 ** np.arange(1, n + 1))
    law = NormOptimalIlc(ToeplitzOperator(h), 1.0, 1e-6, solver="cg")
    e = np.sin(np.linspace(0.0, 20.0, n))
    du = law.update(e).du
    assert law.cg_iterations[0] < 60  # measured 14; Strang's circulant (central diagonals) needs 187
    residual = (ToeplitzOperator(h).rmatvec(ToeplitzOperator(h) @ du) + 1e-6 * du) - ToeplitzOperator(h).rmatvec(e)
    assert np.linalg.norm(residual) <= 1e-11 * np.linalg.norm(ToeplitzOperator(h).rmatvec(e))


def test_observer_and_gain_design_take_the_operator():
    rng = np.random.default_rng(4)
    h = 0.8 ** np.arange(50)
    T, H = ToeplitzOperator(h), lifted_matrix(h)
    e0, th0, du = rng.standard_normal((3, 50))
    a, b = DisturbanceObserver(T, 0.3), DisturbanceObserver(H, 0.3)
    for obs in (a, b):
        obs.estimate(e0)
        obs.advance(du)
    np.testing.assert_allclose(a.state(), b.state(), rtol=1e-13, atol=1e-15)
    da, db = (design_gains(M, e0, smc_direction(0.5), th0) for M in (T, H))
    assert da.gamma == pytest.approx(db.gamma, rel=1e-12) and da.l == pytest.approx(db.l, rel=1e-12)
    with pytest.raises(ValueError, match="H must be square matching e0"):
        design_gains(T, e0[:10], smc_direction(0.5))
