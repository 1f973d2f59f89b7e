"""``smcilc export``: a campaign's learned input, back into the Modelica tool chain.

The learned input of trial ``K`` (the last trial by default) is what the plant received in that trial:
``u(0..N-1)``, sample ``t`` set at ``t0 + t h`` and held for one sample (the FMU steps with the input
constant between communication points).  Every format keeps exactly that: rows at ``t0 + t h`` and a
zero-order hold.  The campaign's alignment (relative degree ``d``: ``u(t)`` answers in ``y(t + d)``)
decides which output instants a trial compares, never when the input is applied, so the export needs
no shift: ``t`` in ``signals.npz`` holds the *output* instants ``t0 + (d..N-1+d) h``, the table holds the
input instants ``t0 + (0..N-1) h``.  (A plant of relative degree ``d >= 2`` also ran ``d - 1`` samples past
the horizon with ``u = 0``; they cannot reach ``y(d..N-1+d)``, and the table, like a CombiTimeTable with
``HoldLastPoint``, holds its last sample there.)

Formats (one column per input after the time column, so a multi-input campaign extends them as is):

- ``modelica``: CombiTimeTable text (``#1``, comments, ``double <name>(N, 2)``, rows ``time value``);
- ``mat``: MATLAB v4 ``.mat`` holding the matrix ``<name>`` (N, 2), as CombiTimeTable reads it;
- ``csv``: header ``time,<input>``, one row per sample;
- ``fmu``: the feedforward FMU (:mod:`smcilc.fmus.feedforward`), FMI 2 or 3 co-simulation, its output
  playing the table at zero-order hold, the table in its resources.

Numbers are written exactly (``repr`` in text, doubles in ``.mat``), so a reader gets back the bits the
plant received.
"""

from __future__ import annotations

import csv
import io
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.io import FileFormatError, atomic_path, read_json, sha256_file
from smcilc.cosim.result_set import EXPORT_STEM, MANIFEST_FILE, SIGNALS_FILE, read_manifest, record_export
from smcilc.fmus.feedforward import FeedforwardTable, build_feedforward_fmu, identifier, table_text

FORMATS = {"modelica": ".txt", "mat": ".mat", "csv": ".csv", "fmu": ".fmu"}


@dataclass(frozen=True)
class LearnedInput:
    """The input of one trial of a campaign, on its time axis.

    Attributes
    ----------
    trial : int
        The trial (``iteration`` in ``metrics.csv``).
    trials : int
        Trials the campaign ran.
    time : ndarray, shape (N,)
        Input instants ``t0 + t h``, ``t = 0..N-1``.
    values : ndarray, shape (N, m)
        One column per input.
    inputs : tuple of str
        The plant's input variables, one per column.
    sample_time : float
    relative_degree : int
    rms : float
        RMS error of that trial.
    scenario : str
        The scenario's name.
    fmu : str
        File name of the plant FMU.
    fmu_sha256 : str
    fmi_version : int
        FMI major version of the plant FMU.
    """

    trial: int
    trials: int
    time: np.ndarray
    values: np.ndarray
    inputs: tuple[str, ...]
    sample_time: float
    relative_degree: int
    rms: float
    scenario: str
    fmu: str
    fmu_sha256: str
    fmi_version: int

    def table(self) -> FeedforwardTable:
        """The table every format writes: named after the input (``feedforward`` for several), provenance as
        comments."""
        name = identifier(self.inputs[0]) if len(self.inputs) == 1 else "feedforward"
        comments = (
            f"smcilc export: learned input of trial {self.trial} (of {self.trials}) of scenario {self.scenario}",
            f"plant {self.fmu} (sha256 {self.fmu_sha256[:16]}), input {', '.join(self.inputs)}; "
            f"sample time {self.sample_time!r}, relative degree {self.relative_degree}",
            "columns: time, then one per input; zero-order hold (smoothness = ConstantSegments, "
            "extrapolation = HoldLastPoint)",
        )
        return FeedforwardTable(name=name, time=self.time, values=self.values,
                                columns=tuple(identifier(i) for i in self.inputs), sample_time=self.sample_time,
                                comments=comments)


