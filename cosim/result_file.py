"""Simulation results read as reference trajectories: Dymola / OpenModelica ``.mat`` files and CSV.

``.mat``: the *DymolaResultFile* layout both tools write (MATLAB v4): ``Aclass`` (``Atrajectory``, ``1.1``,
``""``, ``binTrans`` or ``binNormal``), ``name`` (the variable names, one per column for ``binTrans``, one per
row for ``binNormal``), ``dataInfo`` (per variable: the data matrix, 1 or 2, or 0 for the abscissa; the
1-based column, negative for a negated alias), ``data_1`` (parameters: values at the start and the end)
and ``data_2`` (trajectories; its first column is time).  CSV: a header row, a column ``time`` (or
``Time``) and one column per variable, as OpenModelica's CSV output has them.

A result may repeat a time instant at an event (the values before and after it); both resampling
methods then take the value after the event, as a zero-order hold of the result would.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.signals import csv_table

RESAMPLING = ("hold", "linear")
MAX_RESULT_BYTES = 1 << 30
TIME_COLUMNS = ("time", "Time")


class ResultFileError(InputError):
    """A result file cannot be read, lacks the variable, or does not cover the time asked for (exit 2)."""


@dataclass(frozen=True)
class Trajectory:
    """One variable of a result file: ``values[i]`` at ``time[i]`` (time non-decreasing, finite)."""

    path: str
    variable: str
    time: np.ndarray
    values: np.ndarray


def _text_rows(chars: np.ndarray, by_column: bool) -> list[str]:
    """Names from a MATLAB char matrix: one per column (``binTrans``) or per row."""
    chars = np.atleast_2d(np.asarray(chars))
    if by_column:
        chars = chars.T
    return ["".join(str(c) for c in row).rstrip("\x00 ") for row in chars]


def _missing(path: Path, variable: str, names: list[str]) -> ResultFileError:
    shown = [n for n in names if n.isprintable() and len(n) <= 100]  # never echo what is not a name
    close = difflib.get_close_matches(variable, shown, n=5, cutoff=0.6)
    hint = f"; close matches: {', '.join(close)}" if close else ""
    return ResultFileError(f"{path}: no variable {variable!r} among its {len(names)} variables{hint}")


def _read_mat(path: Path, variable: str) -> tuple[np.ndarray, np.ndarray]:
    from scipy.io import loadmat

    try:
        mat = loadmat(str(path), chars_as_strings=False)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types for a damaged or truncated file
        why = str(exc).split(";")[0][:100]
        raise ResultFileError(f"{path}: not a readable MATLAB result file ({type(exc).__name__}: {why}); "
                              "truncated or damaged?") from None
    for key in ("Aclass", "name", "dataInfo"):
        if key not in mat:
            raise ResultFileError(f"{path}: no matrix {key!r}: not a Dymola/OpenModelica result file "
                                  "(DymolaResultFile layout)")
    aclass = _text_rows(mat["Aclass"], by_column=False)
    if not aclass or aclass[0] != "Atrajectory":
        raise ResultFileError(f"{path}: Aclass is {aclass[:1]}, expected 'Atrajectory' (a DymolaResultFile)")
    transposed = len(aclass) > 3 and aclass[3] == "binTrans"
    names = _text_rows(mat["name"], by_column=transposed)
    info = np.asarray(mat["dataInfo"])
    info = info.T if transposed else info
    if info.ndim != 2 or info.shape[0] != len(names) or info.shape[1] < 2:
        raise ResultFileError(f"{path}: dataInfo has shape {np.shape(mat['dataInfo'])} for {len(names)} names")
    if variable not in names:
        raise _missing(path, variable, names)
    matrix, column = (int(x) for x in info[names.index(variable), :2])
    key = "data_2" if matrix in (0, 2) else "data_1" if matrix == 1 else None
    if key is None or key not in mat:
        raise ResultFileError(f"{path}: variable {variable!r} points to data matrix {matrix}, which the file lacks")
    data = np.asarray(mat[key], dtype=float)
    data = data.T if transposed else data
    if matrix == 0:
        column = 1
    if data.ndim != 2 or data.shape[1] < max(abs(column), 1) or column == 0 or data.shape[0] < 1:
        raise ResultFileError(f"{path}: {key} of shape {data.shape} has no column {abs(column)} for {variable!r}")
    return data[:, 0], np.sign(column) * data[:, abs(column) - 1]


def _read_csv(path: Path, variable: str) -> tuple[np.ndarray, np.ndarray]:
    header, data = csv_table(path)
    time_name = next((n for n in TIME_COLUMNS if n in header), None)
    if time_name is None:
        raise ResultFileError(f"{path}: no time column (a header 'time' or 'Time')")
    if variable not in header:
        raise _missing(path, variable, [n for n in header if n != time_name])
    return data[:, header.index(time_name)], data[:, header.index(variable)]


def read_trajectory(path: str | Path, variable: str) -> Trajectory:
    """One variable of a ``.mat`` (DymolaResultFile) or ``.csv`` result file.

    Raises
    ------
    ResultFileError
        Unreadable or truncated file, another layout, a missing variable (close names are suggested),
        non-finite values or a time axis that goes back.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"{path}: result file not found")
    if path.stat().st_size > MAX_RESULT_BYTES:
        raise ResultFileError(f"{path}: {path.stat().st_size} bytes, more than the limit {MAX_RESULT_BYTES}")
    suffix = path.suffix.lower()
    if suffix not in (".mat", ".csv"):
        raise ResultFileError(f"{path}: expected a .mat (Dymola/OpenModelica) or .csv result file")
    time, values = _read_mat(path, variable) if suffix == ".mat" else _read_csv(path, variable)
    if time.size == 0:
        raise ResultFileError(f"{path}: variable {variable!r} has no samples")
    bad = np.flatnonzero(~(np.isfinite(time) & np.isfinite(values)))
    if bad.size:
        raise ResultFileError(f"{path}: variable {variable!r} is not finite at sample {bad[0] + 1} "
                              f"(t = {time[bad[0]]:g})")
    back = np.flatnonzero(np.diff(time) < 0)
    if back.size:
        raise ResultFileError(f"{path}: time goes back at sample {back[0] + 2} ({time[back[0]]:g} -> "
                              f"{time[back[0] + 1]:g})")
    return Trajectory(path=str(path), variable=variable, time=time, values=values)


