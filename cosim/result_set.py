"""An output folder, written as a set: what smcilc may delete there, the lock, and the commit.

``smcilc run SCENARIO --out DIR`` (and ``smcilc verify``) hold ``DIR`` through a :class:`ResultSet`:

- **Locked** (:class:`~smcilc.cosim.folder_lock.FolderLock`): an exclusive ``flock`` on the folder itself, held
  on an open descriptor for the command's whole life, so a second command into ``DIR`` is refused at once;
  there is no lock file that removing could defeat (on a file system that cannot lock a folder, e.g. NFS, a
  lock file ``.smcilc.lock`` is locked instead, and removed at the end).
- **What is deleted -- only what smcilc wrote**.  A file of ``DIR`` is smcilc's when the previous
  ``manifest.json`` lists it (its ``files``, and the ``exports`` ``smcilc export`` recorded), it is a plain
  name directly inside ``DIR`` (a regular file, not a link) and its size and sha256 are those the manifest
  records.  Such files are replaced or removed when the new set is committed; everything else in ``DIR`` is
  left alone.  So are ``checkpoint/`` when it holds only a checkpoint's files, and the temporary
  ``.NAME.XXXXXXXX.partial`` files of a killed run.  A name the new set must write that is taken by anything
  else (the user's ``metrics.csv``, a ``checkpoint/`` folder of their own, a manifest that is not one) is
  refused, one line and exit 2, unless ``--force``, which overwrites that name only.
- **One command's set per folder**.  A folder holding another command's set is never mixed: the set of
  ``smcilc verify`` (its manifest says ``"command": "verify"``) is refused, or with ``--force`` replaced as
  a whole (its listed, unmodified files removed); a sweep's (``sweep.json``), a regression run's
  (``regress.json``) or a verification of an older smcilc (``certificate.json`` without a manifest), whose
  files smcilc cannot tell, is refused.  :func:`refuse_other_sets` is the same check for the commands that
  write folders of their own layout.
- **Nothing replaced until the new set is complete**.  The input files are read while the previous set is
  still there (a scenario may read a CSV of it); the new files are written to temporary names beside their
  targets and flushed to disk, the disk space they need is checked first, and only then, with the stop
  signals held back (:func:`smcilc.cosim.stop_signals.deferred`), the previous manifest is removed, the
  files are renamed into place, the previous set's files the new one does not have are removed, and
  ``manifest.json`` -- listing every file with its size and sha256 -- comes last.  A full disk while
  writing gives one line naming the file and the bytes needed; the previous set stays intact, and so does
  the checkpoint.  Readers (:func:`smcilc.reports.results.load_campaign`) refuse a folder without a
  manifest or with a file that does not match it.  ``"status"`` is ``"completed"``, or ``"failed"`` with a
  ``failed_at`` record (trial, sample, cause) when the plant failed: the finished trials are written either
  way.

``signals.npz`` is written deterministically (fixed zip timestamps and order), so the same campaign gives
the same bytes, resumed or not.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import shutil
import stat
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from smcilc.cosim.checkpoint import Checkpoint, space_left
from smcilc.cosim.folder_lock import FolderLock, OutputError
from smcilc.cosim.io import atomic_path, dumps, loads, sha256_file, write_json
from smcilc.cosim.stop_signals import deferred

METRICS_FILE = "metrics.csv"
SIGNALS_FILE = "signals.npz"
MANIFEST_FILE = "manifest.json"
RESULT_FILES = (METRICS_FILE, SIGNALS_FILE, MANIFEST_FILE)
EXPORT_STEM = "feedforward"  # `smcilc export` writes DIR/feedforward.<ext> by default (recorded in the manifest)
CERTIFICATE_FILE = "certificate.json"
VERIFY_FILES = (CERTIFICATE_FILE, "arrays.npz", "report.html")
CHECKPOINT_DIR = "checkpoint"
# the file that marks the set of a command whose files no smcilc manifest lists
SET_MARKERS = {CERTIFICATE_FILE: "verify", "sweep.json": "sweep", "regress.json": "regress"}
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)

__all__ = ["CHECKPOINT_DIR", "EXPORT_STEM", "MANIFEST_FILE", "METRICS_FILE", "RESULT_FILES", "SIGNALS_FILE",
           "VERIFY_FILES", "OutputError", "ResultSet", "file_record", "free_bytes", "npz_bytes",
           "owned_files", "read_manifest", "record_export", "refuse_other_sets", "run_files", "write_npz"]


# -- files -------------------------------------------------------------------------------------------------
def _npz_into(target, arrays: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, array in sorted(arrays.items()):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buffer.getvalue())


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` whose bytes depend on the arrays only (atomically).

    Entries in name order, with a fixed timestamp and permissions.
    """
    with atomic_path(path) as tmp:
        _npz_into(tmp, arrays)


