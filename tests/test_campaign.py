"""The ILC master on the bundled FMUs: identification, campaigns, result files, CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smcilc.cosim.campaign import METRIC_COLUMNS, run_campaign, write_results
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.ilc.gains import smc_direction
from smcilc.cosim.ilc.identify import identify
from smcilc.cosim.ilc.lifted import free_response_matrix, lifted_matrix, markov_parameters
from smcilc.cosim.scenario import ScenarioError, bundled_scenarios, load_scenario
from smcilc.cosim.signals import Disturbance
from smcilc.cosim.version import code_version

SCENARIOS = bundled_scenarios()


def lifted(spec, n):
    """Analytic H, H0 and H_tau of a linear spec (paper eq. (7))."""
    H = lifted_matrix(markov_parameters(spec.A, spec.Bu, spec.C, n))
    Htau = lifted_matrix(markov_parameters(spec.A, spec.Btau, spec.C, n))
    return H, free_response_matrix(spec.A, spec.C, n), Htau


def scenario(name, **changes):
    return load_scenario(SCENARIOS[name]).replace(**changes)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["gantry_x", "injection_molding"])
def test_fmu_trial_equals_lifted_model(fmu_paths, specs, name, version):
    spec, n = specs[name], 40
    H, H0, Htau = lifted(spec, n)
    rng = np.random.default_rng(5)
    x0 = rng.normal(size=spec.nx)
    u, tau = rng.normal(size=(2, n))
    starts = {f"x0[{i + 1}]": float(v) for i, v in enumerate(x0)}
    with FmuPlant(fmu_paths[name, version], start_values=starts) as plant:
        y = plant.trial(u, tau)
    expected = H @ u + H0 @ x0 + Htau @ tau
    np.testing.assert_allclose(y, expected, rtol=1e-10, atol=1e-10 * np.max(np.abs(expected)))


@pytest.mark.parametrize("name", ["gantry_x", "injection_molding"])
def test_identified_H_equals_analytic(fmu_paths, specs, name):
    spec = specs[name]
    n = 11 if name == "gantry_x" else 60
    with FmuPlant(fmu_paths[name, 2]) as plant:
        ident = identify(plant, n)
    H = lifted(spec, n)[0]
    assert np.max(np.abs(ident.H - H)) <= 1e-10 * np.max(np.abs(H))
    assert ident.relative_degree == 1 and ident.repeatable and ident.linear
    assert ident.h0 == pytest.approx(float(spec.C @ spec.Bu), rel=1e-10)
    assert ident.causality_error == 0.0 and ident.toeplitz_error < 1e-10


def test_identification_reports_the_nonlinear_plant(fmu_paths):
    with FmuPlant(fmu_paths["positioning_stage", 3]) as plant:
        ident = identify(plant, 50, amplitude=0.5)
    assert ident.relative_degree == 1 and ident.repeatable
    assert not ident.linear and ident.superposition_error > 1e-6  # Coulomb friction breaks superposition
    assert ident.summary()["H_label"].startswith("local linearisation")


def test_first_smc_update_matches_hand_computation(tmp_path):
    result = run_campaign(scenario("gantry_nominal_smc", trials=2), in_process=True)
    e0, u1 = result.signals["e"][0], result.signals["u"][1]
    gamma = result.manifest["gains"]["gamma"]
    alpha = result.scenario.law.alpha
    hand = gamma * np.tanh(np.abs(e0) ** (1 - alpha)) * np.abs(e0) ** alpha * np.sign(e0)
    np.testing.assert_allclose(u1, hand, rtol=1e-13, atol=0)
    # gamma* of the nominal one-gain design, computed here from the analytic H
    from smcilc.fmus.spec import bundled_spec_paths, load_spec

    H = lifted(load_spec(bundled_spec_paths()["gantry_x"]), 11)[0]
    m = H @ smc_direction(alpha)(e0)
    assert gamma == pytest.approx(float(m @ e0 / (m @ m)), rel=1e-9)
    assert result.manifest["plant"]["restart_method"] == "snapshot"


def test_same_seed_gives_bit_identical_campaign():
    s = scenario("gantry_disturbed_smc_no_observer", trials=30)
    a, b = run_campaign(s, in_process=True), run_campaign(s, in_process=True)
    for key in ("u", "y", "e"):
        assert np.array_equal(a.signals[key], b.signals[key])
    for key in ("rms", "delta_v"):
        assert np.array_equal(a.metrics[key], b.metrics[key], equal_nan=True)
    c = run_campaign(s.replace(disturbance=dataclasses.replace(s.disturbance, seed=2)), in_process=True)
    assert not np.array_equal(a.signals["y"], c.signals["y"])


def test_probe_trials_give_the_true_theta(specs):
    """theta_k from u = 0 probe trials equals H_tau (tau_k - tau_{k+1}) of the spec."""
    s = scenario("gantry_disturbed_smc", trials=3)
    s = s.replace(law=dataclasses.replace(s.law, gamma=400.0), observer=dataclasses.replace(s.observer, l=0.0))
    result = run_campaign(s, in_process=True)
    Htau = lifted(specs["gantry_x"], 11)[2]
    dist = Disturbance("paper_example1", 11, seed=s.disturbance.seed)
    for k in range(3):
        theta = Htau @ (dist.trial(k) - dist.trial(k + 1))
        np.testing.assert_allclose(result.signals["theta"][k], theta, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(result.metrics["observer_rms_error"]))


def test_smc_beats_p_ilc_after_ten_trials_on_nominal_gantry():
    """The paper's claim (Fig. 1). Measured: SMC 0.066970 vs P 0.066980 (same gamma* = 727.2, alpha = 0.5)."""
    smc = run_campaign(scenario("gantry_nominal_smc", trials=11), in_process=True)
    p = run_campaign(scenario("gantry_nominal_p", trials=11), in_process=True)
    assert smc.manifest["gains"]["gamma"] == p.manifest["gains"]["gamma"]
    assert smc.metrics["rms"][10] < p.metrics["rms"][10]


