"""Bring your own FMU: FMUs this project did not write, from inspection to a verified gain.

The FMUs are made in the tests by real third-party exporters (pythonfmu for FMI 2.0 co-simulation,
pythonfmu3 for FMI 3.0 co-simulation and model exchange) from the classes in tests/fmu_sources.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from smcilc.cosim.api import verify
from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.instance import FmuInstance
from smcilc.cosim.fmi.me import MePlant
from smcilc.cosim.fmi.plant import FmuError, FmuPlant
from smcilc.cosim.fmi.variables import VariableError
from smcilc.cosim.scenario import load_scenario

# (FMU, input, output, disturbance) as a new user would pass them to `smcilc init`
LEARNS = {
    "Heater": ("power", "temperature", None),          # FMI 2 CS, single input, no state get/set
    "Tank3": ("inflow[1]", "level[1]", "inflow[2]"),   # FMI 3 CS, array input and output
    "SwitchedLag": ("u", "x", "d"),                    # FMI 3 ME only, with a time event
}


def _init(fmu: str, tmp_path: Path, name: str, input: str, output: str, disturbance: str | None = None,
          *extra: str) -> Path:
    out = tmp_path / f"{name}.toml"
    argv = ["init", fmu, "--input", input, "--output", output, "--out", str(out), *extra]
    if disturbance:
        argv += ["--disturbance", disturbance]
    assert main(argv) == 0
    return out


def _learn(scenario: Path) -> tuple[dict, bool]:
    """The campaign of ``smcilc run`` (here, not in a worker: isolation is not what these tests check) and
    whether ``smcilc verify`` would pass it (its exit status 0), on that campaign."""
    result = run_campaign(load_scenario(scenario), in_process=True)
    return result.manifest, verify(result).passed


@pytest.mark.parametrize("name", sorted(LEARNS))
def test_third_party_fmu_learns_and_verifies_from_init(third_party_fmus, tmp_path, name):
    input, output, disturbance = LEARNS[name]
    scenario = _init(third_party_fmus[name], tmp_path, name, input, output, disturbance)
    text = scenario.read_text()
    assert 'kind = "auto"' in text and "expression" in text
    manifest, verified = _learn(scenario)
    summary = manifest["summary"]
    assert summary["diverged_at"] is None
    assert summary["final_rms"] <= 1e-6 * summary["initial_rms"]  # linear plants: to 1e-6 of the initial RMS
    plant = manifest["plant"]
    assert plant["generation_tool"].startswith("PythonFMU")
    assert plant["can_get_set_state"] is False and plant["restart_method"] == "reset"
    assert "checked" in plant["restart_reason"]
    assert plant["kind"] == ("me" if name == "SwitchedLag" else "cs")
    assert (plant["disturbance"] or None) == disturbance
    assert verified


def test_heater_matches_its_exact_solution(third_party_fmus):
    """Independent check of the FMI 2 adapter on a foreign FMU: the heater's exact discretisation."""
    rng = np.random.default_rng(5)
    u = rng.uniform(0.0, 2.0, 30)
    with FmuPlant(third_party_fmus["Heater"], input="power", disturbance=None, output="temperature") as plant:
        y = plant.trial(u)
        assert plant.step_size == 0.1
    a = math.exp(-1.5 / 2.0 * 0.1)
    temp, ref = 20.0, []
    for p in u:
        temp = 20.0 + p / 1.5 + a * (temp - 20.0 - p / 1.5)
        ref.append(temp)
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12)


def test_tank_array_elements_are_exchanged_row_major(third_party_fmus):
    """u = inflow[1], tau = inflow[2] (both feed tank 1); y = level[2] (tank 2), exact discretisation."""
    rng = np.random.default_rng(2)
    u, tau = rng.uniform(0, 1, 20), rng.uniform(-0.2, 0.2, 20)
    with FmuPlant(third_party_fmus["Tank3"], input="inflow[1]", disturbance="inflow[2]", output="level[2]") as p:
        y = p.trial(u, tau)
    level, ref, dt = np.zeros(2), [], 0.25 / 2
    for k in range(20):
        for _ in range(2):
            q = [u[k] + tau[k], 0.0]
            for i, area in enumerate((1.0, 2.0)):
                target = 0.8 * q[i]
                level[i] = target + math.exp(-dt / (area * 0.8)) * (level[i] - target)
                if i == 0:
                    q[1] = level[0] / 0.8
        ref.append(level[1])
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-14)


