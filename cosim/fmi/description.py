"""What an FMU declares: read once from ``modelDescription.xml`` into plain data.

:func:`read_description` turns fmpy's model description into a
:class:`FmuDescription`: FMI version, kinds (co-simulation ``"cs"``, model
exchange ``"me"``), generation tool, capability flags per kind, the default
experiment, every variable (type, causality, variability, unit, start, array
dimensions; for reals and integers the declared ``nominal``, ``min`` and ``max``,
taken from the declared type when the variable does not set them) and the
input -> output dependencies of ``ModelStructure``.

Array variables (FMI 3) are addressed element by element as ``name[i]`` or
``name[i,j]``: 1-based indices, row-major for matrices, as FMI 2 exporters
already name scalarised array elements.  An output ``y`` has *direct
feedthrough* from input ``u`` when its declared dependencies contain ``u``
(FMI 2 ``dependencies`` / FMI 3 ``<Output dependencies=...>``); an output
without declared dependencies depends on every input (the standard's default),
so feedthrough is then *possible* but not known (``None``).
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

from fmpy import read_model_description

from smcilc.cosim.fmi.archive import FmuInputError

REAL_TYPES = ("Real", "Float64", "Float32")
CAPABILITY_FLAGS = (
    "canGetAndSetFMUstate", "canSerializeFMUstate", "canHandleVariableCommunicationStepSize",
    "canBeInstantiatedOnlyOncePerProcess", "needsExecutionTool", "providesDirectionalDerivative",
)
_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>\s*\d+\s*(?:,\s*\d+\s*)*)\]$")


class DescriptionError(FmuInputError):
    """The FMU's model description cannot be read, or declares nothing this tool can run."""


@dataclass(frozen=True)
class Variable:
    """One model variable as declared.

    Attributes
    ----------
    name, type, causality, variability : str
        As declared (``type`` is fmpy's: Real/Integer/Boolean/String/Enumeration for FMI 2,
        Float64/Float32/Int8../UInt64/Boolean/String/Binary/Enumeration/Clock for FMI 3).
    value_reference : int
    initial, unit, start, description : str or None
        ``start`` as written in the XML (space-separated for arrays).
    dimensions : tuple
        One entry per array dimension: an int (fixed size) or the name of the structural
        parameter that sizes it; empty for a scalar.
    items : tuple of (str, int)
        Enumeration items (name, value).
    nominal, min, max : float or None
        The declared scale and range (FMI 2 ``Real``/``Integer``, FMI 3 float and integer types), from
        the variable or else its declared type; None when neither declares it (or it is not a number).
    """

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    initial: str | None = None
    unit: str | None = None
    start: str | None = None
    description: str | None = None
    dimensions: tuple[int | str, ...] = ()
    items: tuple[tuple[str, int], ...] = ()
    nominal: float | None = None
    min: float | None = None
    max: float | None = None

    @property
    def is_real(self) -> bool:
        return self.type in REAL_TYPES

    @property
    def is_array(self) -> bool:
        return bool(self.dimensions)