def npz_bytes(arrays: dict[str, np.ndarray]) -> float:
    """An upper bound of the size of :func:`write_npz`'s file (deflate never grows data by more than 0.1 %)."""
    raw = sum(np.asanyarray(a).nbytes for a in arrays.values())
    return 1.001 * raw + 300.0 * len(arrays) + 1024.0


def file_record(path: Path) -> dict:
    """Size and sha256 of a result file, as the manifest lists it."""
    return {"bytes": path.stat().st_size, "sha256": sha256_file(path)}


def read_manifest(folder: str | Path) -> dict | None:
    """``DIR/manifest.json`` if it is an smcilc manifest (a JSON object with a ``files`` table), else None."""
    path = Path(folder) / MANIFEST_FILE
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return None
        doc = loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and isinstance(doc.get("files"), dict) else None


def _plain(name: object) -> bool:
    return (isinstance(name, str) and name not in ("", ".", "..") and not name.startswith(".")
            and "/" not in name and "\\" not in name and "\x00" not in name)


def owned_files(folder: str | Path, manifest: dict | None) -> dict[str, tuple[int, int]]:
    """The files of ``folder`` that ``manifest`` shows smcilc wrote: name -> (size, mtime_ns) as found now.

    Listed in its ``files`` or ``exports``, a plain name directly inside ``folder``, a regular file (not a
    link), of the size and sha256 the manifest records.
    """
    folder = Path(folder)
    owned: dict[str, tuple[int, int]] = {}
    if manifest is None:
        return owned
    listed = {**(manifest.get("exports") if isinstance(manifest.get("exports"), dict) else {}),
              **manifest["files"]}
    for name, record in listed.items():
        if not _plain(name) or not isinstance(record, dict):
            continue
        try:
            st = os.lstat(folder / name)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode) or st.st_size != record.get("bytes"):
            continue
        with contextlib.suppress(OSError):
            if sha256_file(folder / name) == record.get("sha256"):
                owned[name] = (st.st_size, st.st_mtime_ns)
    return owned


def _unchanged(path: Path, seen: tuple[int, int]) -> bool:
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISREG(st.st_mode) and (st.st_size, st.st_mtime_ns) == seen


def _other_set(folder: Path, command: str, manifest: dict | None) -> tuple[str, str] | None:
    """``(command, file)`` of another command's set in ``folder``, or None."""
    if manifest is not None:
        other = str(manifest.get("command", "run"))
        if other != command:
            return other, MANIFEST_FILE
    for marker, other in SET_MARKERS.items():
        if other != command and os.path.lexists(folder / marker) and not (
                manifest is not None and marker in manifest["files"]):
            return other, marker
    return None


