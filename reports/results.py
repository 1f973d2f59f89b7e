"""Reading ILC campaign results from disk.

A campaign directory, as written by ``smcilc run SCENARIO --out DIR``, holds three files:

``metrics.csv``
    Header ``iteration,rms,max_abs_error,phase,delta_v,observer_rms_error`` and one row
    per trial ``k = 0..K-1``. ``phase`` is a string (``reaching``, ``sliding``, ``mixed``
    or ``linear``); ``delta_v`` and ``observer_rms_error`` may be ``nan`` or empty.
``signals.npz``
    Arrays ``u``, ``y``, ``e``, ``theta_hat``, ``theta`` of shape ``(K, N)`` and ``y_d``,
    ``t`` of shape ``(N,)`` (``t`` are the sample times of ``y(1..N)``).
    A plant with several channels (m inputs, p outputs) adds the columns ``rms_1 .. rms_p`` to ``metrics.csv``
    and a channel axis to the arrays: ``u`` (K, N, m); ``y``, ``e``, ``theta_hat``, ``theta`` (K, N, p);
    ``y_d`` (N, p); ``gains.gamma`` is then a gain matrix (a list of rows) or null.
``manifest.json``
    A JSON object with at least ``scenario.name``, ``law.law``, ``gains.gamma``,
    ``gains.l``, ``summary`` (``initial_rms``, ``final_rms``, ``trials_to_10pct``,
    ``trials_to_1pct``) and ``files``: the size and sha256 of every other file of the set.
    The manifest is written last, so a folder without it, or whose files do not match it,
    is not a complete result set (a run was killed while writing, or a file was changed).

:func:`load_campaign` validates all three and returns a read-only :class:`CampaignData`.
This module only reads results; it imports neither fmpy nor CasADi.
"""

from __future__ import annotations

import dataclasses
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcilc.cosim.io import FileFormatError, read_csv, read_json, sha256_file

__all__ = [
    "FLOAT_COLUMNS",
    "LAW_LABELS",
    "MANIFEST_FILE",
    "METRIC_COLUMNS",
    "METRICS_FILE",
    "PHASES",
    "SIGNALS_FILE",
    "SIGNAL_SERIES",
    "CampaignData",
    "ResultError",
    "default_label",
    "load_campaign",
]

METRICS_FILE = "metrics.csv"
SIGNALS_FILE = "signals.npz"
MANIFEST_FILE = "manifest.json"

#: Required columns of ``metrics.csv``, in the order the ILC master writes them.
METRIC_COLUMNS = ("iteration", "rms", "max_abs_error", "phase", "delta_v", "observer_rms_error")
#: Columns that must hold a number in every row.
FLOAT_COLUMNS = ("rms", "max_abs_error")
#: Columns where ``nan`` or an empty field is allowed (both read as ``nan``).
OPTIONAL_FLOAT_COLUMNS = ("delta_v", "observer_rms_error")
#: Phase names the ILC master writes (others are accepted and kept as read).
PHASES = ("reaching", "sliding", "mixed", "linear")
#: Per-trial signals of ``signals.npz``, shape ``(K, N)``.
SIGNAL_SERIES = ("u", "y", "e", "theta_hat", "theta")
#: Per-sample signals of ``signals.npz``, shape ``(N,)``.
SIGNAL_SAMPLES = ("y_d", "t")

#: Display names of the ILC laws, keyed by ``manifest["law"]["law"]``.
LAW_LABELS: dict[str, str] = {
    "smc": "Proposed SMC-ILC",
    "armstrong": "Armstrong-type ILC (reconstruction)",
    "p": "P-type ILC",
    "norm_optimal": "Norm-optimal ILC",
}


class ResultError(FileFormatError):
    """A campaign result file is missing or malformed.

    Parameters
    ----------
    path : str or Path
        The offending file (or directory).
    problem : str
        What is missing or wrong.

    Attributes
    ----------
    path : Path
        The offending file.
    problem : str
        What is missing or wrong, without the file name.
    line : int, optional
        The line of the file, when one is at fault.
    column : str, optional
        The column (``"column 2 ('rms')"``), when one is at fault.
    """


