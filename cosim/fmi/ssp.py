"""SSP parameter sets: a parameter values file (``.ssv``) or a component's bindings in an ``.ssp`` package.

``[plant] parameters = "set.ssv"`` applies a System Structure and Parameterization (SSP) parameter set to
the plant; ``parameters = "system.ssp"`` takes the plant FMU *and* its parameter sets from an SSP package
(the component named by ``[plant] component``, or its only FMU component).  Every parameter is checked
against the model description (:func:`parameter_values`): it must exist, be a scalar whose start value may
be set (causality parameter, structural parameter or input, not calculated; or initial exact/approx), of
the type the file declares (``Real``/``Float64``/``Float32`` for a real, ``Integer``/``Int8``...``UInt64``
for an integer type, ``Boolean``, ``String``, ``Enumeration`` by item name, ``Binary`` as hex), in range and
of the same unit when both declare one.  The values become start values, set before initialisation like
``[plant] start_values`` (which win for a name in both).  Errors are :class:`ParameterSetError` (exit 2),
one line naming the file (``system.ssp:resources/plant.ssv`` inside a package) and the parameter.

Read here with :mod:`xml.etree.ElementTree` (expat, whose entity-expansion limits hold off "billion laughs")
under size limits, not with ``fmpy.ssp``: fmpy's reader knows the SSP 1.0 types only, reports a schema
violation as one multi-line exception for the whole file, and opens the package without the archive
checks FMUs get here (:func:`smcilc.cosim.fmi.archive.check_archive` serves both).

What an ``.ssp`` may hold: ``SystemStructure.ssd`` with a top-level ``System`` whose ``Elements`` hold the
component; its ``ParameterBindings`` (a ``source`` ``.ssv`` inside the package, or inline
``ParameterValues``), applied in document order, later values winning; bindings of the top-level system
whose names (after the binding's ``prefix``) start with ``<component>.`` apply to the component with that
prefix removed (system bindings first, then the component's).  Parameter mappings (``.ssm``) are refused,
not guessed.
"""

from __future__ import annotations

import hashlib
import math
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from smcilc.cosim.fmi.archive import FmuInputError, check_archive
from smcilc.cosim.fmi.description import FmuDescription
from smcilc.cosim.fmi.variables import is_settable, scalar_value
from smcilc.cosim.io import atomic_path, sha256_file

MAX_XML_BYTES = 64 << 20
SSD_FILE = "SystemStructure.ssd"
REAL_TYPES = ("Real", "Float64", "Float32")
INTEGER_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
OTHER_TYPES = ("Boolean", "String", "Enumeration", "Binary")
SSV_TYPES = (*REAL_TYPES, *INTEGER_TYPES, *OTHER_TYPES)
_INTEGER = re.compile(r"[+-]?[0-9]+")
_HEX = re.compile(r"(?:[0-9A-Fa-f]{2})*")


class ParameterSetError(FmuInputError):
    """An SSP parameter set cannot be read or does not fit the FMU; names the file and the parameter (exit 2)."""


@dataclass(frozen=True)
class SspParameter:
    """One parameter as the file declares it.

    Attributes
    ----------
    name : str
        The FMU variable it sets (after the binding's prefix and component prefix are resolved).
    type : str
        The SSV element: one of :data:`SSV_TYPES`.
    value
        Parsed from the ``value`` attribute: float, int, bool, str (String, Enumeration item) or a hex
        string (Binary).
    unit : str or None
    source : str
        The file (and, in a package, the member) that declares it: for messages.
    """

    name: str
    type: str
    value: object
    unit: str | None
    source: str


