"""Checks on an FMU archive before anything in it is extracted or loaded, and a bounded extraction.

An FMU is a zip file from someone else.  Before extraction the archive is checked for its entry count,
declared total size, per-entry compression ratio (a zip bomb expands 1000-fold), entry names that
would land outside the extraction folder, encrypted or duplicate entries, and entries of every odd kind
(symbolic links, devices, FIFOs, sockets, folders with data, entries under a file, empty or '.' path parts);
extraction then streams each entry and enforces the limits on the bytes actually written (declared sizes
can lie).  After extraction, :func:`binary_path` checks that the model identifier is a plain file name and that the
shared library it names lies inside the extracted folder.
"""

from __future__ import annotations

import os
import re
import stat
import zipfile
import zlib
from pathlib import Path, PurePosixPath

from smcilc.cosim.errors import InputError, PlantError

MAX_ARCHIVE_BYTES = 2 << 30  # total uncompressed size
MAX_ARCHIVE_ENTRIES = 20_000
MAX_COMPRESSION_RATIO = 200  # uncompressed / compressed, for entries larger than RATIO_MIN_BYTES
RATIO_MIN_BYTES = 1 << 20
_CHUNK = 1 << 20
_PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")


class FmuError(PlantError):
    """The FMU failed while it ran: an FMI call returned an error status or gave bad output (exit 3)."""


class FmuInputError(InputError):
    """The FMU file is unusable: a bad archive, model description, binary or variable choice (exit 2)."""


_KINDS = {stat.S_IFLNK: "a symbolic link", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket"}


def _entry_problem(info: zipfile.ZipInfo) -> str | None:
    name = info.filename
    if "\x00" in name or "\\" in name or ":" in name:
        return "has a backslash, colon or NUL in its name"
    if name.startswith("/"):
        return "is an absolute path"
    if ".." in PurePosixPath(name).parts:
        return "points outside the FMU ('..')"
    if any(part in ("", ".") for part in name.rstrip("/").split("/")):
        return "has an empty or '.' component in its path"
    kind = stat.S_IFMT(info.external_attr >> 16)
    if kind in _KINDS:
        return f"is {_KINDS[kind]}, not a file or folder"
    if kind not in (0, stat.S_IFREG, stat.S_IFDIR):
        return f"has an unknown file type (mode {info.external_attr >> 16:o})"
    if info.is_dir() and info.file_size:
        return f"is a folder, but holds {info.file_size} bytes of data"
    return None


def check_archive(path: str | Path, required: str = "modelDescription.xml", what: str = "FMU") -> list[zipfile.ZipInfo]:
    """Refuse archives that are not FMUs (``what``, holding ``required``) or could exhaust the disk when extracted.

    Returns
    -------
    list of zipfile.ZipInfo
        The entries, checked.

    Raises
    ------
    FmuInputError
        Naming the file and the limit or entry at fault.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile, ValueError) as exc:
        raise FmuInputError(f"{path}: not a readable {what} (zip) archive: {exc}") from None
    if len(infos) > MAX_ARCHIVE_ENTRIES:
        raise FmuInputError(f"{path}: archive has {len(infos)} entries, more than the limit {MAX_ARCHIVE_ENTRIES}")
    total = sum(i.file_size for i in infos)
    if total > MAX_ARCHIVE_BYTES:
        raise FmuInputError(f"{path}: archive unpacks to {total} bytes, more than the limit {MAX_ARCHIVE_BYTES}")
    seen: set[str] = set()
    files = {i.filename for i in infos if not i.is_dir()}
    for info in infos:
        name = info.filename
        problem = _entry_problem(info)
        if problem:
            raise FmuInputError(f"{path}: archive entry {name!r} {problem}")
        parents = [str(parent) for parent in PurePosixPath(name).parents if str(parent) != "."]
        inside = next((parent for parent in parents if parent in files), None)
        if inside is not None:
            raise FmuInputError(f"{path}: archive entry {name!r} lies under entry {inside!r}, which is a file")
        if name.rstrip("/") in seen:
            raise FmuInputError(f"{path}: archive entry {name!r} appears twice")
        seen.add(name.rstrip("/"))
        if info.flag_bits & 0x1:
            raise FmuInputError(f"{path}: archive entry {name!r} is encrypted")
        if info.file_size > RATIO_MIN_BYTES and info.file_size > MAX_COMPRESSION_RATIO * max(info.compress_size, 1):
            raise FmuInputError(
                f"{path}: archive entry {name!r} expands {info.compress_size} bytes to {info.file_size} "
                f"(ratio {info.file_size / max(info.compress_size, 1):.0f}, limit {MAX_COMPRESSION_RATIO}): "
                "refused as a zip bomb")
    if required not in seen:
        raise FmuInputError(f"{path}: archive has no {required}, so it is not an {what}")
    return infos


def extract_archive(path: str | Path, dest: str | Path) -> None:
    """Check the archive, then extract it into ``dest`` with the limits enforced on the bytes written.

    Raises
    ------
    FmuInputError
        For an archive :func:`check_archive` refuses, corrupt data (bad deflate stream, CRC mismatch,
        truncation) or an entry that writes more than it declares.
    """
    infos = check_archive(path)
    root = Path(dest).resolve()
    written = 0
    with zipfile.ZipFile(path) as zf:
        for info in infos:
            target = (root / info.filename).resolve()
            if root not in target.parents and target != root:
                raise FmuInputError(f"{path}: archive entry {info.filename!r} points outside the FMU")
            size = 0
            try:
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(info) as src, open(target, "wb") as dst:
                    while block := src.read(_CHUNK):
                        size += len(block)
                        written += len(block)
                        if size > info.file_size or written > MAX_ARCHIVE_BYTES:
                            raise FmuInputError(
                                f"{path}: archive entry {info.filename!r} writes more than its declared "
                                f"{info.file_size} bytes")
                        dst.write(block)
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError) as exc:
                if isinstance(exc, FmuInputError):
                    raise
                raise FmuInputError(f"{path}: corrupt archive: entry {info.filename!r}: {exc}") from None
            except OSError as exc:  # an entry the file system refuses (a name too long...)
                raise FmuInputError(f"{path}: archive entry {info.filename!r} cannot be extracted "
                                    f"({exc.strerror or exc})") from None


def binary_path(unzipdir: str | Path, model_identifier: str, fmi3: bool, fmu: str | Path) -> str:
    """The shared library an FMU's ``modelIdentifier`` names, checked to lie inside ``unzipdir``.

    Raises
    ------
    FmuInputError
        If the identifier is not a plain file name, or the library for this platform is missing.
    """
    import fmpy

    if not isinstance(model_identifier, str) or not _PLAIN_NAME.fullmatch(model_identifier) \
            or ".." in model_identifier:
        raise FmuInputError(f"{fmu}: modelIdentifier {model_identifier!r} is not a plain file name "
                            "(letters, digits, '_', '.', '+', '-'; no path separators or '..')")
    platform = fmpy.platform_tuple if fmi3 else fmpy.platform
    root = os.path.realpath(unzipdir)
    library = os.path.realpath(os.path.join(root, "binaries", platform,
                                            model_identifier + fmpy.sharedLibraryExtension))
    if os.path.commonpath([root, library]) != root:
        raise FmuInputError(f"{fmu}: the binary for {model_identifier!r} resolves outside the FMU")
    if not os.path.isfile(library):
        raise FmuInputError(f"{fmu}: no binary for this platform: binaries/{platform}/"
                            f"{model_identifier}{fmpy.sharedLibraryExtension} is missing")
    return library

