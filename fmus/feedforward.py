"""The feedforward FMU: a learned input played back at zero-order hold (FMI 2.0 or 3.0 co-simulation).

Built from the project's own C templates by the same builder as the bundled plants
(:func:`smcilc.fmus.build.package_fmu`): the plant wrappers ``fmi2_plant.c`` / ``fmi3_plant.c``
around ``templates/feedforward_core.h`` (installed as the source FMU's ``plant_core.h``).  The
table is not compiled in: it lives in the FMU's resources as ``resources/feedforward.txt``, a
Modelica CombiTimeTable text file (:func:`table_text`, the same file ``smcilc export --format
modelica`` writes), read when the FMU is instantiated.  Output ``j`` is column ``j + 1`` of the row
whose sample has started: row ``i`` from ``time[i]`` until ``time[i + 1]``, the last row held
after the table ends (Modelica's ``ConstantSegments`` with ``HoldLastPoint``).

One output per table column, so a multi-input feedforward is one table of ``1 + m`` columns and
an FMU with ``m`` outputs (value references ``0 .. m-1``).  Validation: fmpy's schema check of the
model description, then a simulation at the sample time whose outputs must equal the table
exactly (bit for bit) at every sample, and the last row one sample past the end.
"""

from __future__ import annotations

import hashlib
import math
import re
import shutil
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import fmpy
import numpy as np
from fmpy.validation import validate_fmu

from smcilc.fmus.build import package_fmu
from smcilc.fmus.generate import (
    FMI_VERSIONS,
    TEMPLATE_DIR,
    build_description,
    copy_fmi_headers,
    template_files,
    wrapper_name,
)

