"""A campaign's output folder, written as a set.

``smcilc run SCENARIO --out DIR`` holds ``DIR`` through a :class:`ResultSet`:

- ``DIR`` is **locked** (``DIR/.smcilc.lock``, an advisory ``flock``): a second run into it gets a clear
  error instead of mixing its files in;
- it is **checked writable before the first trial**, and the memory and disk a campaign needs are
  estimated before it starts;
- what a previous run left there is removed first (its manifest before anything else, so the folder is
  never a complete-looking mix): the files its manifest lists, the result files smcilc writes, temporary
  ``.partial`` files, what ``smcilc export`` wrote there by default (``feedforward.*``) and, unless resuming,
  its checkpoint.  Files smcilc did not write are left alone;
- results are written file by file (each atomically) and **completed by ``manifest.json``, written last**,
  which lists every file with its size and sha256; readers (:func:`smcilc.reports.results.load_campaign`)
  refuse a folder without it or with a file that does not match.  ``"status"`` is ``"completed"``, or
  ``"failed"`` with a ``failed_at`` record (trial, sample, cause) when the plant failed: the finished trials
  are written either way.

``signals.npz`` is written deterministically (fixed zip timestamps and order), so the same campaign gives
the same bytes, resumed or not.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np

from smcilc.cosim.checkpoint import Checkpoint
from smcilc.cosim.errors import InputError
from smcilc.cosim.io import atomic_path, read_json, sha256_file, write_json

METRICS_FILE = "metrics.csv"
SIGNALS_FILE = "signals.npz"
MANIFEST_FILE = "manifest.json"
RESULT_FILES = (METRICS_FILE, SIGNALS_FILE, MANIFEST_FILE)
EXPORT_STEM = "feedforward"  # `smcilc export` writes DIR/feedforward.<ext> by default
EXPORT_FILES = tuple(f"{EXPORT_STEM}{ext}" for ext in (".txt", ".mat", ".csv", ".fmu"))
LOCK_FILE = ".smcilc.lock"
CHECKPOINT_DIR = "checkpoint"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class OutputError(InputError):
    """The output folder cannot be used: not writable, locked by another run, or too little space (exit 2)."""


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` whose bytes depend on the arrays only (atomically).

    Entries in name order, with a fixed timestamp and permissions.
    """
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, array in sorted(arrays.items()):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buffer.getvalue())


def file_record(path: Path) -> dict:
    """Size and sha256 of a result file, as the manifest lists it."""
    return {"bytes": path.stat().st_size, "sha256": sha256_file(path)}


class ResultSet:
    """A locked output folder for one campaign (a context manager).

    Parameters
    ----------
    path : str or Path
        The ``--out`` folder (created if needed).
    resume : bool
        Keep the previous run's checkpoint (``--resume``).
    checkpoint_interval_s : float
        Least time between two checkpoints.

    Raises
    ------
    OutputError
        If the folder cannot be created or written, or another run holds it.
    """

    def __init__(self, path: str | Path, resume: bool = False, checkpoint_interval_s: float | None = None) -> None:
        self.path = Path(path)
        self.resume = resume
        kwargs = {} if checkpoint_interval_s is None else {"interval_s": checkpoint_interval_s}
        self.checkpoint = Checkpoint(self.path / CHECKPOINT_DIR, **kwargs)
        self._lock: int | None = None

    # -- holding the folder ------------------------------------------------------------------------------
    def __enter__(self) -> ResultSet:
        self._created = [p for p in (self.path, *self.path.parents) if not p.exists()]
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot create the output folder ({exc.strerror})") from None
        if not self.path.is_dir():
            raise OutputError(f"{self.path}: the output folder is a file")
        self._acquire()
        try:
            self._probe()
            if not self.resume:
                self.clear()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._release()
        for folder in self._created:  # a run that wrote nothing leaves no folder behind
            try:
                folder.rmdir()
            except OSError:
                break

    def _acquire(self) -> None:
        lock = self.path / LOCK_FILE
        while True:
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise OutputError(f"{self.path}: the output folder is not writable ({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EACCES):
                    raise OutputError(f"{self.path}: the output folder is in use by another smcilc run "
                                      f"(pid {holder}); wait for it or choose another --out") from None
                raise OutputError(f"{self.path}: cannot lock the output folder ({exc.strerror})") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino  # not a lock file its holder just removed
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                self._lock = fd
                return
            os.close(fd)

    def _release(self) -> None:
        if self._lock is not None:
            with contextlib.suppress(OSError):
                (self.path / LOCK_FILE).unlink()
            os.close(self._lock)
            self._lock = None

    def _probe(self) -> None:
        """Write and remove a file, so an unwritable folder fails before the first trial."""
        try:
            with atomic_path(self.path / ".smcilc-probe", durable=False) as tmp:
                tmp.write_bytes(b"probe")
            (self.path / ".smcilc-probe").unlink()
        except OSError as exc:
            raise OutputError(f"{self.path}: the output folder is not writable ({exc.strerror})") from None

    def check_space(self, nbytes: float, what: str) -> None:
        """Refuse a campaign whose files need more than the free disk space of the folder."""
        free = shutil.disk_usage(self.path).free
        if nbytes > free:
            from smcilc.cosim.ilc.lifted import format_bytes

            raise OutputError(f"{self.path}: {what} need up to {format_bytes(nbytes)} on disk, but only "
                              f"{format_bytes(free)} is free; use --metrics-only, fewer trials or another --out")

    def clear(self) -> None:
        """Remove what a previous run left: its manifest first, then its files, partials and checkpoint."""
        listed: list[str] = []
        manifest = self.path / MANIFEST_FILE
        with contextlib.suppress(OSError, ValueError, AttributeError, TypeError):
            listed = list(read_json(manifest).get("files", {}))
        manifest.unlink(missing_ok=True)
        for name in {*listed, *RESULT_FILES, *EXPORT_FILES}:  # an export of the old run is stale
            target = self.path / name
            if "/" not in name and "\\" not in name and name not in ("", ".", "..") and target.is_file():
                target.unlink()
        for partial in self.path.glob(".*.partial"):
            partial.unlink(missing_ok=True)
        self.checkpoint.remove()

    # -- writing the set ---------------------------------------------------------------------------------
    def write(self, files: dict[str, bytes | dict], manifest: dict) -> Path:
        """Write result files, then ``manifest.json`` listing them; remove the checkpoint when completed.

        Parameters
        ----------
        files : dict
            File name -> bytes (written as is) or dict of arrays (written with :func:`write_npz`).
        manifest : dict
            JSON-able manifest; ``"files"`` is added.
        """
        (self.path / MANIFEST_FILE).unlink(missing_ok=True)
        for name in RESULT_FILES:
            if name not in files and name != MANIFEST_FILE:
                (self.path / name).unlink(missing_ok=True)
        for name, content in files.items():
            if isinstance(content, dict):
                write_npz(self.path / name, content)
            else:
                with atomic_path(self.path / name) as tmp:
                    tmp.write_bytes(content)
        records = {name: file_record(self.path / name) for name in files}
        write_json(self.path / MANIFEST_FILE, {**manifest, "files": records})
        if manifest.get("status") == "completed":
            self.checkpoint.remove()
        return self.path