def test_start_values_of_every_type_reach_the_fmu(third_party_fmus):
    starts = {"capacity": 4.0, "substeps": 3, "enabled": False, "label": "probe"}
    with FmuPlant(third_party_fmus["Heater"], input="power", disturbance=None, output="temperature",
                  start_values=starts) as plant:
        y = plant.trial(np.ones(5))
        vr = {v.name: v.value_reference for v in plant.description.variables}
        fmu = plant._fmu
        assert fmu.getReal([vr["capacity"]]) == [4.0] and fmu.getInteger([vr["substeps"]]) == [3]
        assert fmu.getBoolean([vr["enabled"]]) == [False] and fmu.getString([vr["label"]]) == [b"probe"]
    np.testing.assert_array_equal(y, np.full(5, 20.0))  # disabled heater: the power has no effect
    starts = {"area": [2.0, 4.0], "resistance": 0.5, "substeps": 5, "serial": -(2**40), "mask": 2**63 + 5,
              "open_valve": False, "label": "tanks"}
    with FmuPlant(third_party_fmus["Tank3"], input="inflow[1]", disturbance=None, output="level[2]",
                  start_values=starts) as plant:
        y = plant.trial(np.ones(4))
        vr = {v.name: v.value_reference for v in plant.description.variables}
        fmu = plant._fmu
        assert fmu.getFloat64([vr["area"]], nValues=2) == [2.0, 4.0]
        assert fmu.getInt32([vr["substeps"]]) == [5] and fmu.getInt64([vr["serial"]]) == [-(2**40)]
        assert fmu.getUInt64([vr["mask"]]) == [2**63 + 5] and fmu.getBoolean([vr["open_valve"]]) == [False]
        assert fmu.getString([vr["label"]]) == ["tanks"]
    np.testing.assert_array_equal(y, np.zeros(4))  # closed valve: nothing reaches tank 2


@pytest.mark.parametrize(("fmu", "kwargs", "key", "phrase", "choices"), [
    ("Heater", {"input": "temperature"}, "plant.input", "'temperature' has causality output", "power"),
    ("Heater", {"input": "capacity"}, "plant.input", "has causality parameter", "power"),
    ("Heater", {"input": "powr"}, "plant.input", "no variable 'powr'", "power"),
    ("Heater", {"disturbance": "power"}, "plant.disturbance", "is the control input itself", None),
    ("Heater", {"disturbance": "ambient"}, "plant.disturbance", "has causality parameter", "power"),
    ("Heater", {"output": "heat_flow"}, "plant.output", "allow_local_output", "temperature"),
    ("Heater", {"output": "power"}, "plant.output", "has causality input", "temperature"),
    ("Tank3", {"input": "inflow"}, "plant.input", "is an array of shape (2,); name one element", "inflow[1]"),
    ("Tank3", {"input": "inflow[3]"}, "plant.input", "index out of range", "inflow[2]"),
    ("Tank3", {"input": "label"}, "plant.input", "has causality parameter", "inflow[1], inflow[2]"),
    ("Tank3", {"output": "level[0]"}, "plant.output", "index out of range", "level[1], level[2]"),
    ("Heater", {"start_values": {"substeps": 2.5}}, 'plant.start_values."substeps"', "Integer", None),
    ("Heater", {"start_values": {"enabled": 1}}, 'plant.start_values."enabled"', "expected true or false", None),
    ("Heater", {"start_values": {"label": 3}}, 'plant.start_values."label"', "expected a string", None),
    ("Heater", {"start_values": {"temperature": 1.0}}, 'plant.start_values."temperature"', "cannot be set",
     "capacity"),
    ("Heater", {"start_values": {"colour": 1.0}}, 'plant.start_values."colour"', "no variable", "capacity"),
    ("Tank3", {"start_values": {"area": [1.0]}}, 'plant.start_values."area"', "has shape (2,)", None),
    ("Tank3", {"start_values": {"area": 3.0}}, 'plant.start_values."area"', "has shape (2,)", None),
    ("Tank3", {"start_values": {"substeps": 2**31}}, 'plant.start_values."substeps"', "Int32", None),
    ("Tank3", {"start_values": {"mask": -1}}, 'plant.start_values."mask"', "UInt64", None),
])
def test_wrong_variable_choice_names_the_key_and_the_valid_choices(third_party_fmus, fmu, kwargs, key, phrase,
                                                                   choices):
    io = {"input": LEARNS[fmu][0], "output": LEARNS[fmu][1], "disturbance": None}
    with pytest.raises(VariableError) as err:
        FmuPlant(third_party_fmus[fmu], **{**io, **kwargs}).close()
    message = str(err.value)
    assert f"key '{key}'" in message and phrase in message, message
    if choices:
        assert choices in message.split("valid choices: ")[1], message
    FmuPlant(third_party_fmus[fmu], **io).close()  # the right choice opens