@pytest.mark.xfail(strict=True, reason=(
    "Not reproduced (reported on the issue): with the paper's Example 1 disturbance the observer raises the mean "
    "RMS over trials 50-500. Designed gains diverge (gamma*=2.2e4, l*=-1e5: Pi is nearly singular with z0 = 0); "
    "at the no-observer gamma = 478.9 every l tried in [-3000, 5000] raises it (l = 0 is best)."))
def test_observer_lowers_mean_rms_under_example1_disturbance():
    with_dob = run_campaign(scenario("gantry_disturbed_smc"), keep_signals=False, in_process=True)
    without = run_campaign(scenario("gantry_disturbed_smc_no_observer"), keep_signals=False, in_process=True)
    mean_with = np.mean(with_dob.metrics["rms"][50:500]) if with_dob.summary["diverged_at"] is None else np.inf
    assert mean_with < np.mean(without.metrics["rms"][50:500])


def test_diverging_campaign_stops_and_says_so():
    result = run_campaign(scenario("gantry_disturbed_smc"), in_process=True)
    assert result.summary["diverged_at"] is not None
    assert result.metrics["rms"].size == result.summary["diverged_at"] + 1 < 500


def test_run_cli_writes_documented_files(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["run", "injection_nominal_smc", "--out", str(out), "--trials", "4", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "initial RMS" in text and "injection_nominal_smc" in text
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(METRIC_COLUMNS) and len(rows) == 4
    signals = np.load(out / "signals.npz")
    assert signals["u"].shape == (4, 200) and signals["y_d"].shape == (200,)
    manifest = json.loads((out / "manifest.json").read_text())
    for key in ("scenario", "gains", "law", "plant", "identification", "versions", "seed", "wall_time_s", "summary"):
        assert key in manifest
    assert manifest["plant"]["sha256"] and manifest["plant"]["restart_method"] == "snapshot"
    assert manifest["versions"]["smcilc"] == code_version()  # the code that ran the campaign
    assert manifest["scenario"]["law"]["alpha"] == load_scenario(SCENARIOS["injection_nominal_smc"]).law.alpha
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_metrics_only_keeps_no_signals(tmp_path):
    result = run_campaign(scenario("gantry_nominal_p", trials=5), keep_signals=False, in_process=True)
    write_results(result, tmp_path)
    assert result.signals is None and not (tmp_path / "signals.npz").exists()
    assert (tmp_path / "metrics.csv").read_text().count("\n") == 6


BAD_SCENARIOS = [
    ("[law]\nkind = \"smc\"", "[law]\nkind = \"pid\"", "law.kind", "p, armstrong, smc, norm_optimal"),
    ("alpha = 0.5", "alpha = 1.5", "law.alpha", "0.0 < alpha < 1.0"),
    ("horizon = 11", "horizon = 0", "horizon", ">= 1"),
    ("gains = 0.2", "gains = 2.5", "observer.gains", "|1 - k_i| < 1"),
    ("bundled = \"gantry_x\"", "bundled = \"crane\"", "plant.bundled", "gantry_x"),
    ("seed = 1", "seed = 1\ncolour = 3", "colour", "allowed"),
    ("kind = \"paper_example1\"", "kind = \"wind\"", "disturbance.kind", "paper_example2"),
]


@pytest.mark.parametrize(("old", "new", "key", "allowed"), BAD_SCENARIOS)
def test_bad_scenario_names_file_key_and_allowed_values(tmp_path, capsys, old, new, key, allowed):
    text = SCENARIOS["gantry_disturbed_smc"].read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and f"'{key}'" in message and allowed in message
    out = tmp_path / "never"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    assert "Traceback" not in capsys.readouterr().err and not out.exists()


def test_missing_fmu_file_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "user.toml"
    path.write_text("trials = 2\nhorizon = 5\n[plant]\nfmu = \"nowhere.fmu\"\n[reference]\nkind = \"expression\"\n"
                    "expression = \"sin(t)\"\n[law]\nkind = \"p\"\ngamma = 1.0\n")
    assert main(["run", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "plant.fmu" in err and "nowhere.fmu" in err


def test_user_fmu_scenario_runs(tmp_path, fmu_paths):
    path = tmp_path / "user.toml"
    fmu = Path(fmu_paths["positioning_stage", 2])
    path.write_text(f"trials = 3\nhorizon = 20\n[plant]\nfmu = \"{fmu}\"\ninput = \"u\"\noutput = \"y\"\n"
                    "[reference]\nkind = \"expression\"\nexpression = \"0.001 * t\"\n[law]\nkind = \"p\"\n"
                    "gamma = 100.0\n")
    result = run_campaign(load_scenario(path), in_process=True)
    assert result.manifest["plant"]["fmi_version"] == "2.0" and result.metrics["rms"].size == 3
    np.testing.assert_allclose(result.signals["y_d"], 0.001 * 0.01 * np.arange(1, 21), rtol=1e-12)


def test_every_bundled_scenario_loads():
    assert len(SCENARIOS) >= 17
    for path in SCENARIOS.values():
        assert load_scenario(path).trials >= 1


def test_console_script_runs_as_subprocess(tmp_path):
    out = subprocess.run([sys.executable, "-m", "smcilc", "run", "gantry_nominal_p", "--trials", "3",
                          "--out", str(tmp_path), "--quiet"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "manifest.json").exists()
