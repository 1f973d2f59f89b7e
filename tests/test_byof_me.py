"""Model exchange: the FMU integrated between samples (CVode or scipy), events handled, same interface as CS."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from smcilc.cosim.campaign import open_plant, run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.description import DescriptionError
from smcilc.cosim.fmi.me import MePlant
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.fmi.variables import VariableError
from smcilc.cosim.scenario import ScenarioError, load_scenario

STAGE = "positioning_stage"


def _stage_inputs(n: int = 60):
    rng = np.random.default_rng(3)
    return rng.uniform(-2.0, 2.0, n), 0.2 * rng.standard_normal(n)


@pytest.mark.parametrize("version", [2, 3])
def test_stage_model_exchange_matches_its_co_simulation(fmu_paths, me_fmu_paths, version):
    """The same model, integrated by us (ME) and by the FMU's own RK4 (CS, error ~2e-8 of the stroke)."""
    u, tau = _stage_inputs()
    with FmuPlant(fmu_paths[STAGE, version]) as cs:
        y_cs = cs.trial(u, tau)
    scale = np.max(np.abs(y_cs))
    for solver in ("cvode", "lsoda"):
        with MePlant(me_fmu_paths[STAGE, version], solver=solver, tolerance=1e-10) as me:
            assert me.description.kinds == ("me",)
            y_me = me.trial(u, tau)
            repeat = me.trial(u, tau)
            info = me.info()
        assert np.max(np.abs(y_me - y_cs)) <= 1e-6 * scale, solver
        assert np.array_equal(y_me, repeat) and info.restart_method == "snapshot"
        assert (info.kind, info.solver, info.tolerance, info.max_step) == ("me", solver, 1e-10, 0.01)


def test_scipy_bdf_and_radau_agree_with_cvode(me_fmu_paths):
    u, tau = _stage_inputs(15)
    results = {}
    for solver in ("cvode", "bdf", "radau"):
        with MePlant(me_fmu_paths[STAGE, 2], solver=solver, tolerance=1e-9) as me:
            results[solver] = me.trial(u, tau)
    # absolute tolerance = 1e-9 x the states' nominal value 1 (m, m/s); global errors of a few of those
    # (measured: bdf 3.6e-9 m, radau below) against a 2.2 mm stroke, where a wrong hold or a missed reset is
    # off by 1e-4 m or more
    for solver in ("bdf", "radau"):
        assert np.max(np.abs(results[solver] - results["cvode"])) <= 2e-8, solver


@pytest.mark.parametrize("solver", ["cvode", "lsoda", "radau"])
def test_time_and_state_events_are_located(third_party_fmus, solver):
    """SwitchedLag: gain 1 -> 2 at t = 1.05 (time event); time constant halved when x reaches the threshold."""
    path, T, ts = third_party_fmus["SwitchedLag"], 0.4, 1.05
    t = 0.1 * np.arange(1, 21)
    u = np.ones(20)
    with MePlant(path, input="u", disturbance="d", output="x", tolerance=1e-10, solver=solver) as me:
        y = me.trial(u)
    x_ts = 1 - math.exp(-ts / T)
    exact = np.where(t < ts, 1 - np.exp(-t / T), 2 + (x_ts - 2) * np.exp(-(t - ts) / T))
    np.testing.assert_allclose(y, exact, rtol=1e-6, atol=1e-8)
    # state event: x crosses 0.5 at tc = T ln 2; afterwards the time constant is T/2
    with MePlant(path, input="u", disturbance="d", output="x", tolerance=1e-10, solver=solver,
                 start_values={"threshold": 0.5}) as me:
        y = me.trial(u)
    tc, fast = T * math.log(2), T / 2
    x_ts = 1 - 0.5 * math.exp(-(ts - tc) / fast)
    exact = np.where(t < tc, 1 - np.exp(-t / T), np.where(t < ts, 1 - 0.5 * np.exp(-(t - tc) / fast),
                                                           2 + (x_ts - 2) * np.exp(-(t - ts) / fast)))
    np.testing.assert_allclose(y, exact, rtol=1e-6, atol=1e-8)
    # and the state event did act: between tc and ts the output has left the slow lag by far more than 1e-6
    assert np.max(np.abs(y - np.where(t < ts, 1 - np.exp(-t / T), y))) > 1e-2


