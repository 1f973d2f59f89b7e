"""SSP parameter sets in (issue 24, item 3): ``[plant] parameters = "set.ssv"`` or an ``.ssp`` package.

The files are written by the tests: SSV parameter sets by hand, SSP packages as zips holding a bundled
plant's FMU, its parameter sets and ``SystemStructure.ssd``.  The values must act exactly as the same
``start_values`` do, the manifest must record the file's sha256, and the campaign identity must change with
the file's content; every bad file or parameter is exit 2 with one line naming the file and the parameter.
"""

from __future__ import annotations

import hashlib
import zipfile

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.checkpoint import scenario_key
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.description import read_description
from smcilc.cosim.fmi.ssp import ParameterSet, ParameterSetError, SspParameter, parameter_values, read_parameter_set
from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.scenario import ScenarioError, load_scenario

SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"


def ssv(parameters: str, name: str = "set") -> str:
    """An SSV parameter set; ``parameters`` holds the ``ssv:Parameter`` elements."""
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet xmlns:ssv="{SSV}" version="1.0" '
            f'name="{name}">\n  <ssv:Parameters>\n{parameters}  </ssv:Parameters>\n</ssv:ParameterSet>\n')


def real(name: str, value, unit: str | None = None) -> str:
    unit_attr = f' unit="{unit}"' if unit else ""
    return f'    <ssv:Parameter name="{name}"><ssv:Real value="{value}"{unit_attr}/></ssv:Parameter>\n'


def ssd(component_bindings: str = "", system_bindings: str = "", components: str | None = None) -> str:
    """SystemStructure.ssd with one component ``plant`` (resources/plant.fmu) unless ``components`` is given."""
    if components is None:
        components = (f'      <ssd:Component name="plant" source="resources/plant.fmu" '
                      f'type="application/x-fmu-sharedlibrary">{component_bindings}</ssd:Component>\n')
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription xmlns:ssd="{SSD}" '
            f'xmlns:ssv="{SSV}" version="1.0" name="loop">\n  <ssd:System name="loop">{system_bindings}\n'
            f"    <ssd:Elements>\n{components}    </ssd:Elements>\n  </ssd:System>\n"
            "</ssd:SystemStructureDescription>\n")


def package(path, fmu: str, entries: dict[str, str]):
    with zipfile.ZipFile(path, "w") as zf:
        zf.write(fmu, "resources/plant.fmu")
        for name, text in entries.items():
            zf.writestr(name, text)
    return path


def scenario(tmp_path, plant: str, name: str = "ssp") -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\ntrials = 2\nhorizon = 30\n[plant]\n{plant}\n'
                    '[reference]\nkind = "paper_injection"\n[law]\nkind = "p"\n')
    return str(path)


def campaign(path: str):
    return run_campaign(load_scenario(path), in_process=True)


@pytest.fixture(scope="module")
def with_start_values(tmp_path_factory):
    """The reference campaign: x0[1] = 60 given as a start value (no parameter set)."""
    tmp = tmp_path_factory.mktemp("start-values")
    return campaign(scenario(tmp, 'bundled = "injection_molding"\nstart_values = { "x0[1]" = 60.0 }'))


def test_ssv_values_are_start_values_and_the_manifest_records_the_file(tmp_path, with_start_values):
    (tmp_path / "set.ssv").write_text(ssv(real("x0[1]", 60.0)))
    result = campaign(scenario(tmp_path, 'bundled = "injection_molding"\nparameters = "set.ssv"'))
    np.testing.assert_array_equal(result.signals["y"], with_start_values.signals["y"])
    record = result.manifest["plant"]["parameters"]
    assert record["sha256"] == hashlib.sha256((tmp_path / "set.ssv").read_bytes()).hexdigest()
    assert (record["file"], record["applied"], record["overridden_by_start_values"]) == (
        str(tmp_path / "set.ssv"), ["x0[1]"], [])
    default = campaign(scenario(tmp_path, 'bundled = "injection_molding"', name="default"))
    assert not np.array_equal(default.signals["y"], result.signals["y"])  # the parameter made a difference
    # start_values win over the parameter set, and the manifest says so
    (tmp_path / "other.ssv").write_text(ssv(real("x0[1]", -5.0)))
    both = campaign(scenario(tmp_path, 'bundled = "injection_molding"\nparameters = "other.ssv"\n'
                                       'start_values = { "x0[1]" = 60.0 }', name="both"))
    np.testing.assert_array_equal(both.signals["y"], with_start_values.signals["y"])
    assert both.manifest["plant"]["parameters"]["overridden_by_start_values"] == ["x0[1]"]


