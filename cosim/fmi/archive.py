"""Checks on an FMU archive before anything in it is extracted or loaded."""

from __future__ import annotations

import zipfile
from pathlib import Path

from cosim.errors import PlantError

MAX_ARCHIVE_BYTES = 2 << 30
MAX_ARCHIVE_ENTRIES = 20_000


class FmuError(PlantError):
    """The FMU could not be opened, or an FMI call failed or gave bad output.

    Bad archives and model descriptions will become :class:`cosim.errors.InputError` (exit 2); failures while
    the FMU runs stay :class:`FmuError` (exit 3).
    """


def check_archive(path: Path) -> None:
    """Refuse archives that are not FMUs or could exhaust the disk when extracted."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (OSError, zipfile.BadZipFile) as exc:
        raise FmuError(f"{path}: not a readable FMU (zip) archive: {exc}") from None
    if len(infos) > MAX_ARCHIVE_ENTRIES:
        raise FmuError(
            f"{path}: archive has {len(infos)} entries, more than the limit {MAX_ARCHIVE_ENTRIES}"
        )
    total = sum(i.file_size for i in infos)
    if total > MAX_ARCHIVE_BYTES:
        raise FmuError(
            f"{path}: archive unpacks to {total} bytes, more than the limit {MAX_ARCHIVE_BYTES}"
        )
    for info in infos:
        name = info.filename
        if name.startswith(("/", "\\")) or ".." in Path(name).parts or ":" in name:
            raise FmuError(f"{path}: archive entry {name!r} points outside the FMU")
    if "modelDescription.xml" not in {i.filename for i in infos}:
        raise FmuError(
            f"{path}: archive has no modelDescription.xml, so it is not an FMU"
        )
