"""Automatic gains per law, and the refusal of unsafe designs (issue 9, item 5)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.gains import (
    WELL_POSED_MAX_COS2,
    gain_safety,
    learning_eigenvalues,
    smc_direction,
    theorem1_interval,
)
from smcilc.cosim.ilc.lifted import lifted_matrix, markov_parameters
from smcilc.cosim.law_design import design
from smcilc.cosim.scenario import ScenarioError, bundled_scenarios, load_scenario
from smcilc.cosim.summary import run_summary

SCENARIOS = bundled_scenarios()


def brute_force_interval(H, grid):
    """Gains of the grid with rho(I - gamma H) < 1, by dense eigenvalues."""
    eye = np.eye(H.shape[0])
    return np.array([g for g in grid if np.max(np.abs(np.linalg.eigvals(eye - g * H))) < 1.0])


@pytest.mark.parametrize("H", [
    lifted_matrix([2.0, 0.7, -0.3, 0.1]),                        # triangular: (0, 2 / 2)
    np.diag([0.5, 4.0, 1.0]),                                     # triangular, spread diagonal: (0, 0.5)
    -lifted_matrix([1.25, 3.0, 1.0]),                             # negative gain: (-1.6, 0)
    np.array([[1.0, -2.0], [2.0, 1.0]]),                          # not causal, complex pair 1 +- 2i: (0, 2/5)
])
def test_theorem1_interval_matches_dense_eigenvalues(H):
    lo, hi = theorem1_interval(np.linalg.eigvals(H))
    grid = np.linspace(-3.0, 3.0, 6001)
    inside = brute_force_interval(H, grid)
    assert inside.min() >= lo - 1e-12 and inside.max() <= hi + 1e-12  # grid points on an end: rounding
    assert inside.min() - lo <= 1e-3 + 1e-12 and hi - inside.max() <= 1e-3 + 1e-12


def test_no_interval_when_eigenvalues_straddle_the_imaginary_axis():
    assert theorem1_interval(learning_eigenvalues(np.diag([1.0, -1.0]))) is None
    assert brute_force_interval(np.diag([1.0, -1.0]), np.linspace(-3, 3, 601)).size == 0
    safety = gain_safety(np.diag([1.0, -1.0]), 0.5)
    assert not safety.converges and "no gamma" in safety.interval_text()


def test_a_causal_lifted_matrix_has_its_diagonal_as_eigenvalues_whatever_noise_lies_above_it():
    H = lifted_matrix([1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125])
    noisy = H + 1e-9 * np.triu(np.random.default_rng(1).standard_normal(H.shape), 1)
    assert np.array_equal(learning_eigenvalues(noisy), np.ones(6))
    assert np.max(np.abs(np.linalg.eigvals(np.eye(6) - noisy))) > 1e-3  # dense eigenvalues: off by 1e6 x noise
    assert gain_safety(noisy, 1.0).rho == 0.0


def test_dead_beat_gain_is_safe_and_the_boundary_is_not():
    H = lifted_matrix([2.0, 0.7, 0.1])
    assert gain_safety(H, 0.5).rho == 0.0 and gain_safety(H, 0.5).safe  # Theorem 1 as printed excludes it
    assert gain_safety(H, 1.0).rho == 1.0 and not gain_safety(H, 1.0).converges
    assert not gain_safety(H, -0.1).converges


def test_two_gain_well_posedness_uses_the_shared_threshold():
    def pair(cos2):
        c = np.sqrt(cos2)
        return np.array([1.0, 0.0]), np.array([c, np.sqrt(1.0 - cos2)])

    H = np.eye(2)
    assert gain_safety(H, 0.5, pair(WELL_POSED_MAX_COS2 - 1e-4)).safe
    unsafe = gain_safety(H, 0.5, pair(WELL_POSED_MAX_COS2 + 1e-4))
    assert unsafe.converges and not unsafe.well_posed and not unsafe.safe
    assert unsafe.cos2 == pytest.approx(WELL_POSED_MAX_COS2 + 1e-4, rel=1e-12)


def scenario_text(name, old, new):
    text = SCENARIOS[name].read_text()
    assert old in text
    return text.replace(old, new)


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_p_ilc_auto_designs_its_own_optimum_and_proposed_the_smc_gain(tmp_path, specs):
    auto = load_scenario(write(tmp_path, scenario_text(
        "gantry_nominal_p", 'alpha = 0.5   # of the proposed law, whose gamma* P-ILC takes\n'
        'gamma = "proposed"', 'gamma = "auto"')))
    own = run_campaign(auto.replace(trials=1), in_process=True)
    proposed = run_campaign(load_scenario(SCENARIOS["gantry_nominal_p"]).replace(trials=1), in_process=True)
    e0 = own.signals["e"][0]
    spec = specs["gantry_x"]
    H = lifted_matrix(markov_parameters(spec.A, spec.Bu, spec.C, 11))
    He = H @ e0
    assert own.manifest["gains"]["gamma"] == pytest.approx(float(He @ e0 / (He @ He)), rel=1e-9)
    m = H @ smc_direction(0.5)(e0)
    assert proposed.manifest["gains"]["gamma"] == pytest.approx(float(m @ e0 / (m @ m)), rel=1e-9)
    assert own.manifest["gains"]["gamma_source"] == "auto" and proposed.manifest["gains"]["gamma_source"] == "proposed"
    assert abs(own.manifest["gains"]["gamma"] / proposed.manifest["gains"]["gamma"] - 1.0) > 1e-3


def test_armstrong_proposed_takes_the_smc_gain(tmp_path):
    arm = load_scenario(write(tmp_path, scenario_text("gantry_nominal_armstrong", 'gamma = "auto"',
                                                      'gamma = "proposed"')))
    smc = run_campaign(load_scenario(SCENARIOS["gantry_nominal_smc"]).replace(trials=1), in_process=True)
    arm_gains = run_campaign(arm.replace(trials=1), in_process=True).manifest["gains"]
    assert arm_gains["gamma"] == smc.manifest["gains"]["gamma"]


def test_a_designed_gain_with_rho_at_least_one_is_refused_with_the_safe_interval(tmp_path):
    """A non-minimum-phase-like H (small C Bu, large negative later Markov parameters): the P optimum is < 0."""
    p_auto = load_scenario(write(tmp_path, 'trials = 2\nhorizon = 6\n[plant]\nbundled = "gantry_x"\n'
                                 '[reference]\nkind = "expression"\nexpression = "1 + 0 * t"\n'
                                 '[law]\nkind = "p"\ngamma = "auto"\n'))
    H = lifted_matrix([0.01, -1.0, -0.5, -0.25, -0.125, -0.0625])
    e0 = np.ones(6)
    with pytest.raises(InputError) as err:
        design(p_auto, H, e0, None)
    message = str(err.value)
    for part in (str(p_auto.path), "key 'law.gamma'", "rho(I - gamma H) =", ">= 1", "0 < gamma < 200",
                 "allow_unsafe_gains = true"):
        assert part in message
    assert "\n" not in message
    allowed = p_auto.replace(law=dataclasses.replace(p_auto.law, allow_unsafe_gains=True))
    gains = design(allowed, H, e0, None)
    assert gains["gamma"] < 0 and not gains["safety"]["safe"] and gains["safety"]["run_unsafe"]
    safe_plant = lifted_matrix([1.0, 0.5, 0.25, 0.1, 0.05, 0.0])  # the same rule passes a benign plant
    assert design(p_auto, safe_plant, e0, None)["safety"]["safe"]


def test_an_ill_posed_two_gain_design_is_refused_unless_allowed(tmp_path, capsys):
    text = SCENARIOS["gantry_disturbed_smc"].read_text()
    assert "allow_unsafe_gains = true" in text
    path = write(tmp_path, text.replace("allow_unsafe_gains = true", ""))
    out = tmp_path / "never"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    for part in ("key 'observer.l'", "ill-posed", "cos^2(H f(e0), H theta_hat0) = 0.9999", f"> {WELL_POSED_MAX_COS2}",
                 "0 < gamma < 6726", "allow_unsafe_gains"):
        assert part in err
    assert "Traceback" not in err and not out.exists()
    allowed = run_campaign(load_scenario(SCENARIOS["gantry_disturbed_smc"]).replace(trials=2), in_process=True)
    assert not allowed.manifest["gains"]["safety"]["well_posed"]
    assert "UNSAFE, run because allow_unsafe_gains = true" in run_summary(allowed)


def test_a_given_gain_runs_as_given_and_is_reported_unsafe(tmp_path):
    s = load_scenario(write(tmp_path, scenario_text("gantry_nominal_smc", 'gamma = "auto"', "gamma = 9000.0")))
    result = run_campaign(s.replace(trials=2), in_process=True)
    safety = result.manifest["gains"]["safety"]
    assert not safety["converges"] and safety["rho"] == pytest.approx(1.676, abs=1e-3)
    assert "UNSAFE, run as given" in run_summary(result)


def test_bundled_scenarios_design_safe_gains_or_say_why_not():
    for name, path in SCENARIOS.items():
        s = load_scenario(path)
        if s.law.kind in ("norm_optimal", "qfilter", "model_inverse"):  # no rho(I - gamma H): their own records
            continue
        safety = run_campaign(s.replace(trials=1), keep_signals=False, in_process=True).manifest["gains"]["safety"]
        if s.law.allow_unsafe_gains:
            assert not safety["safe"], f"{name}: allow_unsafe_gains without need"
            assert "on purpose" in path.read_text(), f"{name}: allow_unsafe_gains without a comment saying why"
        else:
            assert safety["safe"], name


BAD_LAWS = [
    ("gantry_nominal_p", 'gamma = "proposed"', 'gamma = "auto"', "law.alpha", "unless gamma = \"proposed\""),
    ("gantry_nominal_smc", 'gamma = "auto"', 'gamma = "proposed"', "law.gamma", "for kind = \"smc\""),
    ("gantry_nominal_smc", 'gamma = "auto"', 'gamma = "optimal"', "law.gamma", "\"auto\" or \"proposed\""),
    ("gantry_nominal_smc", 'gamma = "auto"', 'gamma = "auto"\nallow_unsafe_gains = "yes"', "law.allow_unsafe_gains",
     "true or false"),
    ("gantry_nominal_norm_optimal", "r_weight", "allow_unsafe_gains = true\nr_weight", "law.allow_unsafe_gains",
     "not used"),
    ("gantry_nominal_p", "alpha = 0.5   # of the proposed law, whose gamma* P-ILC takes\n", "", "law.alpha", "missing"),
]


@pytest.mark.parametrize(("name", "old", "new", "key", "expected"), BAD_LAWS)
def test_bad_gain_keys_are_refused_naming_the_key(tmp_path, name, old, new, key, expected):
    path = write(tmp_path, scenario_text(name, old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and f"'{key}'" in str(err.value) and expected in str(err.value)
