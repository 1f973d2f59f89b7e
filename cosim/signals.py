"""Reference trajectories and trial disturbances (pure, seeded functions).

Indexing: a reference ``y_d`` is indexed like the output, samples ``t = 1..N`` (``d..N-1+d``
for a plant of relative degree ``d``); a disturbance ``tau`` is indexed like the input,
samples ``t = 0..N-1`` (plus ``d - 1`` past the horizon for ``d >= 2``). ``t`` counts
samples (the paper's examples use the sample index as time).

Randomness: trial ``k`` of a campaign with seed ``s`` draws from
``numpy.random.default_rng([s, k])``, so every trial is reproducible from the seed and
independent of how many trials were run before it.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.io import CsvTable, FileFormatError, read_csv

__all__ = [
    "DISTURBANCE_KINDS",
    "Disturbance",
    "csv_column",
    "csv_table",
    "expression_reference",
    "gantry_reference",
    "injection_reference",
    "paper_example1_disturbance",
    "paper_example2_disturbance",
    "trial_rng",
]


# --------------------------------------------------------------------------- references


def gantry_reference(N: int = 11, start: int = 1) -> np.ndarray:
    """Gantry X-axis reference ``y_d(t) = 0.06 sin(2t - pi/3)`` at ``t = start..start+N-1`` (``1..N``)."""
    t = np.arange(start, start + N, dtype=float)
    return 0.06 * np.sin(2.0 * t - np.pi / 3.0)


def injection_reference(N: int = 200, start: int = 1) -> np.ndarray:
    """Injection-moulding nozzle-pressure reference at ``t = start..start+N-1`` (``1..N``).

    ``200`` for ``t <= 100``, ``200 + 5 (t - 100)`` for ``100 < t <= 120`` and ``300``
    for ``t > 120`` (the paper defines it up to ``t = 200``).
    """
    t = np.arange(start, start + N, dtype=float)
    return np.where(t <= 100, 200.0, np.where(t <= 120, 200.0 + 5.0 * (t - 100.0), 300.0))


_BINARY_OPS: dict[type, Callable] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Mod: operator.mod,
    ast.Pow: operator.pow,
}
_UNARY_OPS: dict[type, Callable] = {ast.USub: operator.neg, ast.UAdd: operator.pos}
_COMPARE_OPS: dict[type, Callable] = {
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}
# every allowed function with its number of (positional, array or scalar) arguments: a ufunc's
# next positional argument would be its ``out`` array, so the count is enforced, never passed through
_ARITY = {
    **dict.fromkeys(("sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh", "exp", "log",
                     "log10", "sqrt", "abs", "sign", "floor", "ceil"), 1),
    **dict.fromkeys(("arctan2", "minimum", "maximum", "mod", "heaviside"), 2),
    **dict.fromkeys(("where", "clip"), 3),
}
_FUNCTIONS: dict[str, Callable] = {name: getattr(np, name) for name in _ARITY}
_CONSTANTS = {"pi": np.float64(math.pi), "e": np.float64(math.e)}
MAX_EXPRESSION_CHARS = 10_000


def _evaluate(node: ast.AST, t: np.ndarray) -> np.ndarray | float:
    if isinstance(node, ast.Expression):
        return _evaluate(node.body, t)
    if isinstance(node, ast.Constant):
        if type(node.value) not in (int, float):
            raise InputError(f"constant {node.value!r} is not allowed in expression")
        return np.float64(node.value)  # numpy floats: no big-int arithmetic, inf on overflow
    if isinstance(node, ast.Name):
        if node.id == "t":
            return t
        if node.id in _CONSTANTS:
            return _CONSTANTS[node.id]
        raise InputError(f"name {node.id!r} is not allowed in expression")
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY_OPS:
        return _BINARY_OPS[type(node.op)](_evaluate(node.left, t), _evaluate(node.right, t))
    if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY_OPS:
        return _UNARY_OPS[type(node.op)](_evaluate(node.operand, t))
    if isinstance(node, ast.Compare):
        left = _evaluate(node.left, t)
        result: np.ndarray | bool = True
        for op, comparator in zip(node.ops, node.comparators, strict=True):
            if type(op) not in _COMPARE_OPS:
                raise InputError(f"comparison {type(op).__name__} is not allowed in expression")
            right = _evaluate(comparator, t)
            result = np.logical_and(result, _COMPARE_OPS[type(op)](left, right))
            left = right
        return np.asarray(result, dtype=float)
    if isinstance(node, ast.Call):
        name = getattr(node.func, "id", None)  # None unless a plain name is called
        if name not in _FUNCTIONS:
            raise InputError(f"call of {ast.unparse(node.func)!r} is not allowed in expression; allowed: "
                             + ", ".join(_FUNCTIONS))
        if node.keywords:
            raise InputError(f"keyword arguments are not allowed in expression ({ast.unparse(node)!r})")
        if len(node.args) != _ARITY[name] or any(isinstance(arg, ast.Starred) for arg in node.args):
            raise InputError(f"{name}() takes {_ARITY[name]} argument(s), found {len(node.args)} "
                             f"in {ast.unparse(node)!r}")
        args = [_evaluate(arg, t) for arg in node.args]
        return _FUNCTIONS[name](*args)
    raise InputError(f"syntax {type(node).__name__} is not allowed in expression")


def expression_reference(expr: str, t: np.ndarray) -> np.ndarray:
    """Evaluate a restricted math expression of ``t``.

    Allowed: numbers, ``t``, ``pi``, ``e``, arithmetic (``+ - * / // % **``),
    comparisons (giving 0/1) and calls of whitelisted numpy functions (``sin``, ``cos``,
    ``tan``, ``exp``, ``log``, ``sqrt``, ``abs``, ``tanh``, ``where``, ``minimum``,
    ``maximum``, ``clip``, ...) with exactly their number of positional arguments (no
    keywords, no ``out``). The expression is parsed with :mod:`ast` and interpreted node
    by node; nothing is passed to ``eval``. It must give a finite value at every sample.

    Parameters
    ----------
    expr : str
        Expression, e.g. ``"0.06*sin(2*t - pi/3)"``.
    t : numpy.ndarray
        Sample times.

    Returns
    -------
    numpy.ndarray
        Values, same shape as ``t`` (a constant expression is broadcast).

    Raises
    ------
    InputError
        On a syntax error, any disallowed name, syntax or argument count, or a non-finite
        value (the message names it).
    """
    if not isinstance(expr, str) or len(expr) > MAX_EXPRESSION_CHARS:
        raise InputError(f"expression must be a string of at most {MAX_EXPRESSION_CHARS} characters")
    try:
        tree = ast.parse(expr, mode="eval")
    except (SyntaxError, ValueError) as exc:  # ValueError: NUL bytes in the source
        raise InputError(f"invalid expression {expr[:60]!r}: {getattr(exc, 'msg', exc)}") from None
    except (RecursionError, MemoryError):
        raise InputError(f"expression is nested too deeply: {expr[:60]!r}...") from None
    tt = np.array(t, dtype=float)  # a private copy: nothing in the expression can change the caller's t
    try:
        with np.errstate(all="ignore"):
            value = np.asarray(_evaluate(tree, tt), dtype=float)
    except RecursionError:
        raise InputError(f"expression is nested too deeply: {expr[:60]!r}...") from None
    if value.shape not in ((), tt.shape):
        raise InputError(f"expression {expr[:60]!r} gives shape {value.shape}, expected {tt.shape}")
    values = np.broadcast_to(value, tt.shape).copy()
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise InputError(f"expression {expr[:60]!r} is not finite at sample {bad[0] + 1} of {values.size} "
                         f"(t = {tt[bad[0]]:g}: {values[bad[0]]})")
    return values


# ------------------------------------------------------------------------------- CSV


def _read_csv_table(path: str | Path) -> tuple[CsvTable, np.ndarray]:
    """A headed CSV file whose every value is a finite number, and those values (rows, columns).

    A ``nan`` in a disturbance file is the file's fault, not the FMU's.  Errors (:func:`smcilc.cosim.io.read_csv`:
    file, line and column, never a cell's content) are :class:`InputError`.
    """
    try:
        table = read_csv(path, what="CSV file")
        return table, table.array()
    except FileFormatError as exc:
        raise InputError(str(exc)) from None


def csv_table(path: str | Path) -> tuple[list[str], np.ndarray]:
    """A headed numeric CSV file: (column names, array of shape (rows, columns)); every value a finite number.

    Raises
    ------
    InputError
        As :func:`csv_column` (missing file, not UTF-8, a field that is not a finite number, ragged rows).
    """
    table, data = _read_csv_table(path)
    return list(table.header), data


def csv_column(path: str | Path, column: str) -> np.ndarray:
    """One numeric column of a CSV file with a header row.

    Parameters
    ----------
    path : str or pathlib.Path
        CSV file.
    column : str
        Column name from the header.

    Returns
    -------
    numpy.ndarray, shape (rows,)

    Raises
    ------
    InputError
        If the file does not exist or is not UTF-8, the column is missing (the message lists
        the available columns when the header looks like column names), or a value is not a
        finite number (the message names line and column).
    """
    table, data = _read_csv_table(path)
    try:
        return data[:, table.index(column)].copy()
    except FileFormatError as exc:
        raise InputError(str(exc)) from None


# ----------------------------------------------------------------------- disturbances


def trial_rng(seed: int, k: int) -> np.random.Generator:
    """Generator of trial ``k`` of a campaign: ``default_rng([seed, k])``."""
    if int(seed) < 0 or int(k) < 0:
        raise ValueError(f"seed and trial must be non-negative, got seed={seed}, k={k}")
    return np.random.default_rng([int(seed), int(k)])


def paper_example1_disturbance(N: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Gantry disturbance of paper section 4.1.2.

    ``tau(t, k) = sin(0.05 pi t) + 2 dv(t, k) + 0.5 cos(0.02 pi k)`` with
    ``dv(t, k) ~ U[-0.05, 0.05]`` i.i.d. per sample and trial (the paper says each
    element "varies arbitrarily" in that interval; uniform is our choice), at
    ``t = 0..N-1``. Hence ``|tau| <= 1 + 0.1 + 0.5 = 1.6``.
    """
    t = np.arange(N, dtype=float)
    dv = rng.uniform(-0.05, 0.05, size=N)
    return np.sin(0.05 * np.pi * t) + 2.0 * dv + 0.5 * np.cos(0.02 * np.pi * k)


def paper_example2_disturbance(N: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Injection-moulding disturbance ``w(t, k) = 5 sin(v1 0.1 t + v2 0.2 k)``.

    ``v1, v2 ~ U[0, 1]``: the paper only says they "vary arbitrarily" in [0, 1]. Kind
    ``paper_example2`` draws them once per trial (our default reading), kind
    ``paper_example2_fixed_upsilon`` once per campaign (the draw of trial 0, so the
    iteration dependence is only ``0.2 v2 k``). ``t = 0..N-1``, ``|w| <= 5``.
    """
    t = np.arange(N, dtype=float)
    v1, v2 = rng.uniform(0.0, 1.0, size=2)
    return 5.0 * np.sin(v1 * 0.1 * t + v2 * 0.2 * k)


_GENERATORS: dict[str, Callable[[int, int, np.random.Generator], np.ndarray]] = {
    "paper_example1": paper_example1_disturbance,
    "paper_example2": paper_example2_disturbance,
    "paper_example2_fixed_upsilon": paper_example2_disturbance,
}
_DRAWN_PER_CAMPAIGN = ("paper_example2_fixed_upsilon",)  # their random numbers come from trial 0's generator
DISTURBANCE_KINDS = ("none", "paper_example1", "paper_example2", "paper_example2_fixed_upsilon", "csv")


@dataclass(frozen=True)
class Disturbance:
    """Per-trial disturbance source ``tau(0..N-1, k)``.

    Parameters
    ----------
    kind : {"none", "paper_example1", "paper_example2", "csv"}
        Source of the samples.
    n_samples : int
        Trial length ``N``.
    seed : int, default 0
        Campaign seed for the random kinds (trial ``k`` uses ``trial_rng(seed, k)``).
    csv_path : str, optional
        File for ``kind="csv"``.
    csv_column : str, optional
        For ``kind="csv"``: if given, that single column is used for **every** trial;
        if omitted, the file's columns in header order are trials ``0, 1, ...`` and
        asking for a trial beyond the last column is an error. The file must have
        exactly ``n_samples`` data rows.

    Raises
    ------
    ValueError
        On an unknown kind, a missing CSV path, or a CSV of the wrong shape.
    """

    kind: str
    n_samples: int
    seed: int = 0
    csv_path: str | None = None
    csv_column: str | None = None
    _table: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise ValueError(f"disturbance kind must be one of {DISTURBANCE_KINDS}, got {self.kind!r}")
        if int(self.n_samples) < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        if int(self.seed) < 0:
            raise ValueError(f"seed must be non-negative, got {self.seed}")
        if self.kind != "csv":
            if self.csv_path is not None or self.csv_column is not None:
                raise ValueError(f"csv_path/csv_column are only used with kind='csv', not {self.kind!r}")
            return
        if self.csv_path is None:
            raise ValueError("kind='csv' needs csv_path")
        if self.csv_column is not None:
            table = csv_column(self.csv_path, self.csv_column)[:, None]
        else:
            table = csv_table(self.csv_path)[1]
        if table.shape[0] != self.n_samples:
            raise InputError(
                f"{self.csv_path}: expected {self.n_samples} data rows (one per sample), got {table.shape[0]}"
            )
        object.__setattr__(self, "_table", table)

    def trial(self, k: int) -> np.ndarray:
        """Disturbance samples ``tau(0..N-1, k)`` of trial ``k >= 0``."""
        if int(k) < 0:
            raise ValueError(f"trial index must be non-negative, got {k}")
        if self.kind == "none":
            return np.zeros(self.n_samples)
        if self.kind == "csv":
            assert self._table is not None
            if self.csv_column is not None:
                return self._table[:, 0].copy()
            if k >= self._table.shape[1]:
                raise InputError(
                    f"{self.csv_path}: trial {k} requested but the file has only {self._table.shape[1]} trial columns"
                )
            return self._table[:, k].copy()
        draw = 0 if self.kind in _DRAWN_PER_CAMPAIGN else k
        return _GENERATORS[self.kind](self.n_samples, int(k), trial_rng(self.seed, draw))

    def to_dict(self) -> dict:
        """JSON-able settings of the disturbance source."""
        return {
            "kind": self.kind,
            "n_samples": int(self.n_samples),
            "seed": int(self.seed),
            "csv_path": self.csv_path,
            "csv_column": self.csv_column,
        }
