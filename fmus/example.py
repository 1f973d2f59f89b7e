"""The example plant of the README's walk-through "Bring your own FMU", for users without a clone.

``smcilc fmus example`` writes ``Heater.py`` (shipped in ``smcilc/fmus/examples/``): a heated block as a
Python class that the third-party exporter pythonfmu (``pip install pythonfmu``) turns into an FMI 2.0
co-simulation FMU, ``pythonfmu build -f Heater.py -d build``.  The tests build their ``Heater`` from the same file.
"""

from __future__ import annotations

import errno
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parent / "examples" / "Heater.py"
"""The example's source."""


def write_example(folder: str | Path = ".", force: bool = False) -> Path:
    """Write ``Heater.py`` into ``folder`` (created if missing) and return its path.

    Raises
    ------
    FileExistsError
        If a different ``Heater.py`` is there already and ``force`` is false (an identical one is kept).
    """
    target = Path(folder) / EXAMPLE.name
    text = EXAMPLE.read_text(encoding="utf-8")
    if target.exists() and not force:
        if target.is_file() and target.read_text(encoding="utf-8", errors="replace") == text:
            return target
        raise FileExistsError(errno.EEXIST, "exists and is not the example; --force replaces it", str(target))
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text, encoding="utf-8")
    return target