@dataclass(frozen=True)
class ParameterSet:
    """The parameters a scenario applies, in application order (a later one wins for the same name).

    Attributes
    ----------
    path : str
        The ``.ssv`` or ``.ssp`` file.
    sha256 : str
        Of the whole file (the package, FMU included).
    parameters : tuple of SspParameter
    component : str or None
        The component of a package.
    fmu_member : str or None
        The component's FMU inside a package.
    """

    path: str
    sha256: str
    parameters: tuple[SspParameter, ...]
    component: str | None = None
    fmu_member: str | None = None

    def record(self, applied: list[str], overridden: list[str]) -> dict:
        """What the manifest records (``plant.parameters``)."""
        return {"file": self.path, "sha256": self.sha256, "component": self.component, "fmu": self.fmu_member,
                "applied": applied, "overridden_by_start_values": overridden}


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _namespace(tag: str) -> str:
    return tag[1:].split("}", 1)[0] if tag.startswith("{") else ""


def _children(element: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in element if _local(c.tag) == name]


def _parse_xml(data: bytes, where: str, root_name: str, namespace_suffix: str) -> ET.Element:
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise ParameterSetError(f"{where}: not well-formed XML ({exc}); a truncated or damaged file?") from None
    if _local(root.tag) != root_name or not _namespace(root.tag).endswith(namespace_suffix):
        raise ParameterSetError(f"{where}: root element {root.tag!r}, expected {root_name} of an SSP "
                                f"{namespace_suffix} namespace")
    return root


def _value(kind: str, text: str | None, where: str):
    if text is None:
        raise ParameterSetError(f"{where}: {kind} element without a value attribute")
    if kind in REAL_TYPES:
        try:
            value = float(text)
        except ValueError:
            raise ParameterSetError(f"{where}: {kind} value {text[:40]!r} is not a number") from None
        if not math.isfinite(value):
            raise ParameterSetError(f"{where}: {kind} value {text[:40]!r} is not finite")
        return value
    if kind in INTEGER_TYPES:
        if not _INTEGER.fullmatch(text.strip()):
            raise ParameterSetError(f"{where}: {kind} value {text[:40]!r} is not an integer")
        return int(text)
    if kind == "Boolean":
        if text.strip() not in ("true", "false", "1", "0"):
            raise ParameterSetError(f"{where}: Boolean value {text[:40]!r} is not true, false, 1 or 0")
        return text.strip() in ("true", "1")
    if kind == "Binary":
        if not _HEX.fullmatch(text.strip()):
            raise ParameterSetError(f"{where}: Binary value is not hexadecimal")
        return text.strip()
    return text  # String, Enumeration (an item name)


def parameters_of(set_element: ET.Element, source: str, prefix: str = "") -> list[SspParameter]:
    """The parameters of an ``ssv:ParameterSet`` element (a file's root, or inline in a binding)."""
    blocks = _children(set_element, "Parameters")
    if len(blocks) != 1:
        raise ParameterSetError(f"{source}: expected one Parameters element in the ParameterSet, found {len(blocks)}")
    out: list[SspParameter] = []
    for element in blocks[0]:
        if _local(element.tag) != "Parameter":
            continue
        name = element.get("name")
        if not name:
            raise ParameterSetError(f"{source}: a Parameter without a name")
        where = f"{source}: parameter '{name}'"
        typed = [c for c in element if _local(c.tag) in SSV_TYPES]
        if len(typed) != 1:
            raise ParameterSetError(f"{where}: expected one value element of {', '.join(SSV_TYPES)}, found "
                                    f"{', '.join(_local(c.tag) for c in element) or 'none'}")
        kind = _local(typed[0].tag)
        if kind == "Binary" and typed[0].get("source") is not None:
            raise ParameterSetError(f"{where}: a Binary read from a source file is not supported; give value=\"hex\"")
        out.append(SspParameter(name=prefix + name, type=kind, value=_value(kind, typed[0].get("value"), where),
                                unit=typed[0].get("unit"), source=source))
    return out


def _check_size(size: int, where: str) -> None:
    if size > MAX_XML_BYTES:
        raise ParameterSetError(f"{where}: {size} bytes, more than the limit {MAX_XML_BYTES} for an SSP XML file")


