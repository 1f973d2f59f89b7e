"""An exclusive lock on an output folder, held on an open descriptor for a command's whole life.

``flock`` on the folder itself: there is no lock file that removing could defeat, and the lock goes with the
descriptor however the process ends.  Where a file system cannot lock a folder (NFS emulates ``flock`` with
byte-range locks, which a read-only descriptor cannot take) ``DIR/.smcilc.lock`` is locked instead, checked to
be the file still at that name, and removed at the end.  A refusal names the holder's pid where
``/proc/locks`` tells it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path

from smcilc.cosim.errors import InputError

__all__ = ["LOCK_FILE", "FolderLock", "OutputError"]

LOCK_FILE = ".smcilc.lock"  # only where a folder cannot be locked itself
_NO_FOLDER_LOCK = {errno.EBADF, errno.ENOLCK, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP}


class OutputError(InputError):
    """The output folder cannot be used: not writable, locked, a name taken, too little space (exit 2)."""


class FolderLock:
    """An exclusive ``flock`` on a folder, held on an open descriptor until :meth:`release` (a context manager).

    Where the file system cannot lock a folder (NFS), ``DIR/.smcilc.lock`` is locked instead.

    Raises
    ------
    OutputError
        If another process holds it (naming its pid where ``/proc/locks`` tells), or it cannot be taken.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self._fd: int | None = None
        self._file: Path | None = None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        try:
            fd = os.open(self.folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        except OSError as exc:
            raise OutputError(f"{self.folder}: cannot open the output folder ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in _NO_FOLDER_LOCK:
                self._acquire_file()
                return
            self._refuse(exc, self.folder)
        self._fd = fd

    def _acquire_file(self) -> None:
        lock = self.folder / LOCK_FILE
        while True:
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise OutputError(f"{self.folder}: the output folder is not writable ({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                self._refuse(exc, lock)
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino  # not a lock file its holder just removed
            except FileNotFoundError:
                same = False
            if same:
                self._fd, self._file = fd, lock
                return
            os.close(fd)

    def _refuse(self, exc: OSError, locked: Path) -> None:
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            holder = _lock_holder(locked)
            raise OutputError(f"{self.folder}: the output folder is in use by another smcilc command"
                              f"{f' (pid {holder})' if holder else ''}; wait for it or choose another --out") \
                from None
        raise OutputError(f"{self.folder}: cannot lock the output folder ({exc.strerror})") from None

    def release(self) -> None:
        if self._fd is not None:
            if self._file is not None:
                with contextlib.suppress(OSError):
                    self._file.unlink()
            os.close(self._fd)
            self._fd, self._file = None, None


def _lock_holder(path: Path) -> int | None:
    """The pid holding a ``flock`` on ``path``, from ``/proc/locks`` (Linux; None elsewhere or when not found)."""
    try:
        st = os.stat(path)
        wanted = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
        with open("/proc/locks", encoding="ascii") as fh:
            for line in fh:
                fields = line.split()
                if len(fields) >= 6 and fields[1] == "FLOCK" and fields[5] == wanted:
                    return int(fields[4])
    except (OSError, ValueError):
        return None
    return None
