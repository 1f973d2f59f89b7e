"""The files smcilc reads and writes: atomic writes, sha256, TOML, CSV, JSON and the file-format versions.

The bottom of the package: the standard library and numpy only, nothing of smcilc, so every layer (the
plant builder, the master, ``optim``, ``reports``) uses the same few functions.

Atomic writes
    :func:`atomic_path` yields a temporary name beside the target (``.NAME.XXXX.partial``); when the block
    succeeds the file is flushed to disk (``fsync``), renamed over the target and the folder is flushed
    too, so that after a crash, a kill or a power cut a reader finds the old file or the new one, never a
    half-written one.  When the block raises, the temporary file is removed and the target is untouched.
    :func:`write_text_atomic` and :func:`write_json` write through it.

JSON, and the one rule for non-finite numbers
    Every JSON file smcilc writes (certificates, manifests of result sets, regression records and baselines,
    sweeps, checkpoints, FMU sidecars, benchmark reports) is strict JSON written by :func:`dumps`.  JSON has
    no infinity and no NaN, so:

    **a float that is not finite is written as one of the strings** ``"inf"``, ``"-inf"``, ``"nan"``;
    ``null`` **means a value that does not exist** (Python ``None``).

    :func:`loads` and :func:`read_json` read the three strings back as floats, so an infinite bound
    round-trips and stays distinct from a missing value.  (No field smcilc writes holds one of these three
    texts as a string.)  Strings rather than ``Infinity``/``NaN`` literals because those are not JSON
    (``jq``, JavaScript and most other parsers refuse them) and because certificates have always used the
    strings: they stay byte-identical.  Before the rule, manifests and regression records wrote ``null``
    for infinity; none of the bundled baselines holds a non-finite number, so they read unchanged.
    Beyond that, :func:`to_json_data` turns numpy scalars into Python numbers, arrays into nested lists,
    tuples into lists, paths into strings and dict keys into strings; anything else is a ``TypeError``.

CSV
    :func:`read_csv` reads a headed table into a :class:`CsvTable` whose columns are parsed on request
    (:meth:`CsvTable.floats`, :meth:`CsvTable.integers`, :meth:`CsvTable.strings`).  Blank rows are skipped.
    An error names the file, the line and the column (by name when the header looks like column names),
    never the content of a cell: the file may be hostile.

Errors
    Every reader raises :class:`FileFormatError` (a ``ValueError``) whose message is one line naming the
    file, where in it and what is wrong; callers re-raise it as their own input error.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import json
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "BASELINE_FORMAT",
    "CERTIFICATE_FORMAT",
    "CHECKPOINT_FORMAT",
    "MAX_CSV_BYTES",
    "NONFINITE",
    "REGRESS_FORMAT",
    "CsvTable",
    "FileFormatError",
    "atomic_path",
    "dumps",
    "from_json_data",
    "loads",
    "read_csv",
    "read_json",
    "read_toml",
    "sha256_file",
    "to_json_data",
    "toml_value",
    "write_json",
    "write_text_atomic",
]

# ------------------------------------------------------------------------------------ file-format versions
#: ``format_version`` of ``certificate.json`` (:mod:`smcilc.optim.certificate`); 3: the ``law`` section (the trial
#: map certified, its scope and error floor), the ``learns`` answer, the transient growth in log space.
CERTIFICATE_FORMAT = 3
#: ``format_version`` of a case folder's ``record.json``: a regression baseline or result
#: (:mod:`smcilc.cosim.regress.baseline`); 2: the plant fingerprint (``plant.csv``, record ``plant``).
BASELINE_FORMAT = 2
#: ``format_version`` of a regression run's ``regress.json`` (:mod:`smcilc.cosim.regress.run`); 2: comparisons carry
#: their share of the tolerance, entries the plant fingerprint.
REGRESS_FORMAT = 2
#: ``format`` of a campaign checkpoint's ``state.json`` (:mod:`smcilc.cosim.checkpoint`); 2: its scenario key is
#: the campaign identity (1 hashed the whole resolved scenario).
CHECKPOINT_FORMAT = 2

#: Largest CSV file :func:`read_csv` reads (bytes).
MAX_CSV_BYTES = 256 << 20
#: How JSON writes the non-finite floats, and reads them back.
NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}

_COLUMN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_ .\[\]()-]{0,63}")


class FileFormatError(ValueError):
    """A file is missing, unreadable or malformed.

    Parameters
    ----------
    path : str or Path
        The file.
    problem : str
        What is wrong, without the file name or the place.
    line : int, optional
        The line of the file (1-based).
    column : str, optional
        The column, as messages name it (``"column 2 ('rms')"``).
    """

    def __init__(self, path: str | Path, problem: str, line: int | None = None, column: str | None = None) -> None:
        self.path = Path(path)
        self.problem = problem
        self.line = line
        self.column = column
        where = "".join(part for part in (f", line {line}" if line is not None else "",
                                         f", {column}" if column is not None else ""))
        super().__init__(f"{self.path}{where}: {problem}")

    def __reduce__(self):  # picklable across processes (the default would call cls(message))
        return type(self), (self.path, self.problem, self.line, self.column)


# ------------------------------------------------------------------------------------------ atomic writes


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:  # a file system that cannot sync a folder (rare); the rename itself is done
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF):
            raise
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block succeeds, make it ``path``, durably.

    Parent folders are created.  After the block the temporary file is flushed to disk, renamed to
    ``path`` and the folder is flushed (the module docstring); on an exception it is removed and
    ``path`` is left as it was.  The file gets mode ``0644``.

    Parameters
    ----------
    path : str or Path
        The file to write.
    durable : bool
        False: rename without flushing file and folder to disk (about 8 ms less on a journalling file
        system), for a file removed right after, such as a writability probe.

    Yields
    ------
    Path
        Where to write the content (any writer: ``open``, ``zipfile``, ``numpy.savez``...).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".partial", dir=target.parent)
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o644)
    try:
        yield tmp
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        _fsync_folder(target.parent)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (:func:`atomic_path`); returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file's bytes, as a hex string."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# ----------------------------------------------------------------------------------------- reading text


def _read_text(path: Path, what: str, max_bytes: int | None = None, encoding: str = "utf-8") -> str:
    if not path.is_file():
        raise FileFormatError(path, f"{what} is missing" if not path.exists() else f"{what} is not a regular file")
    try:
        if max_bytes is not None and path.stat().st_size > max_bytes:
            raise FileFormatError(path, f"{what} has {path.stat().st_size} bytes, more than the limit {max_bytes}")
        raw = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the {what} ({exc.strerror})") from None
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"{what} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") \
            from None


def read_toml(path: str | Path, what: str = "TOML file") -> dict:
    """Parse a TOML file.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for messages (``"scenario"``, ``"suite"``...).

    Raises
    ------
    FileFormatError
        Missing, unreadable, not UTF-8, or not valid TOML (the message names the line and column).
    """
    p = Path(path)
    text = _read_text(p, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(p, f"not valid TOML ({exc})") from None


def toml_value(text: str) -> Any:
    """The value of one TOML literal (``0.5``, ``"fixed"``, ``[1, 2]``, ``true``).

    Raises
    ------
    ValueError
        If ``text`` is not a TOML value (e.g. a bare word).
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"not a TOML value: {exc}") from None