def read_ssv(path: str | Path) -> ParameterSet:
    """Read a parameter values file.

    Raises
    ------
    ParameterSetError
        Unreadable, not well-formed (e.g. truncated), not an SSV parameter set, or a parameter without a
        name or a valid typed value.
    """
    path = Path(path)
    try:
        _check_size(path.stat().st_size, str(path))
        data = path.read_bytes()
    except OSError as exc:
        raise ParameterSetError(f"{path}: cannot read the parameter set ({exc.strerror})") from None
    root = _parse_xml(data, str(path), "ParameterSet", "SystemStructureParameterValues")
    return ParameterSet(path=str(path), sha256=hashlib.sha256(data).hexdigest(),
                        parameters=tuple(parameters_of(root, str(path))))


def _member(archive: zipfile.ZipFile, infos: dict, name: str, where: str) -> bytes:
    info = infos.get(name)
    if info is None:
        raise ParameterSetError(f"{where}: no {name!r} in the package")
    _check_size(info.file_size, f"{where}:{name}")
    try:
        return archive.read(info)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ParameterSetError(f"{where}: corrupt package entry {name!r} ({exc})") from None


def _package_name(uri: str, where: str) -> str:
    """A ``source`` URI of the ssd as a package member (relative, inside the package)."""
    if re.match(r"[A-Za-z][A-Za-z0-9+.-]*:", uri) or uri.startswith("/"):
        raise ParameterSetError(f"{where}: source {uri!r} is not a file inside the package")
    parts = PurePosixPath(uri).parts
    if ".." in parts or not parts:
        raise ParameterSetError(f"{where}: source {uri!r} points outside the package")
    return PurePosixPath(*[p for p in parts if p != "."]).as_posix()


def _bindings(element: ET.Element, archive, infos, where: str, component: str | None) -> list[SspParameter]:
    """The parameters of an element's ParameterBindings; ``component``: keep only names under ``component.``."""
    out: list[SspParameter] = []
    for block in _children(element, "ParameterBindings"):
        for binding in _children(block, "ParameterBinding"):
            if _children(binding, "ParameterMapping"):
                raise ParameterSetError(f"{where}: a ParameterBinding with a ParameterMapping (.ssm) is not "
                                        "supported; give the FMU's variable names in the parameter set")
            prefix = binding.get("prefix", "")
            sets: list[tuple[ET.Element, str]] = []
            if binding.get("source"):
                name = _package_name(binding.get("source"), where)
                source = f"{where}:{name}"
                sets.append((_parse_xml(_member(archive, infos, name, where), source, "ParameterSet",
                                        "SystemStructureParameterValues"), source))
            for values in _children(binding, "ParameterValues"):
                sets += [(s, f"{where}:{SSD_FILE}") for s in _children(values, "ParameterSet")]
            for root, source in sets:
                params = parameters_of(root, source, prefix)
                if component is not None:
                    head = component + "."
                    params = [SspParameter(p.name[len(head):], p.type, p.value, p.unit, p.source)
                              for p in params if p.name.startswith(head)]
                out += params
    return out


def read_ssp(path: str | Path, component: str | None = None) -> ParameterSet:
    """Read the FMU component of an SSP package and the parameters bound to it.

    Raises
    ------
    ParameterSetError
        A damaged package or ssd, no FMU component (or several and none named), an unknown component,
        a parameter mapping, or a parameter set as :func:`read_ssv` refuses it.
    """
    path = Path(path)
    where = str(path)
    infos = {i.filename: i for i in check_archive(path, required=SSD_FILE, what="SSP package")}
    with zipfile.ZipFile(path) as archive:
        ssd = _parse_xml(_member(archive, infos, SSD_FILE, where), f"{where}:{SSD_FILE}", "SystemStructureDescription",
                         "SystemStructureDescription")
        systems = _children(ssd, "System")
        if len(systems) != 1:
            raise ParameterSetError(f"{where}:{SSD_FILE}: expected one System, found {len(systems)}")
        system = systems[0]
        fmus = {c.get("name"): c for e in _children(system, "Elements") for c in _children(e, "Component")
                if (c.get("source") or "").lower().endswith(".fmu")}
        if component is None:
            if len(fmus) != 1:
                raise ParameterSetError(f"{where}: the package has {len(fmus)} FMU components "
                                        f"({', '.join(map(str, fmus)) or 'none'}); name one with [plant] component")
            component = next(iter(fmus))
        elif component not in fmus:
            raise ParameterSetError(f"{where}: no FMU component {component!r}; components: "
                                    f"{', '.join(map(str, fmus)) or 'none'}")
        element = fmus[component]
        member = _package_name(element.get("source"), f"{where}: component '{component}'")
        if member not in infos:
            raise ParameterSetError(f"{where}: component '{component}': its FMU {member!r} is not in the package")
        parameters = (_bindings(system, archive, infos, where, component)
                      + _bindings(element, archive, infos, where, None))
    return ParameterSet(path=str(path), sha256=sha256_file(path), parameters=tuple(parameters), component=component,
                        fmu_member=member)


