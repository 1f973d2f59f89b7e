"""Plant specifications: one TOML file per plant, validated on load.

A spec holds everything needed to generate an FMU: the kind of plant, its
sample time, the matrices (A, Bu, Btau, C, x0 for a discrete-time linear
plant; C, x0, a C right-hand side and parameters for a continuous-time
nonlinear one), the optional direct feedthrough ``y = C x + D u + Dtau tau``
(scalars ``D`` and ``Dtau`` in ``[matrices]``, both kinds, default 0), variable
units and descriptions, and where the model comes from.  See
``fmus/specs/*.toml`` for the bundled plants.

A plant with several channels names them: ``inputs = ["u1", "u2"]`` and ``outputs = ["y1", "y2"]`` (default
``["u"]`` and ``["y"]``; the disturbance is always ``tau``); ``C`` is then a p x nx matrix, a discrete plant's
``Bu`` an nx x m matrix, and the right-hand side takes the inputs as an array (``const double *u``).  Direct
feedthrough is for SISO plants only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcilc.cosim.io import FileFormatError, read_toml

SPEC_DIR = Path(__file__).parent / "specs"
KINDS = ("discrete_linear", "continuous_nonlinear")
VARIABLES = ("u", "tau", "y")
"""The variables of a SISO plant (the default ``inputs``, the disturbance, the default ``outputs``)."""
DISTURBANCE = "tau"


class SpecError(ValueError):
    """A plant specification file is invalid; the message names file and field."""


@dataclass(frozen=True)
class Parameter:
    """A physical parameter of a nonlinear plant, exposed as an FMU parameter."""

    name: str
    value: float
    unit: str
    description: str


@dataclass(frozen=True)
class PlantSpec:
    """A validated plant specification.

    Attributes
    ----------
    name : str
        Plant name, also the FMU model identifier.
    kind : str
        ``"discrete_linear"`` or ``"continuous_nonlinear"``.
    sample_time : float
        ILC sample time (FMU communication step).
    C, x0 : ndarray
        Output row (a p x nx matrix with several outputs) and initial state (length ``nx``).
    inputs, outputs : tuple of str
        The control inputs and outputs (``("u",)`` and ``("y",)`` for a SISO plant).
    D, Dtau : float
        Direct feedthrough of ``u`` and ``tau`` to ``y`` (``y = C x + D u + Dtau tau``); 0 for the
        bundled plants, whose generated sources do not depend on them then.
    A, Bu, Btau : ndarray or None
        Discrete-time matrices (linear plants only).
    rhs_source : str or None
        C code of ``plant_rhs`` (nonlinear plants only).
    """

    path: Path
    name: str
    description: str
    source: str
    kind: str
    sample_time: float
    time_unit: str
    state_names: tuple[str, ...]
    units: dict[str, str]
    descriptions: dict[str, str]
    C: np.ndarray
    x0: np.ndarray
    D: float = 0.0
    Dtau: float = 0.0
    A: np.ndarray | None = None
    Bu: np.ndarray | None = None
    Btau: np.ndarray | None = None
    substeps: int = 1
    rhs_source: str | None = None
    parameters: tuple[Parameter, ...] = field(default_factory=tuple)
    inputs: tuple[str, ...] = ("u",)
    outputs: tuple[str, ...] = ("y",)

    @property
    def nx(self) -> int:
        """Number of states."""
        return int(self.C.shape[-1])

    @property
    def mimo(self) -> bool:
        """Several inputs or outputs (``C`` a matrix, ``Bu`` a matrix for a discrete plant)."""
        return len(self.inputs) > 1 or len(self.outputs) > 1

    @property
    def C_rows(self) -> np.ndarray:
        """``C`` as a p x nx matrix (one row for a SISO plant)."""
        return np.atleast_2d(self.C)

    @property
    def Bu_columns(self) -> np.ndarray | None:
        """A discrete plant's ``Bu`` as an nx x m matrix (one column for a SISO plant)."""
        return None if self.Bu is None else self.Bu.reshape(self.nx, -1)

    @property
    def has_feedthrough(self) -> bool:
        """True when ``y`` depends on ``u`` or ``tau`` at the same instant (``D`` or ``Dtau`` non-zero)."""
        return self.D != 0.0 or self.Dtau != 0.0

    @property
    def is_discrete(self) -> bool:
        """True for a discrete-time plant (doStep must use the sample time)."""
        return self.kind == "discrete_linear"