def _manifest(folder: Path) -> dict:
    path = folder / MANIFEST_FILE
    if not folder.is_dir():
        raise InputError(f"{folder}: result folder not found")
    if not path.exists():
        raise InputError(f"{folder}: no {MANIFEST_FILE}: not a complete result set (`smcilc run --out` writes "
                         "it last)")
    try:
        manifest = read_json(path, "manifest")
    except FileFormatError as exc:
        raise InputError(str(exc)) from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        raise InputError(f"{path}: not a campaign manifest (no 'files')")
    return manifest


def _field(manifest: dict, path: Path, *keys: str):
    value = manifest
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            raise InputError(f"{path}: key '{'.'.join(keys)}' missing: not a campaign manifest")
        value = value[key]
    return value


def learned_input(folder: str | Path, trial: int | None = None) -> LearnedInput:
    """Read the input of ``trial`` (default: the last) from a result folder, checked against its manifest.

    Raises
    ------
    InputError
        If the folder is not a complete result set, ``signals.npz`` is missing (``--metrics-only``) or
        differs from the sha256 the manifest lists, or the trial does not exist.
    """
    folder = Path(folder)
    manifest = _manifest(folder)
    mpath = folder / MANIFEST_FILE
    signals_path = folder / SIGNALS_FILE
    listed = manifest["files"].get(SIGNALS_FILE)
    if listed is None:
        raise InputError(f"{folder}: the campaign kept no signals ({SIGNALS_FILE}; it ran with --metrics-only): "
                         "nothing to export")
    if not signals_path.is_file() or sha256_file(signals_path) != listed.get("sha256"):
        raise InputError(f"{signals_path}: missing or changed since the campaign wrote it (sha256 differs from "
                         f"{MANIFEST_FILE})")
    try:
        with np.load(signals_path, allow_pickle=False) as data:
            u, t, e = (np.asarray(data[name], dtype=float) for name in ("u", "t", "e"))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise InputError(f"{signals_path}: cannot read u and t ({type(exc).__name__})") from None
    plant = _field(manifest, mpath, "plant")
    h = float(_field(manifest, mpath, "plant", "step_size"))
    degree = int(_field(manifest, mpath, "identification", "relative_degree"))
    trials = u.shape[0]
    if trials == 0:
        raise InputError(f"{folder}: the campaign finished no trial: nothing to export")
    k = trials - 1 if trial is None else int(trial)
    if not 0 <= k < trials:
        raise InputError(f"--trial {k}: the campaign in {folder} ran trials 0..{trials - 1}")
    n = t.size
    # t0: recorded since start_time is in the manifest; older results: from the output instants t0 + (d..) h
    t0 = float(plant.get("start_time", t[0] - degree * h))
    values = u[k] if u.ndim == 3 else u[k][:, None]  # one column per input (several: u is (K, N, m))
    names = _field(manifest, mpath, "plant", "input")
    inputs = [names] if isinstance(names, str) else list(names)
    if len(inputs) != values.shape[1]:
        raise InputError(f"{signals_path}: u has {values.shape[1]} input column(s), the manifest's plant.input "
                         f"names {len(inputs)}")
    return LearnedInput(
        trial=k, trials=trials, time=t0 + h * np.arange(n), values=values, inputs=tuple(inputs), sample_time=h,
        relative_degree=degree, rms=float(np.sqrt(np.mean(e[k] ** 2))),
        scenario=str(_field(manifest, mpath, "scenario", "name")),
        fmu=Path(str(plant.get("path", "?"))).name, fmu_sha256=str(plant.get("sha256", "")),
        fmi_version=int(str(plant.get("fmi_version", "2"))[0]),
    )


