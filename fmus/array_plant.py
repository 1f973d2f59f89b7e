"""An FMI 3.0 co-simulation FMU with array variables and a structural parameter, generated and built here.

The plant is discrete-time linear, x(t+1) = A x + B u, y = C x, with the input array ``u[2]``
(``u[1]`` control, ``u[2]`` disturbance), the output array ``y[2]``, array parameters ``A [nx, nx]``,
``B [nx, 2]``, ``C [2, nx]``, ``x0 [nx]`` sized by the structural parameter ``nx`` (set in configuration
mode; at most ``nx_max``), and one parameter of every other FMI 3 type (``f32`` Float32, ``i8`` .. ``u64``,
``flag`` Boolean, ``label`` String, ``blob`` Binary, ``mode`` Enumeration) that can be set and read back.
``ModelStructure`` declares that ``y`` depends on the state ``x`` only (no direct feedthrough).

It exercises what Modelica tools export for vectorised models (FMI 3 arrays, structural parameters,
non-Real types); the C wrapper is ``templates/fmi3_array_plant.c``.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import uuid
from pathlib import Path

import numpy as np
from fmpy.validation import validate_fmu

from smcilc.fmus.build import package_fmu
from smcilc.fmus.generate import TEMPLATE_DIR, build_description, copy_fmi_headers

NAME = "array_plant"
WRAPPER = "fmi3_array_plant.c"


def _c_array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "}"


def _xml_values(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def model_description(A, B, C, x0, sample_time: float, token: str) -> str:
    """The ``modelDescription.xml`` of the array plant."""
    nx = A.shape[0]
    nxd = '<Dimension valueReference="1"/>'
    two = '<Dimension start="2"/>'
    variables = [
        '<Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>',
        f'<UInt64 name="nx" valueReference="1" causality="structuralParameter" variability="fixed" start="{nx}" '
        'description="Number of states (sizes A, B, C, x0 and x)"/>',
        f'<Float64 name="A" valueReference="2" causality="parameter" variability="fixed" start="{_xml_values(A)}">'
        f"{nxd}{nxd}</Float64>",
        f'<Float64 name="B" valueReference="3" causality="parameter" variability="fixed" start="{_xml_values(B)}">'
        f"{nxd}{two}</Float64>",
        f'<Float64 name="C" valueReference="4" causality="parameter" variability="fixed" start="{_xml_values(C)}">'
        f"{two}{nxd}</Float64>",
        f'<Float64 name="x0" valueReference="5" causality="parameter" variability="fixed" '
        f'start="{_xml_values(x0)}">{nxd}</Float64>',
        f'<Float64 name="u" valueReference="6" causality="input" variability="discrete" start="0 0" '
        f'description="u[1] control, u[2] disturbance">{two}</Float64>',
        f'<Float64 name="y" valueReference="7" causality="output" variability="discrete" initial="calculated">'
        f"{two}</Float64>",
        f'<Float64 name="x" valueReference="8" causality="local" variability="discrete" initial="calculated">'
        f"{nxd}</Float64>",
        '<Float32 name="f32" valueReference="9" causality="parameter" variability="tunable" start="0.5"/>',
        '<Int8 name="i8" valueReference="10" causality="parameter" variability="tunable" start="-3"/>',
        '<UInt8 name="u8" valueReference="11" causality="parameter" variability="tunable" start="200"/>',
        '<Int16 name="i16" valueReference="12" causality="parameter" variability="tunable" start="-300"/>',
        '<UInt16 name="u16" valueReference="13" causality="parameter" variability="tunable" start="60000"/>',
        '<Int32 name="i32" valueReference="14" causality="parameter" variability="tunable" start="-70000"/>',
        '<UInt32 name="u32" valueReference="15" causality="parameter" variability="tunable" start="4000000000"/>',
        '<Int64 name="i64" valueReference="16" causality="parameter" variability="tunable" start="-5000000000"/>',
        '<UInt64 name="u64" valueReference="17" causality="parameter" variability="tunable" '
        'start="18000000000000000000"/>',
        '<Boolean name="flag" valueReference="18" causality="parameter" variability="tunable" start="true"/>',
        '<String name="label" valueReference="19" causality="parameter" variability="tunable">'
        '<Start value="array plant"/></String>',
        '<Binary name="blob" valueReference="20" causality="parameter" variability="tunable">'
        '<Start value="00ff"/></Binary>',
        '<Enumeration name="mode" valueReference="21" declaredType="Mode" causality="parameter" '
        'variability="tunable" start="1"/>',
    ]
    body = "\n".join(f"    {v}" for v in variables)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="3.0" modelName="{NAME}" instantiationToken="{token}" '
        'description="Discrete-time linear plant with array variables and a structural parameter" '
        'generationTool="smcilc" variableNamingConvention="structured">\n'
        f'  <CoSimulation modelIdentifier="{NAME}" canHandleVariableCommunicationStepSize="true" '
        'canGetAndSetFMUState="true" canSerializeFMUState="false" hasEventMode="false" '
        'providesIntermediateUpdate="false" canReturnEarlyAfterIntermediateUpdate="false"/>\n'
        '  <TypeDefinitions>\n    <EnumerationType name="Mode">\n'
        '      <Item name="off" value="0"/>\n      <Item name="track" value="1"/>\n'
        '      <Item name="hold" value="2"/>\n    </EnumerationType>\n  </TypeDefinitions>\n'
        f'  <DefaultExperiment startTime="0" stopTime="{20 * sample_time!r}" stepSize="{sample_time!r}"/>\n'
        f"  <ModelVariables>\n{body}\n  </ModelVariables>\n"
        '  <ModelStructure>\n    <Output valueReference="7" dependencies="8" dependenciesKind="dependent"/>\n'
        '    <InitialUnknown valueReference="7"/>\n  </ModelStructure>\n</fmiModelDescription>\n'
    )


def model_header(A, B, C, x0, sample_time: float, token: str, nx_max: int) -> str:
    """The generated ``array_model.h``."""
    nx = A.shape[0]
    return "\n".join([
        "/* array_model.h -- generated by smcilc (fmus/array_plant.py); do not edit. */",
        f'#define MODEL_TOKEN "{token}"', f"#define NX_MAX {nx_max}", f"#define NX_START {nx}",
        f"#define SAMPLE_TIME {sample_time!r}",
        f"static const double A_START[{nx * nx}] = {_c_array(A)};",
        f"static const double B_START[{nx * 2}] = {_c_array(B)};",
        f"static const double C_START[{2 * nx}] = {_c_array(C)};",
        f"static const double X0_START[{nx}] = {_c_array(x0)};", "",
    ])


def build_array_fmu(out_dir: str | Path, A, B, C, x0=None, sample_time: float = 1.0, nx_max: int = 8) -> Path:
    """Generate, compile, zip and schema-validate the array plant; returns the ``.fmu`` path.

    Parameters
    ----------
    A, B, C : array_like, shapes (nx, nx), (nx, 2), (2, nx)
        Start values of the array parameters (the FMU accepts other values and another nx at run time).
    x0 : array_like, shape (nx,), optional
        Initial state (zeros by default).
    sample_time : float
        The step size doStep accepts.
    nx_max : int
        Largest nx the compiled FMU accepts.
    """
    A, B, C = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C))
    nx = A.shape[0]
    x0 = np.zeros(nx) if x0 is None else np.asarray(x0, dtype=float)
    if A.shape != (nx, nx) or B.shape != (nx, 2) or C.shape != (2, nx) or x0.shape != (nx,) or not 1 <= nx <= nx_max:
        raise ValueError(f"array plant: expected A ({nx}, {nx}), B ({nx}, 2), C (2, {nx}), x0 ({nx},) with "
                         f"nx <= {nx_max}; got {A.shape}, {B.shape}, {C.shape}, {x0.shape}")
    key = hashlib.sha256(repr((A.tolist(), B.tolist(), C.tolist(), x0.tolist(), sample_time, nx_max)).encode()
                         + (TEMPLATE_DIR / WRAPPER).read_bytes()
                         + (TEMPLATE_DIR / "fmi3_unsupported.h").read_bytes()).hexdigest()
    token = "{" + str(uuid.UUID(key[:32])) + "}"
    out = Path(out_dir) / f"{NAME}-{key[:12]}.fmu"
    with tempfile.TemporaryDirectory(prefix="smcilc-array-") as tmp:
        source = Path(tmp) / "fmu"
        sources = source / "sources"
        sources.mkdir(parents=True)
        (source / "modelDescription.xml").write_text(model_description(A, B, C, x0, sample_time, token),
                                                     encoding="utf-8")
        (sources / "array_model.h").write_text(model_header(A, B, C, x0, sample_time, token, nx_max),
                                               encoding="utf-8")
        for name in (WRAPPER, "fmi3_unsupported.h"):
            shutil.copyfile(TEMPLATE_DIR / name, sources / name)
        copy_fmi_headers(3, sources)
        (sources / "buildDescription.xml").write_text(build_description(NAME, WRAPPER), encoding="utf-8")
        out.parent.mkdir(parents=True, exist_ok=True)
        package_fmu(source, NAME, 3, out, lambda staged: list(validate_fmu(str(staged))), wrapper=WRAPPER)
    return out