def read_parameter_set(path: str | Path, component: str | None = None) -> ParameterSet:
    """:func:`read_ssp` for a ``.ssp`` file, else :func:`read_ssv`."""
    return read_ssp(path, component) if Path(path).suffix.lower() == ".ssp" else read_ssv(path)


def extract_fmu(parameter_set: ParameterSet, folder: str | Path) -> Path:
    """Copy the component's FMU out of the package into ``folder`` (named by its sha256; reused when present)."""
    with zipfile.ZipFile(parameter_set.path) as archive:
        info = archive.getinfo(parameter_set.fmu_member)
        try:
            data = archive.read(info)
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
            raise ParameterSetError(f"{parameter_set.path}: corrupt package entry {info.filename!r} ({exc})") from None
    digest = hashlib.sha256(data).hexdigest()
    target = Path(folder) / f"{digest[:16]}-{PurePosixPath(info.filename).name}"
    if not (target.is_file() and sha256_file(target) == digest):
        with atomic_path(target) as tmp:
            tmp.write_bytes(data)
    return target


def _compatible(kind: str, fmu_type: str) -> bool:
    if kind in REAL_TYPES:
        return fmu_type in REAL_TYPES
    if kind in INTEGER_TYPES:
        return fmu_type in INTEGER_TYPES
    return kind == fmu_type


def parameter_values(desc: FmuDescription, parameter_set: ParameterSet) -> dict:
    """Check every parameter against the model description; the start values to set, by variable name.

    Raises
    ------
    ParameterSetError
        ``<file>: parameter '<name>': ...`` for an unknown, array, unsettable, wrongly typed, out-of-range or
        differently united parameter.
    """
    values: dict = {}
    settable = [v.name for v in desc.variables if is_settable(v) and not v.is_array]
    for p in parameter_set.parameters:
        where = f"{p.source}: parameter '{p.name}'"
        fmu = Path(desc.path).name
        var = desc.variable(p.name)
        if var is None:
            shown = ", ".join(settable[:30]) + (f", ... ({len(settable)} in all)" if len(settable) > 30 else "")
            raise ParameterSetError(f"{where}: no such variable in {fmu}; settable: {shown or 'none'}")
        if var.is_array:
            raise ParameterSetError(f"{where}: {var.name!r} is an array in {fmu}; an SSP parameter set holds scalars "
                                    "(set arrays with [plant] start_values)")
        if not is_settable(var):
            raise ParameterSetError(f"{where}: {var.name!r} ({var.causality}, {var.variability}"
                                    f"{', initial ' + var.initial if var.initial else ''}) cannot be set in {fmu}")
        if not _compatible(p.type, var.type):
            raise ParameterSetError(f"{where}: the file gives type {p.type}, {fmu} declares {var.name!r} as {var.type}")
        if p.unit and var.unit and p.unit != var.unit:
            raise ParameterSetError(f"{where}: unit {p.unit!r} in the file, {var.unit!r} in {fmu} (no conversion)")
        values[p.name] = p.value
        scalar_value(var, p.value, where, desc, ParameterSetError)
    return values