def csv_text(table: FeedforwardTable, inputs: tuple[str, ...]) -> str:
    """``time,<input>...`` and one row per sample (``repr`` numbers: exact)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["time", *inputs])
    writer.writerows([repr(float(x)) for x in row] for row in table.matrix)
    return buffer.getvalue()


def write_mat(table: FeedforwardTable, path: Path) -> None:
    """MATLAB v4 ``.mat`` with the one matrix ``table.name`` (N, 1 + m), written atomically."""
    from scipy.io import savemat

    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        savemat(fh, {table.name: table.matrix}, format="4")


def modelica_snippet(table: FeedforwardTable, path: Path) -> str:
    """One Modelica line that loads the exported table (text or ``.mat``) into a CombiTimeTable."""
    columns = ", ".join(str(j + 2) for j in range(len(table.columns)))
    return (f'Modelica.Blocks.Sources.CombiTimeTable feedforward(tableOnFile = true, tableName = "{table.name}", '
            f'fileName = "{path.resolve().as_posix()}", columns = {{{columns}}}, '
            "smoothness = Modelica.Blocks.Types.Smoothness.ConstantSegments, "
            "extrapolation = Modelica.Blocks.Types.Extrapolation.HoldLastPoint);")


@dataclass(frozen=True)
class Export:
    """What :func:`export` wrote: the file, the input it holds and the lines to show the user."""

    path: Path
    learned: LearnedInput
    lines: tuple[str, ...]


def default_output(folder: str | Path, fmt: str) -> Path:
    """``RESULT_DIR/feedforward.<ext>`` (recorded in the manifest's ``exports``, so removed with the result set
    when a new run reuses the folder)."""
    return Path(folder) / f"{EXPORT_STEM}{FORMATS[fmt]}"


def export(folder: str | Path, fmt: str, trial: int | None = None, out: str | Path | None = None,
           fmi_version: int | None = None) -> Export:
    """Export the learned input of a result folder (see the module docstring for the formats).

    Parameters
    ----------
    folder : str or Path
        A result set written by ``smcilc run --out``.
    fmt : {"modelica", "mat", "csv", "fmu"}
    trial : int, optional
        The trial whose input is exported (default: the last).
    out : str or Path, optional
        The file to write (default: :func:`default_output`).
    fmi_version : {2, 3}, optional
        For ``fmu``: the FMI version of the feedforward FMU (default: the plant's).

    Raises
    ------
    InputError
        Bad result folder, trial, format or output path.
    smcilc.fmus.build.BuildError
        The feedforward FMU did not compile or validate.
    """
    if fmt not in FORMATS:
        raise InputError(f"--format: expected one of {', '.join(FORMATS)}, found {fmt!r}")
    learned = learned_input(folder, trial)
    table = learned.table()
    path = Path(out) if out is not None else default_output(folder, fmt)
    if path.is_dir():
        raise InputError(f"--out {path}: is a folder; give a file name")
    listed = (read_manifest(folder) or {}).get("files", {})
    if path.parent.resolve() == Path(folder).resolve() and path.name in {MANIFEST_FILE, *listed}:
        raise InputError(f"--out {path}: is a file of the result set the input comes from; give another name")
    if fmt == "modelica":
        with atomic_path(path) as tmp:
            tmp.write_text(table_text(table), encoding="utf-8")
    elif fmt == "mat":
        write_mat(table, path)
    elif fmt == "csv":
        with atomic_path(path) as tmp:
            tmp.write_text(csv_text(table, learned.inputs), encoding="utf-8")
    else:
        version = fmi_version or learned.fmi_version
        build_feedforward_fmu(table, version, path, description=" ".join(table.comments[:2]))
    record_export(folder, path, format=fmt, trial=learned.trial)
    n = learned.time.size
    lines = [f"wrote {path}: input {', '.join(learned.inputs)} of trial {learned.trial} (of {learned.trials}, RMS "
             f"{learned.rms:.4g}) of {learned.scenario}: {n} samples from t = {learned.time[0]:g} every "
             f"{learned.sample_time:g} (zero-order hold)"]
    if fmt in ("modelica", "mat"):
        lines.append(f"Modelica: {modelica_snippet(table, path)}")
    elif fmt == "fmu":
        lines.append(f"connect output {', '.join(table.columns)} of {path.name} (FMI {version}, co-simulation, step "
                     f"{learned.sample_time:g}) to input {', '.join(learned.inputs)} of {learned.fmu}")
    return Export(path=path, learned=learned, lines=tuple(lines))
