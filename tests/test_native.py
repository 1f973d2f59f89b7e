"""The native trial loop against the ctypes loop: identical outputs, identical error reports, fallback."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.fmi.archive import FmuError
from smcilc.cosim.fmi.native import library_path, native_library, trial_loop_choice
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.cosim.summary import run_summary
from smcilc.fmus.build import compile_binary
from smcilc.fmus.generate import wrapper_name, write_source_fmu
from smcilc.fmus.spec import bundled_spec_paths, load_spec

# Faults patched into the bundled injection plant, triggered by the value of u at a sample.
_FAULTS = {
    "set": ("{P}Set{T}", 'if (vr[i] == VR_U && {V}[i] == 777.0) {{ core_log({L}, c, CORE_ERROR, '
            '"test fault: u = 777 refused"); return {P}Discard; }}'),
    "get": ("{P}Get{T}", 'if (inst->d.u[0] == 555.0) {{ core_log({L}, c, CORE_ERROR, "test fault: cannot read y '
            'after u = 555"); return {P}Error; }}'),
}
_STEP_FAULT = ('if (inst->d.u[0] > 1000.0) {{ core_log({L}, c, CORE_ERROR, "test fault: doStep with u = %g", '
               'inst->d.u[0]); return {P}Error; }}\n    if (inst->d.u[0] < -1000.0) {{ core_log({L}, c, CORE_WARNING, '
               '"test fault: '
               'large negative u = %g", inst->d.u[0]); return plant_step(&inst->d, communicationStepSize, {L}, c) == '
               'CORE_OK ? {P}Warning : {P}Error; }}\n')


def _patch(text: str, version: int) -> str:
    fmt = {"P": f"fmi{version}", "L": f"log_fmi{version}", "T": "Float64" if version == 3 else "Real",
           "V": "values" if version == 3 else "value"}
    for name, body in _FAULTS.values():
        start = text.index(name.format(**fmt) + "(")
        anchor = text.index("size_t i;\n", start) + len("size_t i;\n")
        loop = "    { size_t i; for (i = 0; i < nvr; i++) " + body.format(**fmt) + " }\n" if "vr[i]" in body else \
            "    " + body.format(**fmt) + "\n"
        text = text[:anchor] + loop + text[anchor:]
    anchor = text.index("(void)currentCommunicationPoint; (void)noSetFMUStatePriorToCurrentPoint;\n")
    anchor = text.index("\n", anchor) + 1
    return text[:anchor] + "    " + _STEP_FAULT.format(**fmt) + text[anchor:]


@pytest.fixture(scope="module")
def faulty_fmus(tmp_path_factory) -> dict[int, Path]:
    """The injection plant with faults: set inputs Discard at u = 777, doStep Error at u > 1000 and
    Warning at u < -1000, get output Error after u = 555."""
    spec = load_spec(bundled_spec_paths()["injection_molding"])
    out = {}
    for version in (2, 3):
        folder = tmp_path_factory.mktemp(f"faulty{version}")
        source = write_source_fmu(spec, version, folder / "src")
        wrapper = source / "sources" / wrapper_name(version)
        wrapper.write_text(_patch(wrapper.read_text(encoding="utf-8"), version), encoding="utf-8")
        compile_binary(source, spec.name, version)
        path = folder / "faulty.fmu"
        with zipfile.ZipFile(path, "w") as zf:
            for file in sorted(source.rglob("*")):
                if file.is_file():
                    zf.write(file, file.relative_to(source).as_posix())
        out[version] = path
    return out


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", ["gantry_x", "injection_molding", "positioning_stage"])
def test_native_and_ctypes_loops_give_identical_outputs(fmu_paths, name, version):
    rng = np.random.default_rng(7)
    u, tau = rng.standard_normal((2, 257))
    with FmuPlant(fmu_paths[name, version]) as native, FmuPlant(fmu_paths[name, version],
                                                                   trial_loop="ctypes") as ctypes_loop:
        assert native.trial_loop == "native" and ctypes_loop.trial_loop == "ctypes"
        for k in range(3):  # restarts in between
            a, b = native.trial(u * (k + 1), tau, k), ctypes_loop.trial(u * (k + 1), tau, k)
            assert a.tobytes() == b.tobytes()
            a, b = (p.trial(u, tau, k, sample="start") for p in (native, ctypes_loop))  # outputs before doStep
            assert a.tobytes() == b.tobytes()
        np.testing.assert_array_equal(native.trial(u[:5]), ctypes_loop.trial(u[:5]))  # another horizon
        assert native.info().trial_loop == "native" and ctypes_loop.info().trial_loop == "ctypes"


@pytest.mark.parametrize("at", ["end", "start"])
@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize(("sample", "value", "expected"), [
    (5, 777.0, r"trial 3, sample t=5: set inputs returned Discard; FMU log: .*test fault: u = 777 refused"),
    (7, 5000.0, r"trial 3, sample t=7: doStep returned Error; FMU log: .*test fault: doStep with u = 5000"),
    (3, 555.0, r"trial 3, sample t=3: get output returned Error; FMU log: .*cannot read y after u = 555"),
])
def test_native_and_ctypes_loops_report_the_same_failure(faulty_fmus, version, sample, value, expected, at):
    u = np.linspace(0.0, 1.0, 20)
    u[sample] = value
    u[1] = -2000.0  # a warning at sample 1 first: logged, the trial goes on
    reports = {}
    for loop in ("native", "ctypes"):
        with FmuPlant(faulty_fmus[version], trial_loop=loop) as plant:
            assert plant.trial_loop == loop
            with pytest.raises(FmuError) as err:
                plant.trial(u, k=3, sample=at)
            after = plant.trial(np.ones(20), k=4)  # the next trial restarts from the initial state
            reports[loop] = (str(err.value), list(plant.log), after.tobytes())
    message = reports["native"][0]
    assert re.search(expected, message), message
    assert message.startswith(str(faulty_fmus[version]))
    assert reports["native"] == reports["ctypes"]
    assert "[Warning] doStep returned Warning at trial 3, sample 1" in reports["native"][1]


@pytest.mark.parametrize("version", [2, 3])
def test_a_warning_does_not_stop_the_trial(faulty_fmus, fmu_paths, version):
    u = np.full(10, -2000.0)
    with FmuPlant(faulty_fmus[version]) as faulty, FmuPlant(fmu_paths["injection_molding", version]) as good:
        y = faulty.trial(u, k=0)
        np.testing.assert_array_equal(y, good.trial(u))
        warnings = [line for line in faulty.log if "returned Warning" in line]
    assert warnings == [f"[Warning] doStep returned Warning at trial 0, sample {t}" for t in range(10)]


def test_fallback_to_ctypes_without_a_compiler(fmu_paths, tmp_path, monkeypatch):
    monkeypatch.setenv("SMCILC_FMU_DIR", str(tmp_path))  # an empty cache: the library must be compiled
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    assert native_library()[0] is None and "not found" in native_library()[1]
    with FmuPlant(fmu_paths["gantry_x", 2]) as plant:
        assert plant.trial_loop == "ctypes"
        assert plant.info().trial_loop_note.startswith("native loop unavailable (C compiler")
        assert plant.trial(np.ones(11)).shape == (11,)
    with pytest.raises(FmuError, match="trial_loop 'native' requested, but the native loop is unavailable"):
        FmuPlant(fmu_paths["gantry_x", 2], trial_loop="native")
    assert not library_path().exists()


def test_library_is_cached_by_hash(tmp_path, monkeypatch):
    monkeypatch.setenv("SMCILC_FMU_DIR", str(tmp_path))
    lib, why = native_library()
    assert lib is not None and why == ""
    path = library_path()
    assert path.parent == tmp_path / "native" and re.fullmatch(r"smcilc_trial_loop-[0-9a-f]{16}\.so", path.name)
    stamp = path.stat().st_mtime_ns
    assert native_library()[0] is lib and path.stat().st_mtime_ns == stamp  # loaded once, never rebuilt


def test_trial_loop_choice(monkeypatch):
    assert trial_loop_choice("ctypes") == "ctypes"
    monkeypatch.setenv("SMCILC_TRIAL_LOOP", "fast")
    with pytest.raises(ValueError, match="SMCILC_TRIAL_LOOP: expected one of auto, native, ctypes, found 'fast'"):
        trial_loop_choice()
    with pytest.raises(ValueError, match="trial_loop: expected one of"):
        trial_loop_choice("c")


def test_manifest_and_run_summary_name_the_loop():
    result = run_campaign(load_scenario(bundled_scenarios()["gantry_nominal_p"]).replace(trials=3))
    assert result.manifest["plant"]["trial_loop"] == "native"
    text = run_summary(result)
    assert "trial loop native" in text
    assert "lifted model: toeplitz H of 88 B (linear and time invariant: Markov parameters from one impulse)" \
        in text