def _fail(path: Path, key: str, message: str) -> SpecError:
    return SpecError(f"{path}: field '{key}': {message}")


def _array(path: Path, data: dict, key: str, ndim: int) -> np.ndarray:
    section, _, name = key.rpartition(".")
    table = data.get(section, {}) if section else data
    if name not in table:
        raise _fail(path, key, "missing")
    try:
        value = np.array(table[name], dtype=float)
    except (TypeError, ValueError) as exc:
        raise _fail(path, key, f"expected a {'matrix' if ndim == 2 else 'vector'} of numbers ({exc})") from None
    if value.ndim != ndim:
        raise _fail(path, key, f"expected a {ndim}-dimensional array, found shape {value.shape}")
    if value.size == 0:
        raise _fail(path, key, "is empty")
    if not np.all(np.isfinite(value)):
        raise _fail(path, key, "contains non-finite entries (nan or inf)")
    return value


def _scalar(path: Path, data: dict, key: str) -> float:
    """An optional finite number in ``[matrices]`` (default 0)."""
    value = data.get("matrices", {}).get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, f"matrices.{key}", f"expected a finite number (a SISO feedthrough gain), found {value!r}")
    return float(value)


def _string(path: Path, data: dict, key: str, default: str | None = None) -> str:
    value = data.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise _fail(path, key, f"expected a non-empty string, found {value!r}")
    return value


def _names(path: Path, data: dict, key: str, default: str) -> tuple[str, ...]:
    """``inputs`` / ``outputs``: distinct C identifiers (default one, ``u`` / ``y``), never ``tau``."""
    value = data.get(key, [default])
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise _fail(path, key, f"expected a non-empty list of variable names, found {value!r}")
    for i, name in enumerate(value):
        _identifier(path, key, name)
        if name == DISTURBANCE or name in value[:i]:
            raise _fail(path, key, f"{name!r} is " + ("the disturbance's name" if name == DISTURBANCE else
                                                     "listed twice"))
    return tuple(value)


def _identifier(path: Path, key: str, value: str) -> str:
    if not (value.isidentifier() and value.isascii()):
        raise _fail(path, key, f"expected a C identifier (letters, digits, '_'), found {value!r}")
    return value