@dataclass(frozen=True, eq=False)
class CampaignData:
    """One ILC campaign as read from disk (read-only).

    Parameters
    ----------
    name : str
        Scenario name (``manifest["scenario"]["name"]``).
    label : str
        Legend label used by the figures.
    metrics : dict of str to ndarray
        One array of length K per ``metrics.csv`` column: ``iteration`` (int),
        ``rms``, ``max_abs_error``, ``delta_v``, ``observer_rms_error`` (float, ``nan``
        where not available) and ``phase`` (str). Extra columns are kept as float
        arrays when every value parses as a number, otherwise as str arrays.
    signals : dict of str to ndarray
        ``u``, ``y``, ``e``, ``theta_hat``, ``theta`` with shape (K, N), ``y_d`` and
        ``t`` with shape (N,), all float; any extra arrays of the file as stored.
    manifest : dict
        The parsed ``manifest.json``.
    directory : Path or None
        Where the campaign was read from.

    Notes
    -----
    Equality is identity (the fields hold arrays). All arrays are marked read-only. Use
    :meth:`with_label` to relabel a campaign for a figure (e.g. to tell apart runs of the
    same law with different initial states).
    """

    name: str
    label: str
    metrics: dict[str, np.ndarray]
    signals: dict[str, np.ndarray]
    manifest: dict[str, Any]
    directory: Path | None = None

    @property
    def law(self) -> str:
        """The ILC law name, ``manifest["law"]["law"]`` (e.g. ``"smc"``)."""
        return str(self.manifest["law"]["law"])

    @property
    def n_trials(self) -> int:
        """Number of trials K."""
        return int(self.metrics["iteration"].shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples N per trial."""
        return int(self.signals["t"].shape[0])

    @property
    def iterations(self) -> np.ndarray:
        """Trial indices ``0..K-1``."""
        return self.metrics["iteration"]

    @property
    def rms(self) -> np.ndarray:
        """RMS tracking error per trial, shape (K,) (over every output)."""
        return self.metrics["rms"]

    @property
    def outputs(self) -> tuple[str, ...]:
        """The plant's outputs (``manifest["plant"]["output"]``; one for a SISO campaign)."""
        names = self.manifest.get("plant", {}).get("output", "y")
        return (names,) if isinstance(names, str) else tuple(names)

    @property
    def inputs(self) -> tuple[str, ...]:
        """The plant's control inputs (``manifest["plant"]["input"]``)."""
        names = self.manifest.get("plant", {}).get("input", "u")
        return (names,) if isinstance(names, str) else tuple(names)

    @property
    def channel_rms(self) -> np.ndarray:
        """RMS per trial of each output, shape (K, p): the ``rms_1 .. rms_p`` columns of a campaign with several
        channels, the ``rms`` column (K, 1) otherwise."""
        if self.signals["y_d"].ndim == 1:
            return self.rms[:, None]
        return np.column_stack([self.metrics[f"rms_{i + 1}"] for i in range(self.signals["y_d"].shape[1])])

    @property
    def has_observer(self) -> bool:
        """True if the campaign recorded any disturbance-observer estimate."""
        estimated = np.any(np.isfinite(self.signals["theta_hat"]))
        return bool(estimated or np.any(np.isfinite(self.metrics["observer_rms_error"])))

    def phase_switches(self) -> np.ndarray:
        """Trials at which the law left the reaching phase.

        Returns
        -------
        ndarray of int
            Every k >= 1 with ``phase[k-1] == "reaching"`` and ``phase[k]`` equal to
            ``"sliding"`` or ``"mixed"`` (some samples sliding). Empty for laws without
            phases.
        """
        phase = self.metrics["phase"]
        if phase.shape[0] < 2:
            return np.zeros(0, dtype=int)
        hit = (phase[:-1] == "reaching") & np.isin(phase[1:], ("sliding", "mixed"))
        return np.flatnonzero(hit) + 1

    def with_label(self, label: str) -> CampaignData:
        """A copy of this campaign with another legend label."""
        return dataclasses.replace(self, label=label)


def default_label(manifest: Mapping[str, Any], has_observer: bool = False) -> str:
    """Legend label for a campaign from its manifest.

    Parameters
    ----------
    manifest : mapping
        Parsed ``manifest.json``.
    has_observer : bool, optional
        Whether the campaign used the disturbance observer; adds ``" with DOB"`` to the
        proposed SMC-ILC label.

    Returns
    -------
    str
        ``manifest["label"]`` if it is a non-empty string, else the display name of the
        law (:data:`LAW_LABELS`), else the raw law name.
    """
    explicit = manifest.get("label")
    if isinstance(explicit, str) and explicit.strip():
        return explicit
    law = str(manifest["law"]["law"])
    label = LAW_LABELS.get(law, law)
    if law == "smc" and has_observer:
        label += " with DOB"
    return label


def load_campaign(directory: str | Path, label: str | None = None) -> CampaignData:
    """Read and validate a campaign result directory.

    Parameters
    ----------
    directory : str or Path
        Directory written by ``smcilc run SCENARIO --out DIR``.
    label : str, optional
        Legend label; by default :func:`default_label` of the manifest.

    Returns
    -------
    CampaignData
        The campaign, with read-only arrays.

    Raises
    ------
    ResultError
        If the directory or one of ``metrics.csv``, ``signals.npz``, ``manifest.json``
        is missing or malformed: a missing column or key, a value that does not parse,
        an array of the wrong shape, iterations that are not ``0..K-1``, a trial
        count that differs between ``metrics.csv`` and ``signals.npz``, or files that
        the manifest does not list or whose size or sha256 differs from it. The message
        names the file and the problem.
    """
    root = Path(directory)
    if not root.is_dir():
        raise ResultError(root, "campaign directory does not exist")
    manifest = _read_manifest(root / MANIFEST_FILE)
    metrics = _read_metrics(root / METRICS_FILE)
    signals = _read_signals(root / SIGNALS_FILE, n_trials=metrics["iteration"].shape[0])
    if signals["y_d"].ndim == 2:  # several outputs: one RMS column each
        missing = [f"rms_{i + 1}" for i in range(signals["y_d"].shape[1]) if f"rms_{i + 1}" not in metrics]
        if missing or any(metrics[f"rms_{i + 1}"].dtype.kind != "f" for i in range(signals["y_d"].shape[1])):
            raise ResultError(root / METRICS_FILE, f"needs a numeric column per output (rms_1 .. "
                                                   f"rms_{signals['y_d'].shape[1]}: y_d has {signals['y_d'].shape[1]})"
                                                   f"{'; missing ' + ', '.join(missing) if missing else ''}")
    _check_files(root, manifest)
    for array in (*metrics.values(), *signals.values()):
        array.setflags(write=False)
    campaign = CampaignData(
        name=manifest["scenario"]["name"],
        label="",
        metrics=metrics,
        signals=signals,
        manifest=manifest,
        directory=root,
    )
    return campaign.with_label(label if label is not None else default_label(manifest, campaign.has_observer))


def _check_files(root: Path, manifest: Mapping[str, Any]) -> None:
    """The set is complete: the manifest lists metrics and signals, and every listed file matches."""
    files = manifest.get("files")
    path = root / MANIFEST_FILE
    if not isinstance(files, dict) or not {METRICS_FILE, SIGNALS_FILE} <= set(files):
        raise ResultError(path, f"key 'files' does not list {METRICS_FILE} and {SIGNALS_FILE}: not a complete result "
                                "set (written by an interrupted run or an older smcilc)")
    for name, record in files.items():
        target = root / str(name)
        if not isinstance(record, dict) or not target.is_file() or "/" in str(name):
            raise ResultError(target, f"listed in {MANIFEST_FILE} but missing")
        if target.stat().st_size != record.get("bytes") or sha256_file(target) != record.get("sha256"):
            raise ResultError(target, f"size or sha256 differs from {MANIFEST_FILE}: the file was changed after "
                                      "the set was written")


# --------------------------------------------------------------------------- metrics.csv


def _read_metrics(path: Path) -> dict[str, np.ndarray]:
    try:
        table = read_csv(path, METRIC_COLUMNS)
        if not table.rows:
            raise FileFormatError(path, "no data rows (need one row per trial)")
        iteration = table.integers("iteration")
        expected = np.arange(iteration.shape[0])
        if not np.array_equal(iteration, expected):
            bad = int(np.flatnonzero(iteration != expected)[0])
            raise FileFormatError(path, f"column 'iteration' must be 0..{expected[-1]} in order; line "
                                        f"{table.lines[bad]} has {iteration[bad]}, expected {bad}")
        metrics: dict[str, np.ndarray] = {"iteration": iteration}
        for name in FLOAT_COLUMNS:
            metrics[name] = table.floats(name)
        for name in OPTIONAL_FLOAT_COLUMNS:
            metrics[name] = table.floats(name, missing=True)
        phases = table.strings("phase")
        for i, text in enumerate(phases):
            if not text:
                raise table.error(i, table.index("phase"), f"empty (expected one of {', '.join(PHASES)})")
        metrics["phase"] = np.asarray(phases, dtype=str)
        for name in table.header:  # further columns: numbers where every cell is one, else text
            if name not in metrics:
                try:
                    metrics[name] = table.floats(name, missing=True)
                except FileFormatError:
                    metrics[name] = np.asarray(table.strings(name), dtype=str)
    except FileFormatError as exc:
        raise ResultError(exc.path, exc.problem, exc.line, exc.column) from None
    return metrics


# --------------------------------------------------------------------------- signals.npz


def _read_signals(path: Path, n_trials: int) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ResultError(path, "file is missing")
    try:
        with np.load(path, allow_pickle=False) as archive:
            raw = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ResultError(path, f"cannot read NPZ archive ({exc})") from None
    missing = [name for name in (*SIGNAL_SERIES, *SIGNAL_SAMPLES) if name not in raw]
    if missing:
        raise ResultError(path, f"missing array(s) {', '.join(repr(n) for n in missing)}")
    signals: dict[str, np.ndarray] = {}
    for name in (*SIGNAL_SERIES, *SIGNAL_SAMPLES):
        array = raw[name]
        if array.dtype.kind not in "biuf":
            raise ResultError(path, f"array '{name}' must be numeric, got dtype {array.dtype}")
        signals[name] = np.array(array, dtype=float)
    t = signals["t"]
    if t.ndim != 1 or t.shape[0] < 1:
        raise ResultError(path, f"array 't' must have shape (N,) with N >= 1, got {t.shape}")
    n = t.shape[0]
    y_d = signals["y_d"]
    if y_d.shape[:1] != (n,) or y_d.ndim not in (1, 2) or (y_d.ndim == 2 and y_d.shape[1] < 1):
        raise ResultError(path, f"array 'y_d' must have shape ({n},) like 't', or ({n}, p) with p outputs, got "
                                f"{y_d.shape}")
    channels = y_d.ndim == 2  # a plant with several channels: every series has a channel axis
    u = signals["u"]
    inputs = u.shape[2] if channels and u.ndim == 3 and u.shape[2] >= 1 else 0
    for name in SIGNAL_SERIES:
        shape = signals[name].shape
        width = (inputs if name == "u" else y_d.shape[1]) if channels else None
        expected = (n_trials, n) if not channels else (n_trials, n, width or "m")
        if shape != expected:
            what = "(K, N)" if not channels else "(K, N, m)" if name == "u" else "(K, N, p)"
            raise ResultError(
                path,
                f"array '{name}' must have shape {what} = ({', '.join(map(str, expected))}) "
                f"(K trials from {METRICS_FILE}, N samples from 't'{', p outputs from y_d' if channels else ''}), "
                f"got {shape}",
            )
    if not np.all(np.isfinite(t)):
        raise ResultError(path, "array 't' contains nan or inf")
    for name, array in raw.items():
        signals.setdefault(name, array)
    return signals


# --------------------------------------------------------------------------- manifest.json


def _require(path: Path, mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in mapping:
        raise ResultError(path, f"missing key '{where}{key}'")
    return mapping[key]


def _require_object(path: Path, mapping: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    value = _require(path, mapping, key, "")
    if not isinstance(value, dict):
        raise ResultError(path, f"key '{key}' must be an object, got {type(value).__name__}")
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _read_manifest(path: Path) -> dict[str, Any]:
    try:
        manifest = read_json(path)
    except FileFormatError as exc:
        raise ResultError(exc.path, exc.problem) from None
    if not isinstance(manifest, dict):
        raise ResultError(path, f"top level must be a JSON object, got {type(manifest).__name__}")

    scenario = _require_object(path, manifest, "scenario")
    name = _require(path, scenario, "name", "scenario.")
    if not isinstance(name, str) or not name:
        raise ResultError(path, f"key 'scenario.name' must be a non-empty string, got {name!r}")
    law = _require_object(path, manifest, "law")
    law_name = _require(path, law, "law", "law.")
    if not isinstance(law_name, str) or not law_name:
        raise ResultError(path, f"key 'law.law' must be a non-empty string, got {law_name!r}")

    gains = _require_object(path, manifest, "gains")
    for key in ("gamma", "l"):
        value = _require(path, gains, key, "gains.")
        matrix = (key == "gamma" and isinstance(value, list) and value
                  and all(isinstance(row, list) and row and all(_is_number(x) for x in row) for row in value))
        if value is not None and not _is_number(value) and not matrix:
            raise ResultError(path, f"key 'gains.{key}' must be a number{', a gain matrix' if key == 'gamma' else ''} "
                                    f"or null, got {value!r}")

    summary = _require_object(path, manifest, "summary")
    for key in ("initial_rms", "final_rms"):
        value = _require(path, summary, key, "summary.")
        if not _is_number(value):
            raise ResultError(path, f"key 'summary.{key}' must be a number, got {value!r}")
    for key in ("trials_to_10pct", "trials_to_1pct"):
        value = _require(path, summary, key, "summary.")
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
            raise ResultError(path, f"key 'summary.{key}' must be a non-negative integer or null, got {value!r}")
    return manifest