def test_disturbance_input_of_a_model_exchange_fmu(third_party_fmus):
    with MePlant(third_party_fmus["SwitchedLag"], input="u", disturbance="d", output="x") as me:
        only_u = me.trial(np.ones(10))
        both = me.trial(np.ones(10), np.ones(10))
    np.testing.assert_allclose(both, 2 * only_u, rtol=1e-6)  # dx/dt = (u + d - x) / T before the switch


def test_unknown_solver_is_refused(third_party_fmus):
    with pytest.raises(VariableError, match="key 'plant.solver': expected one of cvode, bdf, radau, lsoda"):
        MePlant(third_party_fmus["SwitchedLag"], input="u", disturbance="d", output="x", solver="euler")


def test_wrong_kind_is_refused_naming_plant_kind(third_party_fmus, me_fmu_paths):
    with pytest.raises(DescriptionError, match="key 'plant.kind': not a co-simulation FMU.*kind = \"me\""):
        FmuPlant(me_fmu_paths[STAGE, 3])
    with pytest.raises(DescriptionError, match="key 'plant.kind': not a model exchange FMU"):
        MePlant(third_party_fmus["Heater"], input="power", disturbance=None, output="temperature")


def _stage_me_scenario(tmp_path, extra: str = "", bundled: str = STAGE) -> str:
    path = tmp_path / "stage_me.toml"
    path.write_text(f'trials = 3\nhorizon = 10\n[plant]\nbundled = "{bundled}"\nfmi = 3\nkind = "me"\n{extra}\n'
                    'identification_amplitude = 5.0\n[reference]\nkind = "expression"\n'
                    'expression = "0.01 * (1 - cos(pi * t / 0.1)) / 2"\n[law]\nkind = "p"\ngamma = 50.0\n')
    return path


def test_bundled_stage_runs_as_model_exchange_and_records_the_solver(tmp_path):
    scenario = load_scenario(_stage_me_scenario(tmp_path, 'solver = "cvode"\ntolerance = 1e-9'))
    result = run_campaign(scenario)
    plant = result.manifest["plant"]
    assert plant["kind"] == "me" and plant["solver"] == "cvode" and plant["tolerance"] == 1e-9
    assert "-me-fmi3-" in plant["path"] and result.manifest["scenario"]["plant"]["kind"] == "me"
    assert result.metrics["rms"][-1] < result.metrics["rms"][0]
    with open_plant(scenario) as plant:
        assert isinstance(plant, MePlant)


@pytest.mark.parametrize(("extra", "bundled", "key", "phrase"), [
    ("", "gantry_x", "plant.kind", "has no model exchange variant"),
    ('kind = "cs"\nsolver = "cvode"', STAGE, "plant.kind", ""),
    ('solver = "euler"', STAGE, "plant.solver", "expected one of cvode, bdf, radau, lsoda"),
    ("tolerance = 2.0", STAGE, "plant.tolerance", "tolerance < 1.0"),
])
def test_model_exchange_keys_are_checked(tmp_path, extra, bundled, key, phrase):
    path = _stage_me_scenario(tmp_path, extra, bundled)
    if 'kind = "cs"' in extra:  # two kind keys: rewrite into a cs scenario that names a solver
        text = path.read_text().replace('kind = "me"\n', "")
        path.write_text(text)
        key, phrase = "plant.solver", "only for model exchange"
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert f"key '{key}'" in str(err.value) and phrase in str(err.value)


@pytest.mark.parametrize("version", [2, 3])
def test_inspect_and_init_on_every_bundled_fmu(fmu_paths, me_fmu_paths, tmp_path, capsys, version):
    paths = {name: fmu_paths[name, version] for name in ("gantry_x", "injection_molding", STAGE)}
    paths[STAGE + "_me"] = me_fmu_paths[STAGE, version]
    for name, path in paths.items():
        assert main(["inspect", path, "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["roles"]["control_input"] == ["u", "tau"] and info["roles"]["output"] == ["y"]
        assert info["kinds"] == (["me"] if name.endswith("_me") else ["cs"])
        scenario = tmp_path / f"{name}.toml"
        assert main(["init", path, "--input", "u", "--disturbance", "tau", "--output", "y", "--out",
                     str(scenario)]) == 0
        capsys.readouterr()
        loaded = load_scenario(scenario)
        assert loaded.plant.disturbance == "tau" and loaded.plant.kind == info["kinds"][0]
        assert loaded.horizon >= 10 and loaded.law.kind == "auto"
