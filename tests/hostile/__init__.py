"""Builders for the hostile-input corpus: a faulty FMU compiled from C here, archives patched from it."""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path

import fmpy

HERE = Path(__file__).parent
HEADERS = Path(fmpy.__file__).parent / "c-code"

# fault codes of faulty_fmu.c
FAULTS = {"none": 0, "segfault": 1, "abort": 2, "exit0": 3, "exit3": 4, "hang": 5, "leak": 6, "error": 7,
          "nan": 8, "fatal": 9, "stack_overflow": 10, "sigkill": 11, "chatty": 12, "close_fds": 13, "garbage": 14,
          "slow": 15, "warning": 16, "spin": 17, "inf": 18, "discard": 19, "control": 20}

# (name, causality, start) in value-reference order
VARIABLES = (("u", "input", 0.0), ("tau", "input", 0.0), ("y", "output", 0.0), ("a", "parameter", 0.5),
             ("fault", "parameter", 0.0), ("fault_step", "parameter", -2.0), ("fault_after", "parameter", 0.0),
             ("fault_seconds", "parameter", 0.0))


def model_description(identifier: str = "faulty") -> str:
    """modelDescription.xml of the faulty FMU."""
    rows = []
    for vr, (name, causality, start) in enumerate(VARIABLES):
        kind = ('variability="fixed" initial="exact"' if causality == "parameter" else
                'variability="continuous"' + (' initial="exact"' if causality == "output" else ""))
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}" {kind}>'
                    f'<Real start="{start}"/></ScalarVariable>')
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiModelDescription fmiVersion="2.0" modelName="faulty" '
            'guid="{f4a1c7e0-0000-4000-8000-000000000010}" generationTool="smcilc tests">\n'
            f'  <CoSimulation modelIdentifier="{identifier}" canGetAndSetFMUstate="true"/>\n'
            '  <DefaultExperiment startTime="0" stepSize="1"/>\n'
            '  <ModelVariables>\n' + "\n".join(rows) + '\n  </ModelVariables>\n'
            '  <ModelStructure><Outputs><Unknown index="3"/></Outputs></ModelStructure>\n'
            '</fmiModelDescription>\n')


def compile_faulty(out: Path, name: str = "faulty", defines: dict[str, int] | None = None) -> Path:
    """Compile ``faulty_fmu.c`` into a shared library ``out/<name>.so``."""
    out.mkdir(parents=True, exist_ok=True)
    library = out / f"{name}{fmpy.sharedLibraryExtension}"
    flags = [f"-D{k}={v}" for k, v in (defines or {}).items()]
    subprocess.run([os.environ.get("CC", "cc"), "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-fPIC", "-shared",
                    "-I", str(HEADERS), *flags, str(HERE / "faulty_fmu.c"), "-o", str(library)],
                   check=True, capture_output=True, text=True)
    return library


def pack_fmu(path: Path, entries: dict[str, bytes], compression=zipfile.ZIP_DEFLATED) -> Path:
    """Write an FMU (zip) with the given entries."""
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return path


def faulty_entries(library: Path, identifier: str = "faulty", description: str | None = None) -> dict[str, bytes]:
    """Archive entries of the faulty FMU: model description and the binary for this platform."""
    text = description if description is not None else model_description(identifier)
    return {"modelDescription.xml": text.encode(),
            f"binaries/{fmpy.platform}/{identifier}{fmpy.sharedLibraryExtension}": library.read_bytes()}


def scenario_text(fmu: Path, fault: str = "none", step: int = 2, after: int = 0, trials: int = 3, horizon: int = 5,
                  extra_plant: str = "", seconds: float = 0.0, law: str = 'kind = "p"\ngamma = 0.5') -> str:
    """A scenario running the faulty FMU; the fault fires at ``step`` the ``after + 1``-th time it is reached.

    Opening runs 2 probe trials (the restart check) and identification 13 more (3 relative-degree probes, then
    10 for a Toeplitz H of this linear plant), then the stepping self-check steps a second instance once (the
    count is process-wide), so ``after = 16 + k`` faults in campaign trial ``k`` (without an observer).
    """
    return (f"trials = {trials}\nhorizon = {horizon}\n[plant]\nfmu = \"{fmu}\"\ndisturbance = \"tau\"\n"
            f"start_values = {{ fault = {FAULTS[fault]}, fault_step = {step}, fault_after = {after}, "
            f"fault_seconds = {seconds} }}\n{extra_plant}\n"
            "[reference]\nkind = \"expression\"\nexpression = \"1 + 0 * t\"\n"
            f"[law]\n{law}\n")
