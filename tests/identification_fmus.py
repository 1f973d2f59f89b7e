"""The FMUs of the identification tests (issue 19), built once per session by ``conftest.identification_fmus``.

- made by **pythonfmu** (FMI 2.0 co-simulation) and **pythonfmu3** (FMI 3.0) from ``tests/fmu_sources``:
  ``OffsetMap`` (a static map, offset / gain = 4.4e4, declared range), ``PressureActuator`` (FMI 3, input with a
  declared nominal of 1e4 Pa, an internal variable-step solver), ``LateLag`` (response 13 samples late),
  ``ConstantOutput``, ``PerturbingRead`` (a read between setting the input and the step changes the trajectory)
  and ``PerturbingReadNoFeedthrough``, the same FMU whose model description declares that the output depends on
  no input directly (``dependencies=""``, patched into the archive as an exporter would write it);
- ``RollbackLag2`` / ``RollbackLag3``: neither pythonfmu 0.7 nor pythonfmu3 0.3 passes
  ``noSetFMUStatePriorToCurrentPoint`` to the Python ``do_step`` (their wrappers call ``do_step(t, h)``), so
  this one is the project's generated C source of ``tests/data/rollback_lag.toml`` (FMI 2.0 and 3.0, with state
  get/set) with its doStep patched the way the C++ export of the issue behaves: stepped with the flag false, every
  step starts again from the last committed state (committed by a step with the flag true, initialisation or a
  state restore).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from smcilc.fmus.build import compile_binary, zip_dir
from smcilc.fmus.generate import write_source_fmu
from smcilc.fmus.spec import load_spec

HERE = Path(__file__).parent
SOURCES = HERE / "fmu_sources"
ROLLBACK_SPEC = HERE / "data" / "rollback_lag.toml"
PYTHON_FMUS = {"OffsetMap": 2, "PressureActuator": 3, "LateLag": 2, "ConstantOutput": 2, "PerturbingRead": 2}

# (text in the generated C wrapper, replacement) for the rollback bug, FMI version -> list
_COMMIT = "    memcpy(inst->committed, inst->d.x, sizeof inst->committed);\n"
_RESTART = "    if (!noSetFMUStatePriorToCurrentPoint) memcpy(inst->d.x, inst->committed, sizeof inst->committed);\n"
_PATCHES = {
    2: [("typedef struct {\n    PlantData d;\n", "typedef struct {\n    PlantData d;\n    double committed[NX];\n"),
        ("    plant_start(&inst->d, inst->d.start_time);\n    inst->d.mode = MODE_STEP;\n",
         "    plant_start(&inst->d, inst->d.start_time);\n    inst->d.mode = MODE_STEP;\n" + _COMMIT),
        ("    ((Instance *)c)->d = *(PlantData *)state;\n",
         "    { Instance *inst = (Instance *)c; inst->d = *(PlantData *)state;\n" + _COMMIT + "    }\n"),
        ("    return plant_step(&inst->d, communicationStepSize, log_fmi2, c) == CORE_OK ? fmi2OK : fmi2Error;\n",
         _RESTART + "    if (plant_step(&inst->d, communicationStepSize, log_fmi2, c) != CORE_OK) return fmi2Error;\n"
         "    if (noSetFMUStatePriorToCurrentPoint)\n" + _COMMIT + "    return fmi2OK;\n")],
    3: [("typedef struct {\n    PlantData d;\n", "typedef struct {\n    PlantData d;\n    double committed[NX];\n"),
        ("    plant_start(&inst->d, inst->d.start_time);\n    inst->d.mode = MODE_STEP;\n",
         "    plant_start(&inst->d, inst->d.start_time);\n    inst->d.mode = MODE_STEP;\n" + _COMMIT),
        ("    ((Instance *)c)->d = *(PlantData *)state;\n",
         "    { Instance *inst = (Instance *)c; inst->d = *(PlantData *)state;\n" + _COMMIT + "    }\n"),
        ("    rc = plant_step(&inst->d, communicationStepSize, log_fmi3, c);\n",
         _RESTART + "    rc = plant_step(&inst->d, communicationStepSize, log_fmi3, c);\n"
         "    if (rc == CORE_OK && noSetFMUStatePriorToCurrentPoint)\n" + _COMMIT)],
}


def build_rollback_fmu(version: int, out: Path) -> Path:
    """The rollback test FMU for FMI ``version`` (module docstring), as ``out/RollbackLag<version>.fmu``."""
    spec = load_spec(ROLLBACK_SPEC)
    source = write_source_fmu(spec, version, out / f"rollback-src-{version}")
    wrapper = source / "sources" / f"fmi{version}_plant.c"
    text = wrapper.read_text()
    for old, new in _PATCHES[version]:
        assert text.count(old) == 1, f"the FMI {version} template changed: {old.strip()[:60]!r} not found once"
        text = text.replace(old, new)
    wrapper.write_text(text)
    compile_binary(source, spec.name, version)
    path = out / f"RollbackLag{version}.fmu"
    zip_dir(source, path)
    return path


def build_all(out: Path) -> dict[str, str]:
    """Every FMU of the module docstring, by name."""
    from pythonfmu.builder import FmuBuilder as Builder2
    from pythonfmu3.builder import FmuBuilder as Builder3

    paths = {}
    for name, version in PYTHON_FMUS.items():
        builder = Builder2 if version == 2 else Builder3
        paths[name] = str(builder.build_FMU(SOURCES / f"{name}.py", dest=out / f"{name}.fmu"))
    paths["PerturbingReadNoFeedthrough"] = str(declare_no_feedthrough(Path(paths["PerturbingRead"]),
                                                                      out / "PerturbingReadNoFeedthrough.fmu"))
    for version in (2, 3):
        paths[f"RollbackLag{version}"] = str(build_rollback_fmu(version, out))
    return paths


def declare_no_feedthrough(fmu: Path, path: Path) -> Path:
    """A copy of an FMI 2 ``fmu`` whose outputs declare ``dependencies=""`` (no direct dependency on an input)."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert text.count('<Unknown index="2"/>') == 1
                data = text.replace('<Unknown index="2"/>', '<Unknown index="2" dependencies=""/>').encode()
            dst.writestr(item, data)
    return path