@dataclass(frozen=True)
class FmuDescription:
    """Everything :mod:`smcilc.cosim.fmi` needs to know about an FMU before loading its binary.

    Attributes
    ----------
    kinds : tuple of str
        ``"cs"`` and/or ``"me"``, in that order.
    model_identifiers : dict
        Kind -> modelIdentifier (the shared-library name).
    capabilities : dict
        Kind -> {flag: bool} for :data:`CAPABILITY_FLAGS` (FMI 3 spellings mapped to FMI 2's).
    default_experiment : dict
        ``start_time``, ``stop_time``, ``step_size``, ``tolerance`` (None when not declared).
    dependencies : dict
        Output name -> tuple of the variable names it depends on, or None when undeclared.
    """

    path: str
    fmi_version: str
    model_name: str
    description: str | None
    generation_tool: str | None
    generation_date: str | None
    guid: str
    kinds: tuple[str, ...]
    model_identifiers: dict
    capabilities: dict
    default_experiment: dict
    variables: tuple[Variable, ...]
    dependencies: dict
    n_states: int
    n_event_indicators: int
    _by_name: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def fmi3(self) -> bool:
        return self.fmi_version.startswith("3.")

    def variable(self, name: str) -> Variable | None:
        """The variable of that exact name, or None."""
        if not self._by_name:
            self._by_name.update({v.name: v for v in self.variables})
        return self._by_name.get(name)

    def by_value_reference(self, vr: int) -> Variable | None:
        return next((v for v in self.variables if v.value_reference == vr), None)

    def shape(self, var: Variable, values: dict | None = None) -> tuple[int, ...]:
        """The array shape of ``var``; structural parameters take ``values[name]`` or their start."""
        shape = []
        for dim in var.dimensions:
            if isinstance(dim, int):
                shape.append(dim)
                continue
            value = (values or {}).get(dim)
            if value is None:
                start = self.variable(dim).start
                value = int(start) if start not in (None, "") else 0
            shape.append(int(value))
        return tuple(shape)

    def elements(self, var: Variable, values: dict | None = None) -> list[str]:
        """Names of the elements of ``var``: ``[name]`` for a scalar, ``name[i]``/``name[i,j]`` otherwise."""
        shape = self.shape(var, values)
        if not shape:
            return [var.name]
        names = [""]
        for size in shape:
            names = [f"{prefix},{i}" if prefix else str(i) for prefix in names for i in range(1, size + 1)]
        return [f"{var.name}[{n}]" for n in names]

    def candidates(self, causality: str, real: bool = True) -> list[str]:
        """Element names of every variable of a causality (real-typed only by default)."""
        out = []
        for v in self.variables:
            if v.causality == causality and (v.is_real or not real):
                out += self.elements(v)
        return out

    def feedthrough(self, output: str, input: str) -> bool | None:
        """Does ``output`` depend directly on ``input``?  None when the FMU does not say.

        Element names are mapped to their array variables (dependencies are declared per variable).
        """
        deps = self.dependencies.get(split_element(output)[0])
        if deps is None:
            return None
        return split_element(input)[0] in deps


def split_element(name: str) -> tuple[str, tuple[int, ...]]:
    """``"A[2,1]"`` -> ``("A", (2, 1))``; a name without indices -> ``(name, ())``."""
    m = _ELEMENT.match(name)
    if not m:
        return name, ()
    return m.group("base"), tuple(int(i) for i in m.group("index").split(","))


def _capabilities(interface, kind: str) -> dict:
    flags = [f for f in CAPABILITY_FLAGS if kind == "cs" or f != "canHandleVariableCommunicationStepSize"]
    if kind == "me":
        flags.append("needsCompletedIntegratorStep")
    return {flag: bool(getattr(interface, flag, False)) for flag in flags}


def _attribute(v, name: str) -> float | None:
    """A numeric attribute of a variable, else of its declared type (None: neither declares a finite number)."""
    for source in (v, v.declaredType):
        text = getattr(source, name, None) if source is not None else None
        if text not in (None, ""):
            try:
                value = float(text)
            except (TypeError, ValueError):
                return None
            return value if math.isfinite(value) else None
    return None


def _variable(v) -> Variable:
    dims: list[int | str] = []
    for d in v.dimensions or ():
        if d.variable is not None:
            dims.append(d.variable.name)
        elif d.start not in (None, ""):
            dims.append(int(d.start))
        else:
            dims.append(0)
    items = ()
    if v.declaredType is not None and getattr(v.declaredType, "items", None):
        items = tuple((item.name, int(item.value)) for item in v.declaredType.items)
    return Variable(
        name=v.name, value_reference=int(v.valueReference), type=v.type, causality=v.causality or "local",
        variability=v.variability or ("continuous" if v.type in REAL_TYPES else "discrete"),
        initial=v.initial, unit=v.unit or (v.declaredType.unit if v.declaredType is not None else None),
        start=None if v.start is None else str(v.start), description=v.description, dimensions=tuple(dims),
        items=items, nominal=_attribute(v, "nominal"), min=_attribute(v, "min"), max=_attribute(v, "max"),
    )


_FMI3_VARIABLES = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
                   "Boolean", "String", "Binary", "Enumeration", "Clock")