def load_spec(path: str | Path) -> PlantSpec:
    """Read and validate a plant specification.

    Parameters
    ----------
    path : str or Path
        A ``.toml`` spec file.

    Returns
    -------
    PlantSpec

    Raises
    ------
    SpecError
        If the file cannot be read or any field is invalid; the message names
        the file and the field.
    """
    path = Path(path)
    try:
        data = read_toml(path, "plant spec")
    except FileFormatError as exc:
        raise SpecError(str(exc)) from None

    name = _identifier(path, "name", _string(path, data, "name"))
    kind = _string(path, data, "kind")
    if kind not in KINDS:
        raise _fail(path, "kind", f"expected one of {', '.join(KINDS)}, found {kind!r}")
    h = data.get("sample_time")
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or h <= 0:
        raise _fail(path, "sample_time", f"expected a positive finite number, found {h!r}")

    inputs, outputs = _names(path, data, "inputs", "u"), _names(path, data, "outputs", "y")
    C = _array(path, data, "matrices.C", 1 if len(outputs) == 1 else 2)
    if C.ndim == 2 and C.shape[0] != len(outputs):
        raise _fail(path, "matrices.C", f"expected {len(outputs)} rows (one per output), found {C.shape[0]}")
    x0 = _array(path, data, "matrices.x0", 1)
    nx = C.shape[-1]
    if x0.size != nx:
        raise _fail(path, "matrices.x0", f"expected {nx} entries (the length of C), found {x0.size}")
    states = data.get("state_names", [f"x{i + 1}" for i in range(nx)])
    if not isinstance(states, list) or len(states) != nx or not all(isinstance(s, str) for s in states):
        raise _fail(path, "state_names", f"expected a list of {nx} strings, found {states!r}")

    units = data.get("units", {})
    descriptions = data.get("descriptions", {})
    for table_key, table in (("units", units), ("descriptions", descriptions)):
        if not isinstance(table, dict):
            raise _fail(path, table_key, "expected a table")
        names = (*inputs, DISTURBANCE, *outputs)
        unknown = sorted(set(table) - set(names))
        if unknown:
            raise _fail(path, f"{table_key}.{unknown[0]}", f"unknown variable; allowed: {', '.join(names)}")

    common = dict(
        path=path, name=name, kind=kind, sample_time=float(h),
        description=_string(path, data, "description"), source=_string(path, data, "source"),
        time_unit=_string(path, data, "time_unit", "s"), state_names=tuple(states),
        units={v: str(units.get(v, "1")) for v in (*inputs, DISTURBANCE, *outputs)},
        descriptions={v: str(descriptions.get(v, "")) for v in (*inputs, DISTURBANCE, *outputs)}, C=C, x0=x0,
        D=_scalar(path, data, "D"), Dtau=_scalar(path, data, "Dtau"), inputs=inputs, outputs=outputs,
    )
    if (common["D"] or common["Dtau"]) and (len(inputs) > 1 or len(outputs) > 1):
        raise _fail(path, "matrices.D", "direct feedthrough (D, Dtau) is for plants with one input and one output")
    if kind == "discrete_linear":
        A = _array(path, data, "matrices.A", 2)
        if A.shape[0] != A.shape[1]:
            raise _fail(path, "matrices.A", f"expected a square matrix, found shape {A.shape}")
        if A.shape[0] != nx:
            raise _fail(path, "matrices.A", f"expected {nx}x{nx} (the length of C), found {A.shape}")
        vectors = {}
        for key in ("Bu", "Btau"):
            matrix = key == "Bu" and len(inputs) > 1
            vec = _array(path, data, f"matrices.{key}", 2 if matrix else 1)
            if matrix and vec.shape != (nx, len(inputs)):
                raise _fail(path, f"matrices.{key}", f"expected {nx} x {len(inputs)} (states x inputs), found shape "
                                                     f"{vec.shape}")
            if not matrix and vec.size != nx:
                raise _fail(path, f"matrices.{key}", f"expected {nx} entries (the size of A), found {vec.size}")
            vectors[key] = vec
        return PlantSpec(A=A, **vectors, **common)

    substeps = data.get("substeps")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise _fail(path, "substeps", f"expected a positive integer, found {substeps!r}")
    rhs_name = _string(path, data, "rhs_file")
    rhs_path = path.parent / rhs_name
    try:
        rhs_source = rhs_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise _fail(path, "rhs_file", f"cannot read {rhs_path} ({exc.strerror})") from None
    if "plant_rhs" not in rhs_source:
        raise _fail(path, "rhs_file", f"{rhs_path} does not define plant_rhs")
    params = []
    table = data.get("parameters", {})
    if not isinstance(table, dict):
        raise _fail(path, "parameters", "expected a table")
    for pname, entry in table.items():
        key = f"parameters.{pname}"
        _identifier(path, key, pname)
        value = entry.get("value") if isinstance(entry, dict) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _fail(path, f"{key}.value", f"expected a finite number, found {value!r}")
        params.append(Parameter(pname, float(value), str(entry.get("unit", "1")), str(entry.get("description", ""))))
    return PlantSpec(substeps=substeps, rhs_source=rhs_source, parameters=tuple(params), **common)


def bundled_spec_paths() -> dict[str, Path]:
    """Bundled plant specs by name, in alphabetical order."""
    return {p.stem: p for p in sorted(SPEC_DIR.glob("*.toml"))}


def bundled_specs() -> list[PlantSpec]:
    """Load every bundled plant spec."""
    return [load_spec(p) for p in bundled_spec_paths().values()]
