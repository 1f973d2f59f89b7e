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

There is no random-number state to keep: trial ``k`` draws its disturbance from
``default_rng([seed, k])`` (:func:`smcilc.cosim.signals.trial_rng`), whatever ran before it.  Resuming refuses a
checkpoint of another campaign (another identity, :mod:`smcilc.cosim.identity`: any key but the file's
location, name and description and the worker's limits ``trial_timeout`` and ``memory_limit``), of another
``--metrics-only`` choice, or of an FMU with another sha256.  Arrays are stored as ``.npy``/raw
float64, never pickled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.ilc.identify import Identification
from smcilc.cosim.ilc.lifted import BlockToeplitzOperator, DenseOperator, ToeplitzOperator
from smcilc.cosim.io import CHECKPOINT_FORMAT as FORMAT
from smcilc.cosim.io import atomic_path, dumps, loads, read_json, write_json
from smcilc.cosim.result_layout import ResultLayout
from smcilc.cosim.scenario import Scenario

DEFAULT_INTERVAL_S = 3.0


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

    @property
    def exists(self) -> bool:
        """True when a committed checkpoint is on disk."""
        return (self.folder / "state.json").is_file()

    def start(self, scenario: Scenario, keep_signals: bool, info, identification: Identification) -> None:
        """Begin a fresh checkpoint of a campaign on the FMU ``info`` describes (the identification is written now)."""
        shutil.rmtree(self.folder, ignore_errors=True)
        self.folder.mkdir(parents=True)
        self._key, self._fmu, self._rows = scenario_key(scenario, keep_signals), info.sha256, 0
        _write_identification(self.folder / "identification.npz", identification)

    def due(self, k: int) -> bool:
        """True when the last checkpoint is older than the interval (``k``: the trials done)."""
        return time.monotonic() - self._last >= self.interval_s

    def save(self, state: CampaignState, wall_s: float) -> None:
        """Write ``state`` atomically (signal rows appended first, ``state.json`` last)."""
        if self._key is None:
            raise RuntimeError("Checkpoint.save before Checkpoint.start or load")
        k = state.k
        for name, rows in state.signals.items():
            if rows.shape[0]:
                with open(self.folder / f"{name}.f64", "r+b" if self._rows else "wb") as fh:
                    fh.truncate(self._rows * rows[0].size * 8)
                    fh.seek(0, os.SEEK_END)
                    fh.write(np.ascontiguousarray(rows[self._rows:k]).tobytes())
                    fh.flush()
                    os.fsync(fh.fileno())
        self._rows = k
        scalars, arrays = _split(state.law_state)
        numeric = {f"metric.{c}": v[:k] for c, v in state.metrics.items() if c != "phase"}
        optional = {"omega_next": state.omega_next, "z0": state.z0}
        arrays_name = f"state-{k}.npz"
        with atomic_path(self.folder / arrays_name) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, u=state.u, **numeric, **{f"law.{n}": v for n, v in arrays.items()},
                     **{n: v for n, v in optional.items() if v is not None})
        doc = {"format": FORMAT, "scenario_key": self._key, "fmu_sha256": self._fmu, "k": k, "arrays": arrays_name,
               "v_prev": state.v_prev, "gains": state.gains, "law_state": scalars,
               "law_arrays": sorted(arrays), "has_law": state.law_state is not None,
               "phase": list(state.metrics["phase"][:k]), "signals": sorted(state.signals),
               "signal_rows": k, "wall_s": wall_s}
        write_json(self.folder / "state.json", doc, indent=None)
        for old in self.folder.glob("state-*.npz"):  # only after the commit point names the new one
            if old.name != arrays_name:
                old.unlink(missing_ok=True)
        self._last = time.monotonic()

    def load(self, scenario: Scenario, keep_signals: bool, trials: int, n: int) -> tuple[CampaignState, Identification]:
        """Read the checkpoint of this campaign.

        Raises
        ------
        CheckpointError
            If there is none, it is unreadable, or it belongs to another scenario or ``--metrics-only`` choice.
        """
        path = self.folder / "state.json"
        if not path.is_file():
            raise CheckpointError(f"{self.folder.parent}: no checkpoint to resume (nothing interrupted here)")
        try:
            doc = read_json(path)
            key = scenario_key(scenario, keep_signals)
            if doc.get("format") != FORMAT:
                raise CheckpointError(f"{path}: checkpoint format {doc.get('format')!r}, this smcilc reads {FORMAT}")
            if doc["scenario_key"] != key:
                raise CheckpointError(
                    f"{path}: the checkpoint is of another campaign (scenario keys, the files it reads or "
                    "--metrics-only differ); run without --resume to start afresh")
            k = int(doc["k"])
            if Path(doc["arrays"]).name != doc["arrays"]:
                raise ValueError(f"arrays file {doc['arrays']!r} is not a plain file name")
            with np.load(self.folder / doc["arrays"], allow_pickle=False) as z:
                arrays = {name: z[name] for name in z.files}
            metrics = {}
            for name, values in arrays.items():
                if name.startswith("metric."):
                    column = np.full(trials, np.nan)
                    column[:k] = values
                    metrics[name[len("metric."):]] = column
            metrics["iteration"] = np.arange(trials)
            metrics["phase"] = list(doc["phase"]) + [None] * (trials - k)
            signals = {}
            layout = ResultLayout.of(scenario)
            for name in doc["signals"]:
                shape = layout.signal_shape(name)
                rows = np.full((trials if keep_signals else 0, *shape), np.nan)
                if keep_signals and k:
                    data = np.fromfile(self.folder / f"{name}.f64", dtype=np.float64, count=k * layout.row_size(name))
                    rows[:k] = data.reshape(k, *shape)
                signals[name] = rows
            law_state = None
            if doc["has_law"]:
                law_state = {**doc["law_state"], **{name: arrays[f"law.{name}"] for name in doc["law_arrays"]}}
            identification = _read_identification(self.folder / "identification.npz")
        except CheckpointError:
            raise
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{self.folder}: checkpoint unreadable ({type(exc).__name__}: {exc}); run without "
                                  "--resume to start afresh") from None
        self._key, self._fmu, self._rows = key, doc["fmu_sha256"], k
        state = CampaignState(k=k, u=arrays["u"], v_prev=doc["v_prev"], omega_next=arrays.get("omega_next"),
                              gains=doc["gains"], z0=arrays.get("z0"), law_state=law_state, metrics=metrics,
                              signals=signals, wall_s=float(doc["wall_s"]))
        return state, identification

    @property
    def fmu_sha256(self) -> str | None:
        """The sha256 of the FMU of the checkpoint (after :meth:`load` or :meth:`start`)."""
        return self._fmu

    def check_fmu(self, sha256: str) -> None:
        """Refuse to resume on an FMU other than the checkpoint's."""
        check_fmu(self.folder, self._fmu, sha256)

    def remove(self) -> None:
        """Delete the checkpoint (the campaign completed)."""
        shutil.rmtree(self.folder, ignore_errors=True)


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


def _read_identification(path: Path) -> Identification:
    with np.load(path, allow_pickle=False) as z:
        kind = str(z["H_kind"])
        arrays = {name: z[name] for name in z.files if name not in ("H", "H_kind", "scalars")}
        scalars = loads(str(z["scalars"]))
        channels = scalars.get("channels") or {}
        if kind == "toeplitz":
            H = ToeplitzOperator(z["H"])
        elif kind == "block_toeplitz":
            H = BlockToeplitzOperator(z["H"])
        else:
            H = DenseOperator(z["H"], inputs=len(channels.get("inputs", [0])),
                              outputs=len(channels.get("outputs", [0])))
    return Identification(H=H, **arrays, **scalars)
