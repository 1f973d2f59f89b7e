"""The scenario's variable choices and start values, checked against the model description.

Every check raises :class:`VariableError` (an :class:`~smcilc.cosim.errors.InputError`, exit 2) whose message
names the scenario key (``plant.input``, ``plant.start_values."A"``, ...), what was expected, what was
found and the valid choices.

- :func:`resolve_io` maps ``input``/``disturbance``/``output`` to a :class:`Port`: the variable, and
  for an element of an FMI 3 array its flat (row-major) position.  The control input and the
  disturbance must be inputs of a real type; the output an output (a local only when allowed).
- :func:`start_settings` converts the ``start_values`` table into typed values per variable (every
  FMI 2 and FMI 3 type: reals, integers of each width, booleans, strings, enumerations by value or
  item name, binaries as hex strings; arrays as nested TOML lists, row-major) and sorts them by when
  they are set: FMI 3 structural parameters in configuration mode, the others before initialisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.fmi.archive import FmuInputError
from smcilc.cosim.fmi.description import FmuDescription, Variable, split_element

_INT_RANGES = {
    "Int8": (-(2**7), 2**7 - 1), "UInt8": (0, 2**8 - 1), "Int16": (-(2**15), 2**15 - 1), "UInt16": (0, 2**16 - 1),
    "Int32": (-(2**31), 2**31 - 1), "UInt32": (0, 2**32 - 1), "Int64": (-(2**63), 2**63 - 1),
    "UInt64": (0, 2**64 - 1), "Integer": (-(2**31), 2**31 - 1),
}
SETTABLE_CAUSALITIES = ("parameter", "structuralParameter", "input")


class VariableError(FmuInputError):
    """A variable named in the scenario does not exist in the FMU or cannot play the role asked of it."""


@dataclass(frozen=True)
class Port:
    """A scalar the master writes or reads each sample.

    Attributes
    ----------
    name : str
        As the scenario wrote it (``"u"``, ``"u[2]"``).
    variable : Variable
        The declared variable (for an array element, the whole array).
    index : int
        Flat row-major position of the element in the array (0 for a scalar).
    size : int
        Number of elements of the variable (1 for a scalar).
    """

    name: str
    variable: Variable
    index: int = 0
    size: int = 1

    @property
    def value_reference(self) -> int:
        return self.variable.value_reference


_ROLES = {"plant.input": "the control input", "plant.disturbance": "the disturbance", "plant.output": "the output"}


def check_distinct(ports: list[tuple[str, Port | None]]) -> None:
    """Refuse two roles (scenario key -> port: input, disturbance, output) on one value of the FMU.

    One value is one variable element: the same name, or an alias (another name with the same type and value
    reference: FMI 2 declares aliases so), or the same element of an array.  An output on the input's value
    would echo the input, and a disturbance on it would overwrite the control input.  ``ports`` is a list of
    (key, port) pairs: with several channels a key appears once per channel (several inputs under
    ``plant.input``), and two channels of one key must be distinct values too.

    Raises
    ------
    VariableError
        Naming both keys, both variables and the value reference they share.
    """
    seen: dict[tuple, tuple[str, Port]] = {}
    for key, port in ports:
        if port is None:
            continue
        value = (port.variable.type, port.value_reference, port.index)
        if value in seen:
            other_key, other = seen[value]
            role = _ROLES.get(other_key, other_key)
            what = (f"is {role} itself ('{other_key}')" if other.name == port.name else
                    f"is an alias of {role} {other.name!r} ('{other_key}': value reference {port.value_reference})")
            raise VariableError(f"key '{key}': {port.name!r} {what}; the input, disturbance and output must be "
                                "distinct variables")
        seen[value] = (key, port)


def _choices(names: list[str]) -> str:
    if not names:
        return "none"
    shown = names[:40]
    return ", ".join(shown) + (f", ... ({len(names)} in all)" if len(names) > len(shown) else "")


def _fail(desc: FmuDescription, key: str, message: str, choices: list[str] | None = None) -> VariableError:
    """``key 'plant.x': <message> in plant.fmu``; a ``key`` containing ``": "`` (a file and an entry) is used as is."""
    tail = "" if choices is None else f"; valid choices: {_choices(choices)}"
    where = key if ": " in key else f"key '{key}'"
    return VariableError(f"{where}: {message} in {Path(desc.path).name}{tail}")


def _lookup(desc: FmuDescription, name: str, key: str, choices: list[str], values: dict | None = None
            ) -> tuple[Variable, int, int]:
    """(variable, flat index, size) for a name or an array element ``name[i,j]``."""
    var = desc.variable(name)
    if var is not None:
        shape = desc.shape(var, values)
        if shape:
            raise _fail(desc, key, f"{name!r} is an array of shape {shape}; name one element, e.g. "
                                   f"{desc.elements(var, values)[0]!r}", choices)
        return var, 0, 1
    base, index = split_element(name)
    var = desc.variable(base) if index else None
    if var is None or not var.is_array:
        raise _fail(desc, key, f"no variable {name!r}", choices)
    shape = desc.shape(var, values)
    if len(index) != len(shape) or any(not 1 <= i <= s for i, s in zip(index, shape, strict=True)):
        raise _fail(desc, key, f"{name!r}: index out of range for {base!r} of shape {shape} (indices are 1-based)",
                    choices)
    flat = int(np.ravel_multi_index(tuple(i - 1 for i in index), shape))
    return var, flat, int(np.prod(shape))


def resolve_io(desc: FmuDescription, name: str, role: str, key: str, values: dict | None = None,
               allow_local: bool = False) -> Port:
    """Check a control input, disturbance or output choice and return its :class:`Port`.

    Parameters
    ----------
    role : {"input", "output"}
    key : str
        The scenario key, for messages (``"plant.input"``).
    values : dict, optional
        Structural parameter values that size arrays.
    allow_local : bool
        Accept a local variable as the output (the user asked for it explicitly).
    """
    causalities = ("output", "local") if role == "output" and allow_local else (role,)
    choices = [n for c in causalities for n in desc.candidates(c)]
    var, index, size = _lookup(desc, name, key, choices, values)
    if var.causality not in causalities:
        hint = ""
        if role == "output" and var.causality == "local":
            hint = " (to learn on a local variable, set plant.allow_local_output = true)"
        raise _fail(desc, key, f"{name!r} has causality {var.causality}, expected {' or '.join(causalities)}{hint}",
                    choices)
    if not var.is_real:
        raise _fail(desc, key, f"{name!r} has type {var.type}; the {role} must be of a real type "
                               f"({'/'.join(t for t in ('Real', 'Float64', 'Float32'))})", choices)
    return Port(name=name, variable=var, index=index, size=size)


# -- start values --------------------------------------------------------------------------------------------
def scalar_value(var: Variable, value, where: str, desc: FmuDescription,
                 error: type[VariableError] = VariableError):
    """``value`` as set for the scalar ``var``: type, integer range, enumeration item (by name or value) checked.

    ``where`` names the entry in messages: a scenario key (``plant.start_values."k"``) or a file and an entry
    (``set.ssv: parameter 'k'``); failures raise ``error``.
    """
    try:
        return _scalar(var, value, where, desc)
    except VariableError as exc:
        raise error(str(exc)) from None


def _scalar(var: Variable, value, where: str, desc: FmuDescription):
    kind = var.type
    if kind in ("Real", "Float64", "Float32"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _fail(desc, where, f"{var.name!r} is {kind}: expected a finite number, found {value!r}")
        return float(value)
    if kind in _INT_RANGES:
        lo, hi = _INT_RANGES[kind]
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise _fail(desc, where, f"{var.name!r} is {kind}: expected an integer in [{lo}, {hi}], found {value!r}")
        return value
    if kind == "Boolean":
        if not isinstance(value, bool):
            raise _fail(desc, where, f"{var.name!r} is Boolean: expected true or false, found {value!r}")
        return value
    if kind == "String":
        if not isinstance(value, str):
            raise _fail(desc, where, f"{var.name!r} is String: expected a string, found {value!r}")
        return value
    if kind == "Enumeration":
        items = dict(var.items)
        if isinstance(value, str) and value in items:
            return items[value]
        if isinstance(value, int) and not isinstance(value, bool) and (not items or value in items.values()):
            return value
        allowed = ", ".join(f"{n} ({v})" for n, v in var.items) or "integers"
        raise _fail(desc, where, f"{var.name!r} is an enumeration: expected one of {allowed}, found {value!r}")
    if kind == "Binary":
        try:
            return bytes.fromhex(value) if isinstance(value, str) else None
        except ValueError:
            pass
        raise _fail(desc, where, f"{var.name!r} is Binary: expected a hex string such as \"0a1b\", found {value!r}")
    raise _fail(desc, where, f"{var.name!r} has type {kind}, which has no start value to set")


def _flatten(value, shape: tuple[int, ...], where: str, var: Variable, desc: FmuDescription) -> list:
    """Nested TOML lists -> a flat row-major list, checking the shape."""
    if not shape:
        if isinstance(value, list):
            raise _fail(desc, where, f"{var.name!r} is a scalar: expected one value, found a list")
        return [value]
    if not isinstance(value, list) or len(value) != shape[0]:
        found = f"a list of {len(value)}" if isinstance(value, list) else repr(value)
        raise _fail(desc, where, f"{var.name!r} has shape {shape}: expected nested lists of that shape "
                                 f"(row-major), found {found}")
    return [x for item in value for x in _flatten(item, shape[1:], where, var, desc)]


@dataclass(frozen=True)
class StartSettings:
    """Typed start values by when they are set.

    Attributes
    ----------
    configuration : tuple of (Variable, list)
        FMI 3 structural parameters, set in configuration mode right after instantiation.
    instantiated : tuple of (Variable, list)
        Everything else, set before ``enterInitializationMode`` (and again in initialisation mode).
    structural : dict
        Structural parameter name -> value, for array shapes.
    """

    configuration: tuple = ()
    instantiated: tuple = ()
    structural: dict | None = None


def start_settings(desc: FmuDescription, start_values: dict) -> StartSettings:
    """Check the ``start_values`` table against the FMU and convert it to typed values.

    Raises
    ------
    VariableError
        For an unknown, unsettable or wrongly typed/shaped entry; names the key and lists the settable
        variables.
    """
    settable = [v.name for v in desc.variables if is_settable(v)]
    structural: dict = {}
    entries = []
    for name in start_values:
        where = f'plant.start_values."{name}"'
        var = desc.variable(name)
        if var is None:
            raise _fail(desc, where, f"no variable {name!r}", settable)
        if not is_settable(var):
            raise _fail(desc, where, f"{name!r} ({var.causality}, {var.variability}"
                                     f"{', initial ' + var.initial if var.initial else ''}) cannot be set", settable)
        entries.append((name, var))
    for name, var in entries:  # structural parameters first: they size the arrays
        if var.causality == "structuralParameter":
            value = _scalar(var, start_values[name], f'plant.start_values."{name}"', desc)
            structural[name] = value
    configuration, instantiated = [], []
    for name, var in entries:
        where = f'plant.start_values."{name}"'
        shape = desc.shape(var, structural)
        values = [_scalar(var, x, where, desc) for x in _flatten(start_values[name], shape, where, var, desc)]
        (configuration if var.causality == "structuralParameter" else instantiated).append((var, values))
    return StartSettings(configuration=tuple(configuration), instantiated=tuple(instantiated), structural=structural)


def is_settable(var: Variable) -> bool:
    """Can a start value be set: not a constant or clock; an input or (structural) parameter not calculated, or
    a variable with initial exact/approx."""
    if var.variability == "constant" or var.type == "Clock":
        return False
    if var.causality in SETTABLE_CAUSALITIES:
        return var.initial != "calculated"
    return var.initial in ("exact", "approx")


def port_attributes(port: Port, settings: StartSettings) -> dict:
    """The declared scale of a port's element: ``name``, ``nominal``, ``min``, ``max``, ``unit`` and ``start``.

    ``start`` is the scenario's start value when ``start_values`` sets the variable, else the declared start
    (the element's, for an array); None where nothing is declared or it is not a number.
    """
    var = port.variable
    start = None
    given = [values for v, values in settings.instantiated if v.value_reference == var.value_reference]
    if given:
        start = given[0][port.index if len(given[0]) > port.index else 0]
    elif var.start not in (None, ""):
        parts = var.start.split()
        start = parts[port.index if len(parts) > port.index else 0]
    try:
        start = None if start is None else float(start)
    except (TypeError, ValueError):
        start = None
    if start is not None and not math.isfinite(start):
        start = None
    return {"name": port.name, "nominal": var.nominal, "min": var.min, "max": var.max, "unit": var.unit,
            "start": start}