def refuse_other_sets(folder: str | Path, command: str) -> None:
    """Refuse to write ``command``'s files into a folder holding another command's result set.

    For the commands that write folders of their own layout (``smcilc sweep``, ``smcilc regress``): call it
    before anything is written.

    Raises
    ------
    OutputError
        Naming the folder, the other command and the file that shows its set.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return
    other = _other_set(folder, command, read_manifest(folder))
    if other is not None:
        raise OutputError(f"{folder}: holds the result set of `smcilc {other[0]}` ({other[1]}); `smcilc {command}` "
                          "does not mix its files into it: choose another --out, or remove that set first")


def _format_bytes(nbytes: float) -> str:
    from smcilc.cosim.ilc.lifted import format_bytes

    return format_bytes(nbytes)


def run_files(keep_signals: bool) -> tuple[str, ...]:
    """The files a campaign's set writes besides its manifest."""
    return (METRICS_FILE, SIGNALS_FILE) if keep_signals else (METRICS_FILE,)


def free_bytes(folder: Path) -> int:
    """Free disk space of the file system of ``folder`` (for this user)."""
    return shutil.disk_usage(folder).free


def record_export(folder: str | Path, path: str | Path, **details) -> bool:
    """Record a file ``smcilc export`` wrote into a result set in its manifest (``exports``), so that the next
    set written there removes it with the rest; False (nothing recorded) when ``path`` is not directly in
    ``folder`` or ``folder`` has no smcilc manifest."""
    folder, path = Path(folder), Path(path)
    if path.parent.resolve() != folder.resolve() or not _plain(path.name):
        return False
    with FolderLock(folder):
        manifest = read_manifest(folder)
        if manifest is None:
            return False
        exports = manifest.get("exports") if isinstance(manifest.get("exports"), dict) else {}
        manifest["exports"] = {**exports, path.name: {**file_record(path), **details}}
        write_json(folder / MANIFEST_FILE, manifest)
    return True