MODEL_IDENTIFIER = "smcilc_feedforward"
TABLE_FILE = "feedforward.txt"
CORE = "feedforward_core.h"
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def identifier(name: str) -> str:
    """``name`` made a Modelica/C identifier: other characters become ``_`` (``u[1]`` -> ``u_1_``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return out if _IDENTIFIER.fullmatch(out) else f"_{out}"


@dataclass(frozen=True)
class FeedforwardTable:
    """Input samples on their time axis: row ``i`` is played from ``time[i]`` to ``time[i + 1]``.

    Attributes
    ----------
    name : str
        Table name (an identifier): ``double <name>(N, 1 + m)`` in the text file, the matrix of a
        ``.mat`` file, the ``tableName`` of a CombiTimeTable.
    time : ndarray, shape (N,)
        Sample instants ``t0 + i h``.
    values : ndarray, shape (N, m)
        One column per input.
    columns : tuple of str
        Names of the value columns (identifiers): the FMU's outputs.
    sample_time : float
        ``h``.
    comments : tuple of str
        Lines written as ``# ...`` comments after ``#1`` (provenance).
    """

    name: str
    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    sample_time: float
    comments: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        time = np.asarray(self.time, dtype=float)
        values = np.asarray(self.values, dtype=float)
        if values.ndim == 1:
            values = values[:, None]
        h = float(self.sample_time)
        for text in (self.name, *self.columns):
            if not _IDENTIFIER.fullmatch(text):
                raise ValueError(f"feedforward table: {text!r} is not an identifier")
        if time.ndim != 1 or time.size < 1 or values.shape != (time.size, len(self.columns)):
            raise ValueError(f"feedforward table: expected time (N,) and values (N, {len(self.columns)}), found "
                             f"{time.shape} and {values.shape}")
        if not (math.isfinite(h) and h > 0):
            raise ValueError(f"feedforward table: sample time must be positive and finite, found {h!r}")
        if not (np.all(np.isfinite(time)) and np.all(np.isfinite(values))):
            raise ValueError("feedforward table: every time and value must be finite")
        if time.size > 1 and not np.allclose(np.diff(time), h, rtol=1e-9, atol=0.0):
            raise ValueError(f"feedforward table: the times must be t0 + i h with h = {h!r}")
        if any("\n" in c or "\r" in c for c in self.comments):
            raise ValueError("feedforward table: a comment must be one line")
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "sample_time", h)

    @property
    def matrix(self) -> np.ndarray:
        """``[time, values...]``, shape (N, 1 + m): the CombiTimeTable layout."""
        return np.column_stack([self.time, self.values])


def table_text(table: FeedforwardTable) -> str:
    """The CombiTimeTable text file: ``#1``, comments, ``double <name>(N, 1 + m)``, one row per sample.

    Numbers are written with Python's ``repr`` (the shortest text that reads back as the same double),
    so the file holds the samples exactly.
    """
    rows, cols = table.matrix.shape
    lines = ["#1", *(f"# {c}" for c in table.comments), f"double {table.name}({rows}, {cols})"]
    lines += [" ".join(repr(float(x)) for x in row) for row in table.matrix]
    return "\n".join(lines) + "\n"


def _model_header(table: FeedforwardTable, token: str) -> str:
    rows, cols = table.matrix.shape
    return "\n".join([
        "/* model.h -- generated by smcilc (fmus/feedforward.py); do not edit. */",
        f'#define MODEL_TOKEN "{token}"', f"#define SAMPLE_TIME {table.sample_time!r}",
        f"#define N_ROWS {rows}", f"#define N_COLS {cols}", f'#define TABLE_NAME "{table.name}"',
        f'#define TABLE_FILE "{TABLE_FILE}"', "",
    ])


def model_description(table: FeedforwardTable, fmi_version: int, token: str, description: str) -> str:
    """The ``modelDescription.xml`` of the feedforward FMU: one discrete Real/Float64 output per column."""
    h, t0 = table.sample_time, float(table.time[0])
    head = (f"modelName=\"feedforward\" description={quoteattr(description)} generationTool=\"smcilc\" "
            "variableNamingConvention=\"structured\"")
    step = (f"<DefaultExperiment startTime=\"{t0!r}\" stopTime=\"{float(table.time[-1]) + h!r}\" "
            f"stepSize=\"{h!r}\"/>")
    outputs = [(j, name, f"learned input {name!r} played at zero-order hold (sample time {h!r})")
               for j, name in enumerate(table.columns)]
    if fmi_version == 2:
        variables = "\n".join(
            f"    <ScalarVariable name={quoteattr(name)} valueReference=\"{j}\" causality=\"output\" "
            f"variability=\"discrete\" initial=\"calculated\" description={quoteattr(text)}>\n"
            "      <Real/>\n    </ScalarVariable>" for j, name, text in outputs)
        indices = range(1, len(table.columns) + 1)
        structure = ("    <Outputs>\n" + "".join(f"      <Unknown index=\"{i}\"/>\n" for i in indices)
                     + "    </Outputs>\n    <InitialUnknowns>\n"
                     + "".join(f"      <Unknown index=\"{i}\"/>\n" for i in indices) + "    </InitialUnknowns>\n")
        return (
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
            f"<fmiModelDescription fmiVersion=\"2.0\" {head} guid=\"{token}\" numberOfEventIndicators=\"0\">\n"
            f"  <CoSimulation modelIdentifier=\"{MODEL_IDENTIFIER}\" canHandleVariableCommunicationStepSize=\"true\" "
            "canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"false\" "
            "canNotUseMemoryManagementFunctions=\"true\">\n"
            f"    <SourceFiles>\n      <File name=\"{wrapper_name(2)}\"/>\n    </SourceFiles>\n  </CoSimulation>\n"
            f"  {step}\n  <ModelVariables>\n{variables}\n  </ModelVariables>\n"
            f"  <ModelStructure>\n{structure}  </ModelStructure>\n</fmiModelDescription>\n"
        )
    n = len(table.columns)
    variables = "\n".join(
        [f"    <Float64 name={quoteattr(name)} valueReference=\"{j}\" causality=\"output\" variability=\"discrete\" "
         f"initial=\"calculated\" description={quoteattr(text)}/>" for j, name, text in outputs]
        + [f"    <Float64 name=\"time\" valueReference=\"{n}\" causality=\"independent\" variability=\"continuous\" "
           "description=\"Simulation time\"/>"])
    structure = ("".join(f"    <Output valueReference=\"{j}\"/>\n" for j in range(n))
                 + "".join(f"    <InitialUnknown valueReference=\"{j}\"/>\n" for j in range(n)))
    return (
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
        f"<fmiModelDescription fmiVersion=\"3.0\" {head} instantiationToken=\"{token}\">\n"
        f"  <CoSimulation modelIdentifier=\"{MODEL_IDENTIFIER}\" canHandleVariableCommunicationStepSize=\"true\" "
        "canGetAndSetFMUState=\"true\" canSerializeFMUState=\"false\" canReturnEarlyAfterIntermediateUpdate=\"false\" "
        "hasEventMode=\"false\" providesIntermediateUpdate=\"false\"/>\n"
        f"  {step}\n  <ModelVariables>\n{variables}\n  </ModelVariables>\n"
        f"  <ModelStructure>\n{structure}  </ModelStructure>\n</fmiModelDescription>\n"
    )


def validate_feedforward(path: Path, table: FeedforwardTable) -> list[str]:
    """Schema-validate the FMU, then simulate it at the sample time: every sample must equal the table exactly."""
    problems = list(validate_fmu(str(path)))
    if problems:
        return problems
    n, h, t0 = table.time.size, table.sample_time, float(table.time[0])
    try:
        result = fmpy.simulate_fmu(str(path), start_time=t0, stop_time=t0 + n * h, output_interval=h,
                                   output=list(table.columns))
    except Exception as exc:  # noqa: BLE001 - any failure of the native code is a validation problem
        return [f"simulation failed: {exc}"]
    played = np.column_stack([result[c] for c in table.columns])
    expected = np.vstack([table.values, table.values[-1:]])  # one sample past the end: the last row, held
    if played.shape != expected.shape:
        return [f"simulation returned {played.shape[0]} samples, expected {expected.shape[0]}"]
    if not np.array_equal(played, expected):
        i = int(np.argmax(np.any(played != expected, axis=1)))
        return [f"sample {i} plays {played[i].tolist()}, the table holds {expected[i].tolist()}"]
    return []


def build_feedforward_fmu(table: FeedforwardTable, fmi_version: int, target: str | Path,
                          description: str = "Learned feedforward input (smcilc)") -> Path:
    """Generate, compile, zip and validate the feedforward FMU playing ``table``; written atomically to ``target``.

    Raises
    ------
    smcilc.fmus.build.BuildError
        If compiling fails or the FMU does not play the table exactly.
    """
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"FMI version must be one of {FMI_VERSIONS}, got {fmi_version!r}")
    text = table_text(table)
    digest = hashlib.sha256(f"smcilc-feedforward fmi{fmi_version}\n{description}\n".encode() + text.encode())
    for name in (CORE, *template_files(fmi_version)):
        digest.update((TEMPLATE_DIR / name).read_bytes())
    token = "{" + str(uuid.UUID(digest.hexdigest()[:32])) + "}"
    target = Path(target)
    with tempfile.TemporaryDirectory(prefix="smcilc-feedforward-") as tmp:
        source = Path(tmp) / "fmu"
        sources, resources = source / "sources", source / "resources"
        sources.mkdir(parents=True)
        resources.mkdir()
        (source / "modelDescription.xml").write_text(model_description(table, fmi_version, token, description),
                                                     encoding="utf-8")
        (sources / "model.h").write_text(_model_header(table, token), encoding="utf-8")
        for name in template_files(fmi_version):
            shutil.copyfile(TEMPLATE_DIR / (CORE if name == "plant_core.h" else name), sources / name)
        copy_fmi_headers(fmi_version, sources)
        if fmi_version == 3:
            (sources / "buildDescription.xml").write_text(build_description(MODEL_IDENTIFIER), encoding="utf-8")
        (resources / TABLE_FILE).write_text(text, encoding="utf-8")
        return package_fmu(source, MODEL_IDENTIFIER, fmi_version, target,
                           lambda staged: validate_feedforward(staged, table))
