"""FMI 3 arrays, structural parameters and start values of every FMI 3 type, on the project's array plant."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcilc.cosim.api import verify
from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.description import read_description
from smcilc.cosim.fmi.plant import FmuError, FmuPlant
from smcilc.cosim.fmi.variables import VariableError, start_settings
from smcilc.cosim.scenario import load_scenario

A3 = np.array([[0.5, 0.1, 0.0], [0.0, 0.6, 0.2], [0.1, 0.0, 0.7]])
B3 = np.array([[1.0, 0.3], [0.0, 0.5], [0.2, 0.0]])
C3 = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]])


def _reference(A, B, C, x0, u, tau, row):
    x, out = np.array(x0, dtype=float), []
    for t in range(u.size):
        x = A @ x + B @ np.array([u[t], tau[t]])
        out.append((C @ x)[row])
    return np.array(out)


@pytest.mark.parametrize("output", ["y[1]", "y[2]"])
def test_structural_parameter_resizes_the_arrays(array_fmu, output):
    x0 = [0.1, -0.2, 0.3]
    starts = {"nx": 3, "A": A3.tolist(), "B": B3.tolist(), "C": C3.tolist(), "x0": x0}
    rng = np.random.default_rng(4)
    u, tau = rng.standard_normal((2, 15))
    with FmuPlant(array_fmu, input="u[1]", disturbance="u[2]", output=output, start_values=starts) as plant:
        y = plant.trial(u, tau)
        again = plant.trial(u, tau)
        info = plant.info()
        assert plant._fmu.getUInt64([1]) == [3]
    np.testing.assert_allclose(y, _reference(A3, B3, C3, x0, u, tau, int(output[2]) - 1), rtol=1e-13, atol=1e-15)
    assert np.array_equal(y, again) and info.restart_method == "snapshot"
    assert info.feedthrough is False and info.output_dependencies == ("x",)  # declared: y depends on x only
    assert info.trial_loop == "ctypes" and "array" in info.trial_loop_note


def test_start_values_of_every_fmi3_type_reach_the_fmu(array_fmu):
    starts = {"f32": 0.25, "i8": -128, "u8": 255, "i16": -32768, "u16": 65535, "i32": -(2**31), "u32": 2**32 - 1,
              "i64": -(2**63), "u64": 2**64 - 1, "flag": False, "label": "tuned", "blob": "0a1bff", "mode": "hold"}
    with FmuPlant(array_fmu, input="u[1]", disturbance=None, output="y[1]", start_values=starts) as plant:
        plant.trial(np.ones(3))
        f, vr = plant._fmu, {v.name: v.value_reference for v in plant.description.variables}
        got = {"f32": f.getFloat32([vr["f32"]]), "i8": f.getInt8([vr["i8"]]), "u8": f.getUInt8([vr["u8"]]),
               "i16": f.getInt16([vr["i16"]]), "u16": f.getUInt16([vr["u16"]]), "i32": f.getInt32([vr["i32"]]),
               "u32": f.getUInt32([vr["u32"]]), "i64": f.getInt64([vr["i64"]]), "u64": f.getUInt64([vr["u64"]]),
               "flag": f.getBoolean([vr["flag"]]), "label": f.getString([vr["label"]])}
        assert f.getBinary([vr["blob"]]) == [bytes.fromhex("0a1bff")] and f.getInt64([vr["mode"]]) == [2]
    assert got == {k: [v] for k, v in starts.items() if k not in ("blob", "mode")}


@pytest.mark.parametrize(("starts", "key", "phrase"), [
    ({"nx": 3, "A": [[0.5, 0.0], [0.0, 0.5]]}, 'plant.start_values."A"', "has shape (3, 3)"),
    ({"A": [0.5, 0.1, 0.0, 0.6]}, 'plant.start_values."A"', "has shape (2, 2)"),
    ({"i8": 128}, 'plant.start_values."i8"', "Int8: expected an integer in [-128, 127]"),
    ({"u16": -1}, 'plant.start_values."u16"', "UInt16"),
    ({"mode": "fast"}, 'plant.start_values."mode"', "off (0), track (1), hold (2)"),
    ({"mode": 7}, 'plant.start_values."mode"', "enumeration"),
    ({"blob": "xyz"}, 'plant.start_values."blob"', "hex string"),
    ({"nx": -1}, 'plant.start_values."nx"', "UInt64"),
    ({"f32": "big"}, 'plant.start_values."f32"', "Float32: expected a finite number"),
])
def test_bad_array_or_typed_start_value_names_the_key(array_fmu, starts, key, phrase):
    with pytest.raises(VariableError) as err:
        FmuPlant(array_fmu, input="u[1]", disturbance=None, output="y[1]", start_values=starts).close()
    assert f"key '{key}'" in str(err.value) and phrase in str(err.value), str(err.value)


def test_structural_value_the_fmu_refuses_is_a_plant_error_with_its_log(array_fmu):
    with pytest.raises(FmuError, match="configuration mode failed.*nx must be 1..8"):
        FmuPlant(array_fmu, input="u[1]", disturbance=None, output="y[1]", start_values={"nx": 9}).close()


def test_array_output_without_an_index_lists_the_elements(array_fmu):
    with pytest.raises(VariableError, match=r"'y' is an array of shape \(2,\); name one element, e.g. 'y\[1\]'"):
        FmuPlant(array_fmu, input="u[1]", disturbance=None, output="y").close()


def test_inspect_and_init_run_verify_on_the_array_plant(array_fmu, tmp_path, capsys):
    assert main(["inspect", array_fmu, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    by_name = {v["name"]: v for v in info["variables"]}
    assert by_name["A"]["dimensions"] == ["nx", "nx"] and by_name["nx"]["causality"] == "structuralParameter"
    assert info["dependencies"] == [{"output": "y", "declared": True, "depends_on": ["x"],
                                     "direct_feedthrough_from": []}]
    assert info["roles"]["control_input"] == ["u[1]", "u[2]"] and info["roles"]["local_output"] == ["x[1]", "x[2]"]
    scenario = tmp_path / "array.toml"
    assert main(["init", array_fmu, "--input", "u[1]", "--disturbance", "u[2]", "--output", "y[1]",
                 "--out", str(scenario)]) == 0
    result = run_campaign(load_scenario(scenario), in_process=True)  # smcilc run's campaign, without its worker
    summary = result.manifest["summary"]
    assert summary["final_rms"] <= 1e-6 * summary["initial_rms"]
    assert verify(result).passed  # smcilc verify's exit status 0, on the campaign that ran


def test_fmi2_enumeration_start_value_by_item_name(tmp_path):
    """FMI 2 enumerations are set through fmi2SetInteger: accept an item name or value, refuse others."""
    (tmp_path / "modelDescription.xml").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{g}">\n'
        '<CoSimulation modelIdentifier="m"/>\n<TypeDefinitions><SimpleType name="Gear"><Enumeration>'
        '<Item name="low" value="1"/><Item name="high" value="2"/></Enumeration></SimpleType></TypeDefinitions>\n'
        '<ModelVariables>\n<ScalarVariable name="gear" valueReference="0" causality="parameter" '
        'variability="fixed"><Enumeration declaredType="Gear" start="1"/></ScalarVariable>\n'
        '<ScalarVariable name="y" valueReference="1" causality="output"><Real/></ScalarVariable>\n'
        '</ModelVariables>\n<ModelStructure><Outputs><Unknown index="2"/></Outputs></ModelStructure>\n'
        '</fmiModelDescription>\n', encoding="utf-8")
    desc = read_description(tmp_path)
    settings = start_settings(desc, {"gear": "high"})
    assert [(v.name, values) for v, values in settings.instantiated] == [("gear", [2])]
    assert start_settings(desc, {"gear": 1}).instantiated[0][1] == [1]
    with pytest.raises(VariableError, match="expected one of low \\(1\\), high \\(2\\), found 'reverse'"):
        start_settings(desc, {"gear": "reverse"})