def check_window(trajectory: Trajectory, window: tuple[float, float] | None, tol: float = 0.0) -> None:
    """Refuse a window the result does not cover (``[t_first, t_last]`` of the file, within ``tol``)."""
    if window is None:
        return
    t, (a, b) = trajectory.time, window
    if t[0] > a + tol or t[-1] < b - tol:
        raise ResultFileError(f"{trajectory.path}: the window [{a:g}, {b:g}] is not covered: {trajectory.variable!r} "
                              f"runs from t = {t[0]:g} to {t[-1]:g}")


def resample(trajectory: Trajectory, instants: np.ndarray, method: str, tol: float) -> np.ndarray:
    """``trajectory`` at ``instants`` (inside its time span within ``tol``): ``hold`` or ``linear``.

    ``hold`` takes the last sample at or before each instant (within ``tol``), ``linear`` interpolates
    between the samples around it (an instant within ``tol`` of a sample takes that sample); at a repeated
    time instant (an event) both take the value after it.
    """
    if method not in RESAMPLING:
        raise ValueError(f"method must be one of {RESAMPLING}, got {method!r}")
    t, v = trajectory.time, trajectory.values
    q = np.asarray(instants, dtype=float)
    i = np.clip(np.searchsorted(t, q + tol, side="right") - 1, 0, t.size - 1)
    if method == "hold":
        return v[i].copy()
    exact = np.abs(t[i] - q) <= tol
    j = np.minimum(i + 1, t.size - 1)
    span = np.where(exact, 1.0, t[j] - t[i])
    out = v[i] + (v[j] - v[i]) * np.where(exact, 0.0, (q - t[i]) / span)
    return np.where(exact, v[i], out)


def result_reference(path: str | Path, variable: str, instants: np.ndarray, t0: float, h: float, method: str,
                     window: tuple[float, float] | None = None) -> np.ndarray:
    """The reference at the trial's output instants from a result file.

    Without a window the result's own time is the trial's (``y_d(t) = r(t)``); with ``window = (a, b)`` the
    window's start is the trial's start: ``y_d(t) = r(a + t - t0)``, and every instant must fall inside
    ``[a, b]``.  Times match within ``1e-9 h``.

    Raises
    ------
    ResultFileError
        As :func:`read_trajectory`, or when the window or the instants the trial needs are not covered.
    """
    trajectory = read_trajectory(path, variable)
    tol = 1e-9 * h
    q = np.asarray(instants, dtype=float)
    if window is not None:
        check_window(trajectory, window, tol)
        q = window[0] + (q - t0)
        lo, hi = window
        where = f"the window [{lo:g}, {hi:g}]"
    else:
        lo, hi = float(trajectory.time[0]), float(trajectory.time[-1])
        where = f"{variable!r}, which runs from t = {lo:g} to {hi:g}"
    if q[0] < lo - tol or q[-1] > hi + tol:
        raise ResultFileError(f"{path}: the trial needs the reference at t = {q[0]:g} .. {q[-1]:g} "
                              f"({q.size} samples every {h:g}), outside {where}")
    return resample(trajectory, q, method, tol)