# ------------------------------------------------------------------------------------------------- JSON


def to_json_data(obj: Any) -> Any:
    """Plain JSON data under the module's rule for non-finite numbers.

    Parameters
    ----------
    obj : Any
        Dicts, lists, tuples, numpy arrays and scalars, Python numbers, strings, ``None``, paths.

    Returns
    -------
    Any
        The same data built of ``dict`` (string keys), ``list``, ``str``, ``int``, ``float`` (finite),
        ``bool`` and ``None``; non-finite floats are ``"inf"``, ``"-inf"``, ``"nan"``.

    Raises
    ------
    TypeError
        For any other type.
    """
    if isinstance(obj, dict):
        return {str(k): to_json_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json_data(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json_data(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if math.isfinite(x):
            return x
        return "nan" if math.isnan(x) else "inf" if x > 0 else "-inf"
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def from_json_data(obj: Any) -> Any:
    """Inverse of :func:`to_json_data`: the strings ``"inf"``, ``"-inf"``, ``"nan"`` become floats again."""
    if isinstance(obj, dict):
        return {k: from_json_data(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_json_data(v) for v in obj]
    if isinstance(obj, str) and obj in NONFINITE:
        return NONFINITE[obj]
    return obj


def dumps(obj: Any, indent: int | None = 2, sort_keys: bool = False) -> str:
    """Strict JSON text of ``obj`` (:func:`to_json_data`), without a trailing newline.

    Parameters
    ----------
    obj : Any
    indent : int or None
        Indentation; ``None``: one line (``", "`` and ``": "`` separators).
    sort_keys : bool
        Sort the keys of every object (canonical text, for hashing).
    """
    return json.dumps(to_json_data(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)


def loads(text: str | bytes) -> Any:
    """Parse JSON text written by :func:`dumps` (non-finite floats restored).

    Raises
    ------
    ValueError
        If the text is not JSON (``json.JSONDecodeError``).
    """
    return from_json_data(json.loads(text))


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write :func:`dumps` of ``obj`` and a newline to ``path`` atomically; returns ``path``."""
    return write_text_atomic(path, dumps(obj, indent=indent) + "\n")


def read_json(path: str | Path, what: str = "file") -> Any:
    """Read a JSON file written by :func:`write_json` (non-finite floats restored).

    Raises
    ------
    FileFormatError
        Missing, unreadable, not UTF-8 or not JSON (the message names the line and column).
    """
    p = Path(path)
    text = _read_text(p, what)
    try:
        return loads(text)
    except ValueError as exc:
        raise FileFormatError(p, f"not readable JSON ({exc})") from None


# -------------------------------------------------------------------------------------------------- CSV


def _names(header: Sequence[str]) -> str:
    """The header for a message, only if it looks like column names (never echo a file's content)."""
    if all(_COLUMN_NAME.fullmatch(name) for name in header) and len(header) <= 50:
        return "available columns: " + ", ".join(repr(name) for name in header)
    return f"the header row has {len(header)} field(s) that do not look like column names"


@dataclass(frozen=True, eq=False)
class CsvTable:
    """A headed CSV table as text; columns are parsed on request, with errors naming line and column.

    Attributes
    ----------
    path : Path
    header : tuple of str
        Column names (stripped).
    rows : tuple of tuple of str
        The data rows (blank rows left out), each as long as the header.
    lines : tuple of int
        The file line of each row.
    """

    path: Path
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    lines: tuple[int, ...]

    def column(self, j: int) -> str:
        """How messages name column ``j`` (0-based): ``"column 2 ('rms')"``, or ``"column 2"``."""
        name = self.header[j]
        return f"column {j + 1} ({name!r})" if _COLUMN_NAME.fullmatch(name) else f"column {j + 1}"

    def index(self, name: str) -> int:
        """Position of the column ``name``.

        Raises
        ------
        FileFormatError
            If there is none (the message lists the columns when they look like names).
        """
        if name not in self.header:
            raise FileFormatError(self.path, f"no column {name!r}; {_names(self.header)}")
        return self.header.index(name)

    def error(self, i: int, j: int, problem: str) -> FileFormatError:
        """The error for the cell of row ``i``, column ``j`` (both 0-based)."""
        return FileFormatError(self.path, problem, line=self.lines[i], column=self.column(j))

    def strings(self, name: str) -> list[str]:
        """The cells of a column, stripped."""
        j = self.index(name)
        return [row[j].strip() for row in self.rows]

    def floats(self, name: str, *, finite: bool = False, missing: bool = False) -> np.ndarray:
        """A column of numbers.

        Parameters
        ----------
        name : str
        finite : bool
            Refuse ``inf`` and ``nan``.
        missing : bool
            Accept ``nan`` and an empty cell (read as ``nan``): a value that does not exist.  Without
            it (and without ``finite``), ``inf`` is accepted and ``nan`` is not.

        Raises
        ------
        FileFormatError
            Naming the line and column of the first bad cell.
        """
        j = self.index(name)
        out = np.empty(len(self.rows))
        for i, row in enumerate(self.rows):
            out[i] = self._float(i, j, row[j], finite, missing)
        return out

    def _float(self, i: int, j: int, cell: str, finite: bool, missing: bool) -> float:
        text = cell.strip()
        if not text:
            if missing and not finite:
                return math.nan
            raise self.error(i, j, "empty")
        try:
            value = float(text)
        except ValueError:
            raise self.error(i, j, "not a number") from None
        if math.isinf(value) and finite or math.isnan(value) and (finite or not missing):
            raise self.error(i, j, f"value is not finite ({value})")
        return value

    def integers(self, name: str) -> np.ndarray:
        """A column of integers.

        Raises
        ------
        FileFormatError
            Naming the line and column of the first cell that is not an integer.
        """
        j = self.index(name)
        out = []
        for i, row in enumerate(self.rows):
            try:
                out.append(int(row[j].strip()))
            except ValueError:
                raise self.error(i, j, "not an integer") from None
        return np.asarray(out, dtype=int)

    def array(self) -> np.ndarray:
        """Every column as finite numbers: shape ``(rows, columns)``."""
        out = np.empty((len(self.rows), len(self.header)))
        for i, row in enumerate(self.rows):
            for j, cell in enumerate(row):
                out[i, j] = self._float(i, j, cell, True, False)
        return out


def read_csv(path: str | Path, columns: Sequence[str] = (), exact: bool = False, what: str = "file",
             max_bytes: int = MAX_CSV_BYTES) -> CsvTable:
    """Read a CSV file with a header row.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        Columns the header must contain (``exact``: the header must be exactly these, in this order).
    exact : bool
    what : str
        What the file is, for messages (``"CSV file"``...).
    max_bytes : int
        Larger files are refused before they are read.

    Returns
    -------
    CsvTable

    Raises
    ------
    FileFormatError
        Missing, too large, not UTF-8, not CSV, no header, duplicate or missing columns, a row whose
        number of fields differs from the header's.
    """
    p = Path(path)
    text = _read_text(p, what, max_bytes, encoding="utf-8-sig")
    reader = csv.reader(io.StringIO(text, newline=""))
    found: list[tuple[int, list[str]]] = []
    try:
        for row in reader:
            if row and any(cell.strip() for cell in row):
                found.append((reader.line_num, row))
    except csv.Error as exc:
        raise FileFormatError(p, f"not readable CSV ({exc})", line=reader.line_num) from None
    if not found:
        raise FileFormatError(p, f"{what} is empty (a header row is required)")
    header = tuple(name.strip() for name in found[0][1])
    if exact and header != tuple(columns):
        named = ", ".join(repr(n) for n in header) if all(_COLUMN_NAME.fullmatch(n) for n in header) else \
            f"{len(header)} field(s) that do not look like column names"
        raise FileFormatError(p, f"expected the header {','.join(columns)}, found {named}", line=found[0][0])
    duplicate = sorted({name for name in header if header.count(name) > 1})
    if duplicate:
        names = ", ".join(repr(n) for n in duplicate) if all(_COLUMN_NAME.fullmatch(n) for n in duplicate) else \
            f"{len(duplicate)} name(s)"
        raise FileFormatError(p, f"duplicate column(s) {names}", line=found[0][0])
    missing = [name for name in columns if name not in header]
    if missing:
        raise FileFormatError(p, f"missing column(s) {', '.join(repr(n) for n in missing)}; {_names(header)}")
    for line, row in found[1:]:
        if len(row) != len(header):
            raise FileFormatError(p, f"expected {len(header)} fields, found {len(row)}", line=line)
    return CsvTable(path=p, header=header, rows=tuple(tuple(row) for _, row in found[1:]),
                    lines=tuple(line for line, _ in found[1:]))
