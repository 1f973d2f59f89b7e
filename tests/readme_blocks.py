"""Code blocks of the README, as written: the tests and the install check run them."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def byof_commands(readme: Path = README) -> list[str]:
    """The shell commands of the walk-through "Bring your own FMU", comments dropped."""
    section = readme.read_text(encoding="utf-8").split("## Bring your own FMU", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]
