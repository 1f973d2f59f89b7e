"""Relative degree and lifted alignment on project-generated feedthrough and delay-2 FMUs (issue 9, item 4).

The test plants live in ``tests/data/plants``: ``static_gain`` (y = -2.5 u + tau), ``feedthrough_lag``
(y = 0.5 x + u), ``delay_two`` (C Bu = 0, C A Bu = 1) and ``no_response`` (u does not reach y).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy import read_model_description
from json_schemas import problems

from smcilc.cosim.api import verify
from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.ilc.identify import AlignedPlant, identify
from smcilc.cosim.ilc.lifted import lifted_matrix, markov_parameters
from smcilc.cosim.scenario import load_scenario
from smcilc.cosim.summary import run_summary


def simulate(spec, u, tau):
    """Independent reference: ``y(t) = C x(t) + D u(t) + Dtau tau(t)`` for t = 0..T-1, and ``x(T)``."""
    x = spec.x0.copy()
    y = np.empty(u.size)
    for t in range(u.size):
        y[t] = spec.C @ x + spec.D * u[t] + spec.Dtau * tau[t]
        x = spec.A @ x + spec.Bu * u[t] + spec.Btau * tau[t]
    return y, x


def markov(spec, n):
    """``g_0 = D``, ``g_i = C A^(i-1) Bu``: the Markov parameters with feedthrough."""
    return np.concatenate([[spec.D], markov_parameters(spec.A, spec.Bu, spec.C, n - 1)])


def scenario_file(tmp_path, fmu, law, trials, horizon=50, name="aligned"):
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\ntrials = {trials}\nhorizon = {horizon}\n[plant]\nfmu = "{fmu}"\n'
                    '[reference]\nkind = "expression"\nexpression = "sin(2*pi*t)"\n'
                    f"[law]\n{law}\n")
    return path


P_AUTO = 'kind = "p"\ngamma = "auto"'
SMC_AUTO = 'kind = "smc"\nalpha = 0.5\ngamma = "auto"'


@pytest.mark.parametrize("version", [2, 3])
def test_feedthrough_fmu_reads_y_at_the_start_or_the_end_of_each_step(test_fmu_paths, test_specs, version):
    spec = test_specs["feedthrough_lag"]
    rng = np.random.default_rng(4)
    u, tau = rng.normal(size=(2, 30))
    y_ref, x_end = simulate(spec, u, tau)
    with FmuPlant(test_fmu_paths["feedthrough_lag", version]) as plant:
        start = plant.trial(u, tau, sample="start")
        end = plant.trial(u, tau, sample="end")
        with pytest.raises(ValueError, match="sample must be one of"):
            plant.trial(u, tau, sample="middle")
    np.testing.assert_allclose(start, y_ref, rtol=1e-13, atol=1e-15)
    # after the doStep of step t the input is still u(t): C x(t+1) + D u(t), not y(t+1)
    held = np.append(y_ref[1:] - spec.D * u[1:] - spec.Dtau * tau[1:], spec.C @ x_end) + spec.D * u + spec.Dtau * tau
    np.testing.assert_allclose(end, held, rtol=1e-13, atol=1e-15)
    assert not np.allclose(end[:-1], y_ref[1:])


def test_model_structure_declares_the_direct_dependencies(test_fmu_paths, fmu_paths):
    for version in (2, 3):
        names = {name: [v.name for v in (read_model_description(test_fmu_paths[name, version]).outputs[0]
                                         .dependencies or [])] for name in ("static_gain", "feedthrough_lag")}
        assert names == {"static_gain": ["u", "tau"], "feedthrough_lag": ["u"]}
        for path in (test_fmu_paths["delay_two", version], fmu_paths["gantry_x", version]):
            assert read_model_description(path).outputs[0].dependencies is None  # unchanged without D


@pytest.mark.parametrize(("name", "version", "degree"), [
    ("static_gain", 2, 0), ("feedthrough_lag", 3, 0), ("delay_two", 2, 2), ("delay_two", 3, 2)])
def test_identified_relative_degree_and_aligned_lifted_model(test_fmu_paths, test_specs, name, version, degree):
    spec, n = test_specs[name], 12
    with FmuPlant(test_fmu_paths[name, version]) as plant:
        ident = identify(plant, n)
    assert ident.relative_degree == degree and ident.linear and ident.repeatable
    g = markov(spec, n + degree)
    assert np.max(np.abs(g[:degree]), initial=0.0) == 0.0 and g[degree] != 0.0
    np.testing.assert_allclose(ident.H, lifted_matrix(g[degree:degree + n]), rtol=1e-12, atol=1e-14)
    free = np.array([spec.C @ np.linalg.matrix_power(spec.A, t) @ spec.x0 for t in range(degree, n + degree)])
    np.testing.assert_allclose(ident.free_response, free, rtol=1e-12, atol=1e-14)
    assert ident.h0 == g[degree] and ident.summary()["relative_degree"] == degree


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_aligned_trial_maps_u_to_y_of_t_plus_d(test_fmu_paths, test_specs, degree):
    """AlignedPlant(d) gives y(d..N-1+d) for every d (here on a plant whose true degree is 2)."""
    spec, n = test_specs["delay_two"], 15
    rng = np.random.default_rng(degree)
    u = rng.normal(size=n)
    aligned_tau = rng.normal(size=n + max(degree - 1, 0))
    with FmuPlant(test_fmu_paths["delay_two", 3]) as plant:
        aligned = AlignedPlant(plant, degree)
        y = aligned.trial(u, aligned_tau)
        with pytest.raises(ValueError, match="tau must have"):
            aligned.trial(u, np.zeros(n + 5))
    padded = np.concatenate([u, np.zeros(max(degree - 1, 0))])
    y_ref, _ = simulate(spec, np.append(padded, 0.0), np.append(aligned_tau, 0.0))
    np.testing.assert_allclose(y, y_ref[degree:degree + n], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("version", [2, 3])
def test_static_gain_learns_y_d_over_k_at_the_same_instants(tmp_path, test_fmu_paths, test_specs, version):
    k = test_specs["static_gain"].D
    result = run_campaign(load_scenario(scenario_file(tmp_path, test_fmu_paths["static_gain", version], P_AUTO, 3)),
                          in_process=True)
    t, y_d, u = result.signals["t"], result.signals["y_d"], result.signals["u"]
    np.testing.assert_allclose(t, 0.01 * np.arange(50), rtol=0, atol=1e-15)  # y(0..N-1): the instants of u
    np.testing.assert_allclose(y_d, np.sin(2 * np.pi * t), rtol=1e-14, atol=1e-15)
    assert result.manifest["gains"]["gamma"] == pytest.approx(1.0 / k, rel=1e-14)  # P-ILC's own dead-beat gain
    np.testing.assert_allclose(u[1], y_d / k, rtol=1e-12, atol=1e-15)  # not y_d(t + h) / k
    rms = result.metrics["rms"]
    assert rms[1] <= 1e-12 * rms[0] and result.manifest["gains"]["safety"]["rho"] < 1e-12
    assert result.manifest["identification"]["relative_degree"] == 0
    assert "relative degree 0 (direct feedthrough" in run_summary(result)


@pytest.mark.parametrize(("name", "version", "law", "trials"), [
    ("feedthrough_lag", 2, P_AUTO, 30), ("feedthrough_lag", 3, SMC_AUTO, 30),
    ("delay_two", 2, SMC_AUTO, 160), ("delay_two", 3, P_AUTO, 160)])
def test_feedthrough_and_delayed_plants_learn(tmp_path, test_fmu_paths, name, version, law, trials):
    result = run_campaign(load_scenario(scenario_file(tmp_path, test_fmu_paths[name, version], law, trials)),
                          in_process=True)
    rms = result.metrics["rms"]
    assert rms[-1] <= 1e-6 * rms[0], f"{name}: final/initial RMS {rms[-1] / rms[0]:.3g}"
    degree = result.manifest["identification"]["relative_degree"]
    assert degree == (0 if name == "feedthrough_lag" else 2)
    assert result.signals["t"][0] == pytest.approx(0.01 * degree, abs=1e-15)
    assert result.manifest["gains"]["safety"]["safe"]


def test_verify_certifies_the_aligned_model(tmp_path, test_fmu_paths):
    path = scenario_file(tmp_path, test_fmu_paths["delay_two", 2], SMC_AUTO, 2, name="delay_two_smc")
    verified = verify(path, in_process=True)
    assert not verified.passed  # smcilc verify's exit status 1: two trials do not learn to 1e-3
    certificate = json.loads(verified.to_json())  # what certificate.json holds
    assert problems(certificate, "certificate") == []
    answers = certificate["answers"]
    assert answers["optimal"]["answer"] == answers["converges"]["answer"] == answers["monotone"]["answer"] == "yes"
    assert answers["learns"]["answer"] == "no" and certificate["passed"] is False
    theorem1 = next(c for c in certificate["checks"] if c["name"].startswith("Theorem 1"))
    assert theorem1["values"]["interval"] == pytest.approx([0.0, 2.0], abs=1e-12)  # C A Bu = 1 on the diagonal
    assert theorem1["values"]["dead_beat_gain"] == pytest.approx([1.0], rel=1e-12)  # not C Bu = 0


def test_an_output_that_does_not_respond_to_the_input_is_refused(tmp_path, test_fmu_paths, capsys):
    path = scenario_file(tmp_path, test_fmu_paths["no_response", 2], P_AUTO, 3, name="no_response")
    with pytest.raises(InputError, match="output 'y', input 'u': the output is the same whatever the input"):
        run_campaign(load_scenario(path), in_process=True)
    out = tmp_path / "never"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "'plant.output'" in err and "Traceback" not in err and not out.exists()
    # a delay-2 plant over a horizon of one sample: y(0..1) never sees u
    short = scenario_file(tmp_path, test_fmu_paths["delay_two", 2], P_AUTO, 2, horizon=1, name="short")
    with pytest.raises(InputError, match="longer horizon"):
        run_campaign(load_scenario(short), in_process=True)


@pytest.mark.parametrize(("name", "version"), [("static_gain", 2), ("feedthrough_lag", 3), ("delay_two", 3)])
def test_a_scenario_written_by_init_learns_and_verifies(tmp_path, test_fmu_paths, name, version):
    scenario = tmp_path / f"{name}.toml"
    assert main(["init", str(test_fmu_paths[name, version]), "--input", "u", "--output", "y", "--disturbance", "tau",
                 "--out", str(scenario)]) == 0
    result = run_campaign(load_scenario(scenario), in_process=True)  # what smcilc run does, without its worker
    manifest = result.manifest
    assert manifest["identification"]["relative_degree"] == (2 if name == "delay_two" else 0)
    assert manifest["summary"]["final_rms"] <= 1e-6 * manifest["summary"]["initial_rms"]
    assert verify(result).passed  # smcilc verify's exit status 0, on the campaign that ran



def test_a_delayed_plant_sees_its_disturbance_past_the_horizon(tmp_path, test_fmu_paths, test_specs):
    """d = 2: trial k runs N + 1 samples of the seeded draw; signals keep its N input samples."""
    from smcilc.cosim.signals import Disturbance

    path = scenario_file(tmp_path, test_fmu_paths["delay_two", 2], P_AUTO, 3, horizon=8, name="delayed")
    text = path.read_text().replace("[reference]", 'disturbance = "tau"\n[reference]')
    path.write_text(text + '[disturbance]\nkind = "paper_example2"\nseed = 3\n')
    result = run_campaign(load_scenario(path))  # in the worker process
    draws = Disturbance("paper_example2", 9, seed=3)
    spec = test_specs["delay_two"]
    for k in range(3):
        tau = draws.trial(k)
        np.testing.assert_array_equal(result.signals["tau"][k], tau[:8])
        y_ref, _ = simulate(spec, np.append(result.signals["u"][k], [0.0, 0.0]), np.append(tau, 0.0))
        np.testing.assert_allclose(result.signals["y"][k], y_ref[2:10], rtol=1e-12, atol=1e-14)
