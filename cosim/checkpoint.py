"""Campaign checkpoints: the master's state between two trials, written atomically every few seconds.

``smcilc run SCENARIO --out DIR`` keeps ``DIR/checkpoint/`` while a campaign runs, and leaves it behind when
the campaign is interrupted (Ctrl-C, SIGKILL) or its plant fails, so that ``--resume`` continues it:

``state.json``
    Format version, the scenario key (:func:`scenario_key`), the FMU's sha256, the trials done ``k``, the
    gains and how they were designed, the scalars of the law's state (its latched phase...), ``V`` of the
    last trial, the phases so far and the wall time so far.  Written last: the commit point.
``state-<k>.npz``
    Named by ``state.json``, so the commit point never pairs with the arrays of another save: ``u_k``, the
    observer's ``z_0`` and the scalars' array companions (``z_k``...), the probe output ``omega_k`` of the next
    trial, and the metrics of trials ``0..k-1``.
``identification.npz``
    The lifted model identified from the FMU (written once), so a resumed campaign does not identify again.
``<signal>.f64``
    Per-trial signal rows (float64, N per row), appended; rows beyond ``k`` are cut off on resume.

Nothing else is smcilc's in the folder, and nothing else is ever removed from it (:meth:`Checkpoint.remove`);
a folder of that name holding other files is the user's (:meth:`Checkpoint.foreign`).  A checkpoint that
cannot be read or does not fit the campaign (truncated, edited, arrays of another shape) is a
:class:`CheckpointError` (exit 2), and so is a write that fails (a full disk): the last committed checkpoint
stands.

There is no random-number state to keep: trial ``k`` draws its disturbance from
``default_rng([seed, k])`` (:func:`smcilc.cosim.signals.trial_rng`), whatever ran before it.  Resuming refuses a
checkpoint of another campaign (another identity, :mod:`smcilc.cosim.identity`: any key but the file's
location, name and description and the worker's limits ``trial_timeout`` and ``memory_limit``), of another
``--metrics-only`` choice, or of an FMU with another sha256.  Arrays are stored as ``.npy``/raw
float64, never pickled.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import re
import stat
import time
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.ilc.identify import Identification
from smcilc.cosim.ilc.lifted import BlockToeplitzOperator, DenseOperator, ToeplitzOperator, format_bytes
from smcilc.cosim.io import CHECKPOINT_FORMAT as FORMAT
from smcilc.cosim.io import atomic_path, dumps, loads, read_json, write_json
from smcilc.cosim.result_layout import ResultLayout
from smcilc.cosim.scenario import Scenario

DEFAULT_INTERVAL_S = 3.0
SIGNALS = ("u", "y", "e", "tau", "theta_hat", "theta", "omega")  # per trial, N samples each (unless --metrics-only)
# the names a checkpoint folder holds (and their temporary .NAME.XXXXXXXX.partial while written): nothing else
# in it is smcilc's, and nothing else is ever removed
_OWN_NAME = re.compile(rf"(state\.json|state-\d+\.npz|identification\.npz|({'|'.join(SIGNALS)})\.f64)")
_PARTIAL = re.compile(r"\.(state\.json|state-\d+\.npz|identification\.npz)\.[A-Za-z0-9_]{8}\.partial")


class CheckpointError(InputError):
    """A checkpoint is missing, unreadable or belongs to another campaign (exit 2)."""


def scenario_key(scenario: Scenario, keep_signals: bool) -> str:
    """SHA-256 of what a checkpoint may be resumed with: the campaign and its ``--metrics-only`` choice.

    The campaign is its identity (:func:`smcilc.cosim.identity.campaign_identity`: the resolved scenario
    without file location, name and the worker's limits, the files it reads by content); the choice of keeping signals
    is added because the checkpoint's files depend on it.  The FMU is checked apart, by its sha256
    (:func:`check_fmu`), once it is open.
    """
    digest = hashlib.sha256(campaign_identity(scenario).digest.encode())
    digest.update(f"keep_signals={keep_signals}".encode())
    return digest.hexdigest()


@dataclass
class CampaignState:
    """The master's state between trial ``k - 1`` and trial ``k`` (everything a resumed campaign needs).

    Attributes
    ----------
    k : int
        Trials done (the next trial).
    u : ndarray
        Input ``u_k`` of the next trial.
    v_prev : float or None
        ``||e_{k-1}||^2``, for ``delta_v``.
    omega_next : ndarray or None
        Probe output ``omega_k`` of the next trial (with an observer).
    gains : dict
        The gains and how they were designed (empty before trial 0).
    z0 : ndarray or None
        The observer's initial state.
    law_state : dict or None
        :meth:`smcilc.cosim.ilc.laws.IlcLaw.state` (None before trial 0).
    metrics : dict of ndarray
        Metric columns, length K (valid for trials ``< k``); ``phase`` is a list of length ``k``.
    signals : dict of ndarray
        Signal rows, shape (K, N) or (0, N) without kept signals (valid for trials ``< k``).
    wall_s : float
        Wall time spent on the campaign before this run.
    """

    k: int
    u: np.ndarray
    v_prev: float | None
    omega_next: np.ndarray | None
    gains: dict
    z0: np.ndarray | None
    law_state: dict | None
    metrics: dict
    signals: dict
    wall_s: float = 0.0


def _split(state: dict | None) -> tuple[dict, dict]:
    """Law state into JSON scalars and arrays."""
    scalars, arrays = {}, {}
    for name, value in (state or {}).items():
        (arrays if isinstance(value, np.ndarray) else scalars)[name] = value
    return scalars, arrays


class Checkpoint:
    """The checkpoint folder of one result folder.

    Parameters
    ----------
    folder : Path
        ``DIR/checkpoint``.
    interval_s : float
        Least time between two checkpoints (:meth:`due`).
    """

    def __init__(self, folder: str | Path, interval_s: float = DEFAULT_INTERVAL_S) -> None:
        self.folder = Path(folder)
        self.interval_s = float(interval_s)
        self._last = time.monotonic()
        self._rows = 0  # signal rows already in the journal files
        self._key: str | None = None
        self._fmu: str | None = None
        self._saved: int | None = None  # the trials of the last checkpoint written or loaded

    @property
    def exists(self) -> bool:
        """True when a committed checkpoint is on disk."""
        return (self.folder / "state.json").is_file()

    def start(self, scenario: Scenario, keep_signals: bool, info, identification: Identification) -> None:
        """Begin a fresh checkpoint of a campaign on the FMU ``info`` describes (the identification is written now)."""
        self.remove()
        self._key, self._fmu, self._rows, self._saved = scenario_key(scenario, keep_signals), info.sha256, 0, None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            H = identification.H
            nbytes = 8 * (H.markov.size if isinstance(H, ToeplitzOperator) else H.shape[0] ** 2) + 8192
            with _naming(self.folder / "identification.npz", nbytes):
                _write_identification(self.folder / "identification.npz", identification)
        except OSError as exc:
            raise self._write_error(exc, Path(exc.filename), None) from None

    def due(self, k: int) -> bool:
        """True when the last checkpoint is older than the interval (``k``: the trials done)."""
        return time.monotonic() - self._last >= self.interval_s

    def save(self, state: CampaignState, wall_s: float) -> None:
        """Write ``state`` atomically (signal rows appended first, ``state.json`` last)."""
        if self._key is None:
            raise RuntimeError("Checkpoint.save before Checkpoint.start or load")
        try:
            self._save(state, wall_s)
        except OSError as exc:
            raise self._write_error(exc, Path(exc.filename) if exc.filename else self.folder, self._saved) from None
        self._saved = state.k
        self._last = time.monotonic()

    def _write_error(self, exc: OSError, path: Path, saved: int | None) -> CheckpointError:
        """One line for a failed checkpoint write: the file, why, the bytes it needs and the space left, what
        stands (a checkpoint without a commit point is removed)."""
        left = space_left(self.folder.parent)
        if saved is None:
            self.remove()
        needs = getattr(exc, "smcilc_bytes", None)
        size = f"it needs about {format_bytes(needs)}; " if needs else ""
        kept = (f"the checkpoint of trial {saved} stands" if saved is not None else "no checkpoint was kept")
        return CheckpointError(f"{path}: {exc.strerror or exc} while writing the checkpoint ({size}{left}): the "
                               f"previous result set is intact and {kept}; free some space, then rerun"
                               + (" with --resume" if saved is not None else ""))

    def _save(self, state: CampaignState, wall_s: float) -> None:
        k = state.k
        for name, rows in state.signals.items():
            if rows.shape[0]:
                journal = self.folder / f"{name}.f64"
                mode = "r+b" if self._rows else "wb"
                row_bytes = rows[0].size * 8  # N values, or N x channels with several channels
                with _naming(journal, (k - self._rows) * row_bytes), open(journal, mode) as fh:
                    fh.truncate(self._rows * row_bytes)
                    fh.seek(0, os.SEEK_END)
                    fh.write(np.ascontiguousarray(rows[self._rows:k]).tobytes())
                    fh.flush()
                    os.fsync(fh.fileno())
        self._rows = k
        scalars, arrays = _split(state.law_state)
        numeric = {f"metric.{c}": v[:k] for c, v in state.metrics.items() if c != "phase"}
        optional = {"omega_next": state.omega_next, "z0": state.z0}
        arrays_name = f"state-{k}.npz"
        saved = {"u": state.u, **numeric, **{f"law.{n}": v for n, v in arrays.items()},
                 **{n: v for n, v in optional.items() if v is not None}}
        nbytes = sum(np.asarray(v).nbytes for v in saved.values()) + 300 * len(saved)
        with _naming(self.folder / arrays_name, nbytes), atomic_path(self.folder / arrays_name) as tmp, \
                open(tmp, "wb") as fh:
            np.savez(fh, **saved)
        doc = {"format": FORMAT, "scenario_key": self._key, "fmu_sha256": self._fmu, "k": k, "arrays": arrays_name,
               "v_prev": state.v_prev, "gains": state.gains, "law_state": scalars,
               "law_arrays": sorted(arrays), "has_law": state.law_state is not None,
               "phase": list(state.metrics["phase"][:k]), "signals": sorted(state.signals),
               "signal_rows": k, "wall_s": wall_s}
        with _naming(self.folder / "state.json", 4096 + 16 * k):
            write_json(self.folder / "state.json", doc, indent=None)
        for old in self.folder.glob("state-*.npz"):  # only after the commit point names the new one
            if old.name != arrays_name:
                old.unlink(missing_ok=True)

    def load(self, scenario: Scenario, keep_signals: bool, trials: int, n: int) -> tuple[CampaignState, Identification]:
        """Read the checkpoint of this campaign, checked to fit it (trials done, array shapes, signal rows).

        Raises
        ------
        CheckpointError
            If there is none, it is unreadable (truncated, edited, of another format), it belongs to another
            scenario or ``--metrics-only`` choice, or its contents do not fit the campaign.
        """
        path = self.folder / "state.json"
        if not path.is_file():
            raise CheckpointError(f"{self.folder.parent}: no checkpoint to resume (nothing interrupted here)")
        foreign = self.foreign()
        if foreign:
            raise CheckpointError(f"{self.folder}: holds {foreign}, which smcilc did not write: not a checkpoint")
        try:
            doc = read_json(path)
            if not isinstance(doc, dict):
                raise CheckpointError(f"{path}: not a checkpoint (a JSON {type(doc).__name__}, not an object)")
            key = scenario_key(scenario, keep_signals)
            if doc.get("format") != FORMAT:
                raise CheckpointError(f"{path}: checkpoint format {doc.get('format')!r}, this smcilc reads {FORMAT}")
            if doc.get("scenario_key") != key:
                raise CheckpointError(
                    f"{path}: the checkpoint is of another campaign (scenario keys, the files it reads or "
                    "--metrics-only differ); run without --resume to start afresh")
            k = doc["k"]
            _expect(path, "k", k, isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= trials,
                    f"an integer 0..{trials} (the trials of this campaign)")
            name = doc["arrays"]
            _expect(path, "arrays", name, isinstance(name, str) and re.fullmatch(r"state-\d+\.npz", name) is not None,
                    "a file name state-<k>.npz beside it")
            arrays = _read_npz(self.folder / name)
            layout = dataclasses.replace(ResultLayout.of(scenario), n=n)  # the caller's horizon n
            _shape(self.folder / name, "u", arrays.get("u"), layout.signal_shape("u"))
            for optional in ("omega_next", "z0"):
                if optional in arrays:
                    _shape(self.folder / name, optional, arrays[optional], (n,))
            metrics = {}
            for column, values in arrays.items():
                if column.startswith("metric."):
                    _shape(self.folder / name, column, values, (k,))
                    full = np.full(trials, np.nan)
                    full[:k] = values
                    metrics[column[len("metric."):]] = full
            metrics["iteration"] = np.arange(trials)
            phases = doc["phase"]
            _expect(path, "phase", f"{type(phases).__name__} of {len(phases) if isinstance(phases, list) else '?'}",
                    isinstance(phases, list) and len(phases) == k and all(isinstance(p, str) for p in phases),
                    f"a list of {k} phase names")
            metrics["phase"] = list(phases) + [None] * (trials - k)
            names = doc["signals"]
            _expect(path, "signals", names, isinstance(names, list) and set(names) <= set(SIGNALS),
                    f"a list of signal names ({', '.join(SIGNALS)})")
            signals = {}
            for signal in names:
                shape, size = layout.signal_shape(signal), layout.row_size(signal)
                rows = np.full((trials if keep_signals else 0, *shape), np.nan)
                if keep_signals and k:
                    journal = self.folder / f"{signal}.f64"
                    have = journal.stat().st_size // 8 if journal.is_file() else 0
                    if have < k * size:
                        raise CheckpointError(f"{journal}: holds {have // size} signal rows of {size} values, the "
                                              f"checkpoint needs {k} (truncated?); run without --resume to start "
                                              "afresh")
                    rows[:k] = np.fromfile(journal, dtype=np.float64, count=k * size).reshape(k, *shape)
                signals[signal] = rows
            law_state = None
            if doc["has_law"]:
                _expect(path, "gains", doc["gains"], isinstance(doc["gains"], dict)
                        and {"gamma", "l"} <= set(doc["gains"]), "the gains gamma and l")
                _expect(path, "law_state", doc["law_state"], isinstance(doc["law_state"], dict), "an object")
                law_state = {**doc["law_state"], **{a: arrays[f"law.{a}"] for a in doc["law_arrays"]}}
            identification = _read_identification(self.folder / "identification.npz", layout)
            v_prev, wall_s = doc["v_prev"], float(doc["wall_s"])
            _expect(path, "v_prev", v_prev, v_prev is None or (isinstance(v_prev, (int, float))
                                                                and not isinstance(v_prev, bool)), "a number or null")
        except CheckpointError:
            raise
        except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError, EOFError, zipfile.BadZipFile,
                zlib.error) as exc:
            what = f"{type(exc).__name__}: {exc}" if not isinstance(exc, KeyError) else f"no {exc.args[0]!r}"
            raise CheckpointError(f"{self.folder}: checkpoint unreadable ({what}); run without --resume to start "
                                  "afresh") from None
        self._key, self._fmu, self._rows, self._saved = key, doc.get("fmu_sha256"), k, k
        state = CampaignState(k=k, u=arrays["u"], v_prev=v_prev, omega_next=arrays.get("omega_next"),
                              gains=doc["gains"], z0=arrays.get("z0"), law_state=law_state, metrics=metrics,
                              signals=signals, wall_s=wall_s)
        return state, identification

    @property
    def fmu_sha256(self) -> str | None:
        """The sha256 of the FMU of the checkpoint (after :meth:`load` or :meth:`start`)."""
        return self._fmu

    def check_fmu(self, sha256: str) -> None:
        """Refuse to resume on an FMU other than the checkpoint's."""
        check_fmu(self.folder, self._fmu, sha256)

    def _entries(self) -> list[os.DirEntry] | None:
        """The folder's entries (None: no folder, or not a real one)."""
        try:
            if not stat.S_ISDIR(os.lstat(self.folder).st_mode):
                return None
            with os.scandir(self.folder) as it:
                return list(it)
        except OSError:
            return None

    def bytes(self) -> int:
        """Bytes the checkpoint's own files hold on disk now."""
        return sum(e.stat(follow_symlinks=False).st_size for e in self._entries() or () if _own(e))

    def foreign(self) -> str:
        """What in the checkpoint's place smcilc did not write ("" when nothing: no folder, or a checkpoint's)."""
        if not os.path.lexists(self.folder):
            return ""
        entries = self._entries()
        if entries is None:
            return "a file (not a checkpoint folder)"
        others = sorted(e.name for e in entries if not _own(e))
        if not others:
            return ""
        return ", ".join(repr(n) for n in others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")

    def remove(self, force: bool = False) -> None:
        """Delete the checkpoint's own files, then its folder if that leaves it empty (the campaign completed).

        Nothing else is touched, except with ``force`` a file or link that takes the checkpoint folder's name.
        """
        entries = self._entries()
        if entries is None:
            if force and os.path.lexists(self.folder):
                self.folder.unlink()
            return
        for entry in entries:
            if _own(entry):
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)
        with contextlib.suppress(OSError):
            self.folder.rmdir()


@contextlib.contextmanager
def _naming(path: Path, nbytes: float):
    """Name the file being written (not its temporary name) and the bytes it needs in an OSError."""
    try:
        yield
    except OSError as exc:
        exc.filename, exc.smcilc_bytes = str(path), nbytes
        raise


def space_left(folder: Path) -> str:
    """``"1.2 MiB free"`` on the file system of ``folder``, or that no file can be created there (no inodes)."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return "free space unknown"
    free = f"{format_bytes(st.f_bavail * st.f_frsize)} free"
    return f"{free}, but no file can be created there (no free inodes)" if st.f_files and not st.f_favail else free


def _own(entry: os.DirEntry) -> bool:
    """A checkpoint's own file: one of its names (:data:`_OWN_NAME`), a regular file, not a link."""
    return (bool(_OWN_NAME.fullmatch(entry.name) or _PARTIAL.fullmatch(entry.name))
            and entry.is_file(follow_symlinks=False))


def check_fmu(folder: Path, expected: str | None, sha256: str) -> None:
    """Refuse to resume a checkpoint made with an FMU of sha256 ``expected`` on one of ``sha256``."""
    if expected is not None and sha256 != expected:
        raise CheckpointError(f"{folder}: the checkpoint was made with an FMU of sha256 {expected[:16]}, this one "
                              f"has {sha256[:16]}; run without --resume to start afresh")


def _write_identification(path: Path, ident: Identification) -> None:
    fields = {f.name: getattr(ident, f.name) for f in dataclasses.fields(ident) if f.name != "H"}
    H = ident.H
    data = H.markov if isinstance(H, (ToeplitzOperator, BlockToeplitzOperator)) else np.asarray(H.toarray())
    scalars = {k: v for k, v in fields.items() if not isinstance(v, np.ndarray)}
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, H=data, H_kind=np.array(H.kind), scalars=np.array(dumps(scalars, indent=None)),
                 **{k: v for k, v in fields.items() if isinstance(v, np.ndarray)})


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` the checkpoint wrote (read now, so a truncated file fails here)."""
    with np.load(path, allow_pickle=False) as z:
        return {name: z[name] for name in z.files}


def _expect(path: Path, key: str, found, ok: bool, expected: str) -> None:
    if not ok:
        text = repr(found)
        raise CheckpointError(f"{path}: key {key!r}: expected {expected}, found {text[:60]}"
                              f"{'...' if len(text) > 60 else ''}; run without --resume to start afresh")


def _shape(path: Path, name: str, array, shape: tuple[int, ...]) -> None:
    if array is None:
        raise CheckpointError(f"{path}: no array {name!r}; run without --resume to start afresh")
    if array.shape != shape or array.dtype.kind not in "fiu":
        raise CheckpointError(f"{path}: array {name!r} is {array.dtype} of shape {array.shape}, this campaign needs "
                              f"numbers of shape {shape} (a checkpoint of another campaign?); run without --resume")


def _read_identification(path: Path, layout: ResultLayout) -> Identification:
    """The identification of the checkpoint, its arrays checked to fit the campaign's ``layout``."""
    z = _read_npz(path)
    kind = str(z["H_kind"])
    n, m, p = layout.n, layout.inputs, layout.outputs
    shapes = {"toeplitz": (n,), "block_toeplitz": (n, p, m)}
    _shape(path, "H", z["H"], shapes.get(kind, (n * p, n * m)))
    if kind == "toeplitz":
        H = ToeplitzOperator(z["H"])
    elif kind == "block_toeplitz":
        H = BlockToeplitzOperator(z["H"])
    else:
        H = DenseOperator(z["H"], inputs=m, outputs=p)
    arrays = {name: a for name, a in z.items() if name not in ("H", "H_kind", "scalars")}
    _shape(path, "free_response", arrays.get("free_response"), layout.signal_shape("y"))
    scalars = loads(str(z["scalars"]))
    if not isinstance(scalars, dict):
        raise CheckpointError(f"{path}: 'scalars' is not an object; run without --resume to start afresh")
    return Identification(H=H, **arrays, **scalars)