# -- the set -----------------------------------------------------------------------------------------------
class ResultSet:
    """A locked output folder for one command (a context manager); see the module docstring.

    Parameters
    ----------
    path : str or Path
        The ``--out`` folder (created if needed).
    resume : bool
        Keep the previous run's checkpoint (``--resume``).
    checkpoint_interval_s : float
        Least time between two checkpoints.
    command : str
        The command whose set this is (``"run"``, ``"verify"``), recorded in a ``verify`` manifest.
    names : iterable of str, optional
        The files the new set will write besides ``manifest.json`` (default: those of ``command``:
        ``metrics.csv`` and ``signals.npz`` for a run, :data:`VERIFY_FILES` for a verification).
    force : bool
        Overwrite a name the new set writes that something else holds, and replace another command's set
        as a whole (``--force``).

    Raises
    ------
    OutputError
        If the folder cannot be created, locked or written, a name the set writes is taken, or another
        command's set is there.
    """

    def __init__(self, path: str | Path, resume: bool = False, checkpoint_interval_s: float | None = None, *,
                 command: str = "run", names: Iterable[str] | None = None, force: bool = False) -> None:
        self.path = Path(path)
        self.resume = resume
        self.command = command
        self.force = force
        default = run_files(True) if command == "run" else VERIFY_FILES
        self.names = (*tuple(default if names is None else names), MANIFEST_FILE)
        kwargs = {} if checkpoint_interval_s is None else {"interval_s": checkpoint_interval_s}
        self.checkpoint = Checkpoint(self.path / CHECKPOINT_DIR, **kwargs)
        self._lock = FolderLock(self.path)
        self._owned: dict[str, tuple[int, int]] = {}
        self._taken: dict[str, tuple[int, int] | None] = {}

    # -- holding the folder ------------------------------------------------------------------------------
    def __enter__(self) -> ResultSet:
        if self.path.is_symlink() and not self.path.exists():
            raise OutputError(f"{self.path}: the output folder is a symbolic link to {os.readlink(self.path)!r}, "
                              "which does not exist; create its target or choose another --out")
        self._created = [p for p in (self.path, *self.path.parents) if not os.path.lexists(p)]
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise OutputError(f"{self.path}: the output folder is a file") from None
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot create the output folder ({exc.strerror})") from None
        if not self.path.is_dir():
            raise OutputError(f"{self.path}: the output folder is a file")
        self._lock.acquire()
        try:
            self._probe()
            self._survey()
            self._clear_partials()
            if not self.resume and self.command == "run":
                self.checkpoint.remove(force=self.force)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()
        for folder in self._created:  # a command that wrote nothing leaves no folder behind
            try:
                folder.rmdir()
            except OSError:
                break

    def _probe(self) -> None:
        """Create and remove a file of a name of its own, so an unwritable folder fails before the first trial."""
        try:
            fd, name = tempfile.mkstemp(prefix=".smcilc-probe.", suffix=".partial", dir=self.path)
            os.close(fd)
            os.unlink(name)
        except OSError as exc:
            raise OutputError(f"{self.path}: the output folder is not writable ({exc.strerror})") from None

    def _survey(self) -> None:
        """What is in the folder: the previous set's files, the names taken, another command's set."""
        manifest = read_manifest(self.path)
        other = _other_set(self.path, self.command, manifest)
        if other is not None and (other[1] != MANIFEST_FILE or not self.force):
            remedy = ("choose another --out, or pass --force to replace that set as a whole"
                      if other[1] == MANIFEST_FILE else "choose another --out, or remove that set first")
            raise OutputError(f"{self.path}: holds the result set of `smcilc {other[0]}` ({other[1]}); "
                              f"`smcilc {self.command}` does not mix its files into it: {remedy}")
        self._owned = owned_files(self.path, manifest)
        if manifest is not None:
            self._owned[MANIFEST_FILE] = _seen(self.path / MANIFEST_FILE)
        self._taken = {}
        for name in self.names:
            target = self.path / name
            if os.path.lexists(target) and name not in self._owned:
                self._taken[name] = _seen(target) if target.is_file() and not target.is_symlink() else None
        if self.command == "run":
            foreign = self.checkpoint.foreign()
            if foreign and (self.resume or not self.force):
                remedy = "choose another --out or move them" + ("" if self.resume else ", or pass --force")
                raise OutputError(f"{self.checkpoint.folder}: holds {foreign}, which smcilc did not write; it does "
                                  f"not mix a checkpoint into it: {remedy}")
        refused = [name for name in self._taken if not self.force]
        if refused:
            what = ", ".join(refused)
            raise OutputError(f"{self.path / refused[0]}: exists and is not a file of an smcilc result set (not "
                              f"listed with this size and sha256 in {self.path / MANIFEST_FILE}); smcilc does not "
                              f"overwrite {what}: choose another --out, move {'it' if len(refused) == 1 else 'them'}"
                              ", or pass --force")

    def _clear_partials(self) -> None:
        """Remove the temporary files a killed command left for the names of this set."""
        for name in self.names:
            for partial in self.path.glob(f".{_glob_escape(name)}.????????.partial"):
                with contextlib.suppress(OSError):
                    if stat.S_ISREG(os.lstat(partial).st_mode):
                        partial.unlink()

    def check_space(self, nbytes: float, what: str) -> None:
        """Refuse when ``what`` needs more than the free disk space of the folder (``nbytes``, an estimate)."""
        free = free_bytes(self.path)
        if nbytes > free:
            raise OutputError(f"{self.path}: {what} need up to {_format_bytes(nbytes)} on disk, but only "
                              f"{_format_bytes(free)} is free; free some space, or choose another --out"
                              + (" (or use --metrics-only, fewer trials)" if self.command == "run" else ""))

    # -- writing the set ---------------------------------------------------------------------------------
    def write(self, files: dict[str, bytes | dict], manifest: dict) -> Path:
        """Commit a new set: ``files``, then ``manifest.json`` listing them; see the module docstring.

        Parameters
        ----------
        files : dict
            File name -> bytes (written as is) or dict of arrays (written as by :func:`write_npz`).
        manifest : dict
            JSON-able manifest; ``"files"`` is added (and ``"command"`` unless it is a run's).

        Raises
        ------
        OutputError
            Too little disk space, or a write failed (the path and the bytes needed named); the previous
            set and the checkpoint are left as they were.
        """
        sizes = {name: float(len(c)) if isinstance(c, bytes) else npz_bytes(c) for name, c in files.items()}
        manifest_guess = 4096.0 + 200.0 * len(files) + len(dumps(manifest))
        self.check_space(sum(sizes.values()) + manifest_guess, "the result files")
        staged: dict[str, Path] = {}
        try:
            for name, content in files.items():
                staged[name] = self._stage(name, content, sizes[name])
            records = {name: file_record(staged[name]) for name in files}
            doc = {**manifest, **({} if self.command == "run" else {"command": self.command}), "files": records}
            text = (dumps(doc) + "\n").encode()
            staged[MANIFEST_FILE] = self._stage(MANIFEST_FILE, text, len(text))
            with deferred():
                self._commit(staged)
        finally:
            for tmp in staged.values():
                with contextlib.suppress(OSError):
                    tmp.unlink()
        self._owned = {name: _seen(self.path / name) for name in (*files, MANIFEST_FILE)}
        self._taken = {}
        if manifest.get("status") == "completed" and self.command == "run":
            self.checkpoint.remove()
        return self.path

    def _stage(self, name: str, content: bytes | dict, size: float) -> Path:
        """Write one file under a temporary name beside its target, flushed to disk."""
        target = self.path / name
        tmp = None
        try:
            fd, tmp_name = tempfile.mkstemp(prefix=f".{name}.", suffix=".partial", dir=self.path)
            tmp = Path(tmp_name)
            with os.fdopen(fd, "wb") as fh:
                if isinstance(content, dict):
                    _npz_into(fh, content)
                else:
                    fh.write(content)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)
        except OSError as exc:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    tmp.unlink()
            kept = ("the previous result set is intact" + (f" and the checkpoint kept in {self.checkpoint.folder}"
                                                          if self.command == "run" and self.checkpoint.exists else ""))
            hint = "; free some space, then rerun" + (" with --resume" if self.command == "run"
                                                      and self.checkpoint.exists else "")
            raise OutputError(f"{target}: {exc.strerror or exc} while writing it (it needs about "
                              f"{_format_bytes(size)}; {space_left(self.path)}): {kept}"
                              f"{hint if exc.errno in (errno.ENOSPC, errno.EDQUOT) else ''}") from None
        return tmp

    def _commit(self, staged: dict[str, Path]) -> None:
        """Rename the staged files into place; remove the previous set's others; the manifest last."""
        for name in staged:
            target = self.path / name
            if target.is_dir() and not target.is_symlink():
                raise OutputError(f"{target}: is a folder; smcilc does not replace a folder by a file: nothing of "
                                  "the new set was written")
            if name in self._owned:
                ok = _unchanged(target, self._owned[name]) or not os.path.lexists(target)
            elif name in self._taken:
                ok = self.force
            else:
                ok = not os.path.lexists(target)
            if not ok:
                raise OutputError(f"{target}: changed or appeared while the command ran; smcilc does not overwrite "
                                  "it: nothing of the new set was written")
        (self.path / MANIFEST_FILE).unlink(missing_ok=True)  # the folder never holds a complete-looking mix
        for name, tmp in staged.items():
            if name != MANIFEST_FILE:
                os.replace(tmp, self.path / name)
        for name, seen in self._owned.items():  # the previous set's files the new one does not have
            if name not in staged and _unchanged(self.path / name, seen):
                (self.path / name).unlink()
        os.replace(staged[MANIFEST_FILE], self.path / MANIFEST_FILE)
        _fsync_folder(self.path)


def _seen(path: Path) -> tuple[int, int]:
    st = os.lstat(path)
    return st.st_size, st.st_mtime_ns


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        with contextlib.suppress(OSError):  # a file system that cannot sync a folder: the renames are done
            os.fsync(fd)
    finally:
        os.close(fd)