def _layout_mismatch(path: Path) -> str:
    """`` (fmiVersion="3.0", but ...)`` when the declared FMI version does not match how the variables are laid
    out -- the usual reason fmpy cannot read a description -- else ""."""
    try:
        if path.is_dir():
            data = (path / "modelDescription.xml").read_bytes()[: 1 << 24]
        else:
            with zipfile.ZipFile(path) as zf, zf.open("modelDescription.xml") as fh:
                data = fh.read(1 << 24)
        root = ElementTree.fromstring(data)
    except Exception:  # noqa: BLE001 - only a hint for the message
        return ""
    version = root.get("fmiVersion", "?")
    variables = root.find("ModelVariables")
    first = next(iter(variables), None) if variables is not None else None
    if first is None:
        return ""
    if version.startswith("3") and first.tag == "ScalarVariable":
        return f' (fmiVersion="{version}", but its variables are FMI 2.0 <ScalarVariable> elements)'
    if version.startswith("2") and first.tag in _FMI3_VARIABLES:
        return f' (fmiVersion="{version}", but its variables are FMI 3.0 <{first.tag}> elements)'
    return ""


def read_description(path: str | Path, name: str | Path | None = None) -> FmuDescription:
    """Read an FMU's model description (from the ``.fmu`` archive or an extracted folder).

    Raises
    ------
    DescriptionError
        If the file is not an FMU, the description is unreadable, or the FMI version is not 2.0 or 3.0;
        the message names ``name`` (default: ``path``; the FMU file of an extracted folder).
    """
    path = Path(path)
    label = path if name is None else name
    try:
        if path.is_file():
            with zipfile.ZipFile(path) as zf:
                zf.getinfo("modelDescription.xml")
    except (OSError, zipfile.BadZipFile, KeyError) as exc:
        reason = "no modelDescription.xml in it" if isinstance(exc, KeyError) else exc
        raise DescriptionError(f"{label}: not a readable FMU: {reason}") from None
    try:
        md = read_model_description(str(path), validate=False)
    except (OSError, zipfile.BadZipFile) as exc:
        raise DescriptionError(f"{label}: not a readable FMU: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken description
        detail = f"{type(exc).__name__}: {exc}" if isinstance(exc, KeyError) else str(exc)
        raise DescriptionError(f"{label}: cannot read modelDescription.xml{_layout_mismatch(path)} ({detail})") \
            from None
    version = md.fmiVersion or "?"
    if version != "2.0" and not version.startswith("3."):
        raise DescriptionError(f"{label}: FMI version {version} is not supported (need 2.0 or 3.0)")
    kinds, identifiers, caps = [], {}, {}
    for kind, interface in (("cs", md.coSimulation), ("me", md.modelExchange)):
        if interface is not None:
            kinds.append(kind)
            identifiers[kind] = interface.modelIdentifier
            caps[kind] = _capabilities(interface, kind)
    if not kinds:
        raise DescriptionError(f"{label}: declares neither co-simulation nor model exchange")
    variables = tuple(_variable(v) for v in md.modelVariables)
    dependencies = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        dependencies[unknown.variable.name] = None if deps is None else tuple(d.name for d in deps)
    de = md.defaultExperiment

    def number(value, name: str):
        if value in (None, ""):
            return None
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise DescriptionError(f"{label}: DefaultExperiment {name}={value!r} is not a number") from None
        if not math.isfinite(x) and name != "stepSize":  # a bad stepSize is reported where it is used
            raise DescriptionError(f"{label}: DefaultExperiment {name}={value!r} is not a finite number")
        return x

    default = {
        "start_time": number(de.startTime, "startTime") if de else None,
        "stop_time": number(de.stopTime, "stopTime") if de else None,
        "step_size": number(de.stepSize, "stepSize") if de else None,
        "tolerance": number(de.tolerance, "tolerance") if de else None,
    }
    return FmuDescription(
        path=str(path), fmi_version=version, model_name=md.modelName, description=md.description,
        generation_tool=md.generationTool, generation_date=md.generationDateAndTime,
        guid=md.guid or getattr(md, "instantiationToken", None) or "", kinds=tuple(kinds),
        model_identifiers=identifiers, capabilities=caps, default_experiment=default, variables=variables,
        dependencies=dependencies, n_states=int(md.numberOfContinuousStates or 0),
        n_event_indicators=int(md.numberOfEventIndicators or 0),
    )