def test_campaign_identity_includes_the_parameter_file_content(tmp_path):
    (tmp_path / "set.ssv").write_text(ssv(real("x0[1]", 60.0)))
    path = scenario(tmp_path, 'bundled = "injection_molding"\nparameters = "set.ssv"')
    before = (scenario_key(load_scenario(path), True), campaign_identity(load_scenario(path)).digest)
    (tmp_path / "set.ssv").write_text(ssv(real("x0[1]", 61.0)))  # same file name, other content
    after = (scenario_key(load_scenario(path), True), campaign_identity(load_scenario(path)).digest)
    assert before[0] != after[0] and before[1] != after[1]
    assert campaign_identity(load_scenario(path)).keys["plant"]["parameters"] == {
        "file": "set.ssv", "sha256": hashlib.sha256((tmp_path / "set.ssv").read_bytes()).hexdigest()}


def test_ssp_package_brings_the_fmu_and_its_parameter_sets(tmp_path, fmu_paths, with_start_values):
    fmu = fmu_paths["injection_molding", 2]
    binding = '<ssd:ParameterBindings><ssd:ParameterBinding source="resources/plant.ssv"/></ssd:ParameterBindings>'
    # a system-level inline binding for the component, overridden by the component's own file
    inline = (f'<ssd:ParameterBindings><ssd:ParameterBinding prefix="plant."><ssd:ParameterValues>'
              f'{ssv(real("x0[1]", -1.0) + real("x0[2]", 0.0)).split("?>", 1)[1]}</ssd:ParameterValues>'
              "</ssd:ParameterBinding></ssd:ParameterBindings>")
    path = package(tmp_path / "loop.ssp", fmu, {"SystemStructure.ssd": ssd(binding, inline),
                                                "resources/plant.ssv": ssv(real("x0[1]", 60.0))})
    result = campaign(scenario(tmp_path, 'parameters = "loop.ssp"'))
    np.testing.assert_array_equal(result.signals["y"], with_start_values.signals["y"])
    record = result.manifest["plant"]["parameters"]
    assert (record["component"], record["fmu"], record["applied"]) == ("plant", "resources/plant.fmu",
                                                                      ["x0[1]", "x0[2]"])
    assert record["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert result.manifest["plant"]["sha256"] == hashlib.sha256(open(fmu, "rb").read()).hexdigest()
    names = [p.name for p in read_parameter_set(path).parameters]
    assert names == ["x0[1]", "x0[2]", "x0[1]"]  # system binding first, the component's last (it wins)


def _desc(path):
    return read_description(path)


def _one(desc, source: str, name: str, kind: str, value, unit=None):
    return parameter_values(desc, ParameterSet(path=source, sha256="", parameters=(
        SspParameter(name, kind, value, unit, source),)))


def test_parameters_are_checked_against_the_model_description(array_fmu, fmu_paths):
    desc = _desc(array_fmu)
    good = {"i8": ("Int8", -5), "u64": ("UInt64", 2**63), "flag": ("Boolean", False), "label": ("String", "x"),
            "mode": ("Enumeration", "hold"), "blob": ("Binary", "0a0b"), "f32": ("Float32", 0.25),
            "nx": ("UInt64", 2), "i32": ("Integer", 7)}
    for name, (kind, value) in good.items():
        assert _one(desc, "set.ssv", name, kind, value) == {name: value}
    bad = {
        ("nope", "Real", 1.0): "set.ssv: parameter 'nope': no such variable in",
        ("i8", "Int8", 300): "set.ssv: parameter 'i8': 'i8' is Int8: expected an integer in [-128, 127]",
        ("i8", "Real", 3.0): "set.ssv: parameter 'i8': the file gives type Real, array_plant",
        ("flag", "Integer", 1): "declares 'flag' as Boolean",
        ("mode", "Enumeration", "fast"): "set.ssv: parameter 'mode': 'mode' is an enumeration: expected one of off",
        ("y", "Real", 1.0): "set.ssv: parameter 'y': 'y' is an array",
        ("A", "Real", 1.0): "set.ssv: parameter 'A': 'A' is an array",
    }
    for (name, kind, value), message in bad.items():
        with pytest.raises(ParameterSetError) as info:
            _one(desc, "set.ssv", name, kind, value)
        assert message in str(info.value) and "\n" not in str(info.value), str(info.value)
    stage = _desc(fmu_paths["positioning_stage", 2])
    assert _one(stage, "s.ssv", "mass", "Real", 0.7, "kg") == {"mass": 0.7}
    with pytest.raises(ParameterSetError, match=r"s.ssv: parameter 'mass': unit 'g' in the file, 'kg' in"):
        _one(stage, "s.ssv", "mass", "Real", 700.0, "g")
    with pytest.raises(ParameterSetError, match=r"s.ssv: parameter 'y': 'y' \(output, continuous, initial "
                                                r"calculated\) cannot be set"):
        _one(stage, "s.ssv", "y", "Real", 1.0)


def _exit_2(argv, capsys, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(n in err for n in needles), err
    return err


def test_bad_parameter_sets_exit_2_with_one_line(tmp_path, fmu_paths, capsys):
    fmu = fmu_paths["injection_molding", 2]
    good_ssv = ssv(real("x0[1]", 60.0))
    files = {
        "unknown.ssv": (ssv(real("pressure0", 1.0)), "unknown.ssv: parameter 'pressure0': no such variable"),
        "wrong_type.ssv": (ssv('    <ssv:Parameter name="x0[1]"><ssv:Integer value="60"/></ssv:Parameter>\n'),
                           "wrong_type.ssv: parameter 'x0[1]': the file gives type Integer"),
        "not_a_number.ssv": (ssv(real("x0[1]", "sixty")), "not_a_number.ssv: parameter 'x0[1]': Real value 'sixty'"),
        "truncated.ssv": (good_ssv[: len(good_ssv) // 2], "truncated.ssv: not well-formed XML"),
        "no_value.ssv": (ssv('    <ssv:Parameter name="x0[1]"/>\n'), "no_value.ssv: parameter 'x0[1]': expected one"),
        "other_root.ssv": ('<?xml version="1.0"?>\n<ParameterSet/>\n', "other_root.ssv: root element"),
    }
    for name, (text, _) in files.items():
        (tmp_path / name).write_text(text)
    for name, (_, message) in files.items():
        path = scenario(tmp_path, f'bundled = "injection_molding"\nparameters = "{name}"', name=name[:-4])
        _exit_2(["run", path, "--in-process", "--out", str(tmp_path / "out")], capsys, message)
    assert not (tmp_path / "out").exists()
    binding = '<ssd:ParameterBindings><ssd:ParameterBinding source="resources/plant.ssv"/></ssd:ParameterBindings>'
    good = package(tmp_path / "good.ssp", fmu, {"SystemStructure.ssd": ssd(binding),
                                                "resources/plant.ssv": good_ssv})
    (tmp_path / "truncated.ssp").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    mapping = binding.replace("/></ssd:ParameterBindings>",
                              '><ssd:ParameterMapping source="resources/m.ssm"/></ssd:ParameterBinding>'
                              "</ssd:ParameterBindings>")
    packages = {
        "truncated.ssp": "truncated.ssp: not a readable SSP package (zip) archive",
        "mapping.ssp": ({"SystemStructure.ssd": ssd(mapping), "resources/plant.ssv": good_ssv},
                        "a ParameterBinding with a ParameterMapping (.ssm) is not supported"),
        "no_set.ssp": ({"SystemStructure.ssd": ssd(binding)}, "no_set.ssp: no 'resources/plant.ssv' in the package"),
        "two.ssp": ({"SystemStructure.ssd": ssd(components=''.join(
            f'      <ssd:Component name="{c}" source="resources/plant.fmu"/>\n' for c in ("a", "b")))},
            "two.ssp: the package has 2 FMU components (a, b); name one with [plant] component"),
        "outside.ssp": ({"SystemStructure.ssd": ssd(binding.replace("resources/plant.ssv", "../plant.ssv"))},
                        "source '../plant.ssv' points outside the package"),
        "no_ssd.ssp": ({"resources/plant.ssv": good_ssv}, "no_ssd.ssp: archive has no SystemStructure.ssd"),
    }
    for name, spec in packages.items():
        if isinstance(spec, tuple):
            package(tmp_path / name, fmu, spec[0])
        message = spec[1] if isinstance(spec, tuple) else spec
        path = scenario(tmp_path, f'parameters = "{name}"', name=name[:-4])
        _exit_2(["run", path, "--in-process", "--out", str(tmp_path / "out")], capsys, message, "plant.parameters")
    _exit_2(["run", scenario(tmp_path, 'parameters = "two.ssp"\ncomponent = "c"', name="c"), "--in-process"],
            capsys, "no FMU component 'c'; components: a, b")
    for plant, message in ((f'fmu = "{fmu}"\nparameters = "good.ssp"', "give no 'bundled' or 'fmu' with it"),
                           ('bundled = "injection_molding"\nparameters = "set.txt"', "file not found"),
                           ('bundled = "injection_molding"\ncomponent = "plant"', "only with parameters")):
        with pytest.raises(ScenarioError, match=message):
            load_scenario(scenario(tmp_path, plant, name="load"))