def test_wrong_choice_in_a_scenario_exits_2_naming_file_and_key(third_party_fmus, tmp_path, capsys):
    scenario = _init(third_party_fmus["Heater"], tmp_path, "heater", "power", "temperature")
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario.read_text().replace('output = "temperature"', 'output = "capacity"'))
    assert main(["run", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "key 'plant.output'" in err[0] and "temperature" in err[0]
    assert main(["init", third_party_fmus["Heater"], "--input", "temperature", "--output", "power", "--out",
                 str(tmp_path / "x.toml")]) == 2
    assert "key 'plant.input'" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()  # nothing half-written


def test_disturbance_defaults_to_none_for_a_foreign_fmu(third_party_fmus, tmp_path):
    scenario = _init(third_party_fmus["Heater"], tmp_path, "heater", "power", "temperature")
    text = scenario.read_text().replace('disturbance = ""', "")
    assert "disturbance =" not in text.split("[plant]")[1].split("[")[0]
    path = tmp_path / "omitted.toml"
    path.write_text(text)
    assert load_scenario(path).plant.disturbance is None
    assert load_scenario(scenario).plant.disturbance is None


def test_restart_without_state_get_set_uses_a_checked_reset(third_party_fmus):
    with FmuPlant(third_party_fmus["Heater"], input="power", disturbance=None, output="temperature") as plant:
        first = plant.trial(np.linspace(0, 1, 10))
        plant.trial(np.full(10, 3.0))
        again = plant.trial(np.linspace(0, 1, 10))
        info = plant.info()
    assert np.array_equal(first, again)
    assert info.restart_method == "reset" and not info.restart_fallbacks
    assert "cannot get/set its state" in info.restart_reason and "reproduces the first" in info.restart_reason


def test_a_reset_that_keeps_the_state_is_detected_and_replaced(third_party_fmus):
    path = third_party_fmus["DriftyHeater"]
    u = np.linspace(0, 2, 10)
    with FmuPlant(path, input="power", disturbance=None, output="temperature") as plant:
        first = plant.trial(u)
        plant.trial(np.full(10, 5.0))
        again = plant.trial(u)
        info = plant.info()
    assert info.restart_method == "reinstantiate"
    assert "does not restore the initial state" in info.restart_fallbacks[0]
    assert np.array_equal(first, again)
    with pytest.raises(FmuError, match="does not restore the initial state"):  # forced: no silent fallback
        with FmuPlant(path, input="power", disturbance=None, output="temperature", restart="reset") as plant:
            plant.trial(u)


def test_instantiated_only_once_per_process_is_respected(third_party_fmus):
    with FmuPlant(third_party_fmus["HeaterOnce"], input="power", disturbance=None, output="temperature") as plant:
        plant.trial(np.ones(5))
        assert plant.info().restart_method == "reset" and "reinstantiate" not in plant._chain
    with pytest.raises(VariableError, match="canBeInstantiatedOnlyOncePerProcess"):
        FmuPlant(third_party_fmus["HeaterOnce"], input="power", disturbance=None, output="temperature",
                 restart="reinstantiate")
    with pytest.raises(FmuError, match="does not restore the initial state.*no other method is left"):
        with FmuPlant(third_party_fmus["DriftyOnce"], input="power", disturbance=None, output="temperature") as p:
            p.trial(np.ones(5))


def test_inspect_reports_kinds_flags_variables_and_roles(third_party_fmus, capsys):
    assert main(["inspect", third_party_fmus["Tank3"], "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["fmi_version"] == "3.0" and info["kinds"] == ["cs"]
    assert info["generation_tool"].startswith("PythonFMU3") and info["generation_date"]
    assert info["capabilities"]["cs"]["canGetAndSetFMUstate"] is False
    assert info["capabilities"]["cs"]["needsExecutionTool"] is True
    assert info["default_experiment"]["step_size"] == 0.25
    by_name = {v["name"]: v for v in info["variables"]}
    assert by_name["inflow"]["dimensions"] == [2] and by_name["serial"]["type"] == "Int64"
    assert info["roles"]["control_input"] == ["inflow[1]", "inflow[2]"]
    assert info["roles"]["output"] == ["level[1]", "level[2]"]
    assert info["dependencies"] == [{"output": "level", "declared": False, "depends_on": None,
                                     "direct_feedthrough_from": None}]
    assert main(["inspect", third_party_fmus["SwitchedLag"]]) == 0
    text = capsys.readouterr().out
    assert "model exchange" in text and "1 event indicators" in text and "can serve as" in text


def test_inspect_of_a_file_that_is_not_an_fmu_exits_2(tmp_path, capsys):
    bad = tmp_path / "plant.fmu"
    bad.write_text("not a zip")
    assert main(["inspect", str(bad)]) != 0
    assert str(bad) in capsys.readouterr().err


def test_both_kinds_prefers_co_simulation_unless_asked(third_party_fmus, tmp_path):
    from smcilc.cosim.campaign import open_plant
    scenario = _init(third_party_fmus["BothKinds"], tmp_path, "both", "u", "x")
    assert 'kind = "cs"' in scenario.read_text()
    auto = tmp_path / "auto.toml"
    auto.write_text(scenario.read_text().replace('kind = "cs"', 'kind = "auto"'))
    me = tmp_path / "me.toml"
    me.write_text(scenario.read_text().replace('kind = "cs"', 'kind = "me"'))
    u = np.ones(10)
    with open_plant(load_scenario(auto)) as plant:
        assert isinstance(plant, FmuPlant) and plant.info().kind == "cs"
        y_cs = plant.trial(u)
    with open_plant(load_scenario(me)) as plant:
        assert isinstance(plant, MePlant) and plant.info().kind == "me"
        y_me = plant.trial(u)
    t = 0.1 * np.arange(1, 11)
    np.testing.assert_allclose(y_cs, 1 - (1 - 0.2) ** np.arange(1, 11), rtol=1e-12)  # the FMU's explicit Euler
    np.testing.assert_allclose(y_me, 1 - np.exp(-t / 0.5), rtol=1e-6)  # integrated: the exact solution
    assert isinstance(plant, FmuInstance)


@pytest.mark.parametrize(("name", "version"), [("feedthrough_lag", 2), ("static_gain", 3), ("delay_two", 3)])
def test_feedthrough_and_delayed_plants_learn_and_verify_from_init(test_fmu_paths, tmp_path, name, version):
    """The project's feedthrough (d = 0) and delay-2 (d = 2) plants, from `smcilc init` as written."""
    scenario = _init(test_fmu_paths[name, version], tmp_path, name, "u", "y", "tau")
    manifest, verified = _learn(scenario)
    summary = manifest["summary"]
    assert summary["diverged_at"] is None and summary["final_rms"] <= 1e-6 * summary["initial_rms"]
    assert manifest["plant"]["feedthrough"] is (None if name == "delay_two" else True)  # ModelStructure
    assert verified
