"""The version of the code that runs: the release, and the commit it was built from or runs from.

``release()`` is the installed distribution's version, computed by setuptools-scm from the git history when
the package was built or installed (``0.1.devN+g<commit>`` between tags).  An editable install keeps
running from its checkout after later commits, so :func:`code_version` asks git for the commit of the
checkout itself when there is one; an installed wheel names the commit of its build.
"""

from __future__ import annotations

import functools
import re
import subprocess
from importlib import metadata
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # smcilc/ in a wheel, the repository in a checkout


def release() -> str:
    """The installed distribution's version (``"unknown"`` when the package is not installed)."""
    try:
        return metadata.version("smcilc")
    except metadata.PackageNotFoundError:
        return "unknown"


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(PACKAGE_ROOT), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """``{"version", "commit", "modified"}`` of the running code.

    ``commit`` is the full hash of the checkout the package runs from (``modified``: tracked files differ
    from it), else the abbreviated hash setuptools-scm put in the release (``modified`` then unknown:
    ``None``), else ``None``.
    """
    version = release()
    if (PACKAGE_ROOT / ".git").exists():
        commit = _git("rev-parse", "HEAD")
        if commit:
            status = _git("status", "--porcelain", "--untracked-files=no")
            return {"version": version, "commit": commit, "modified": None if status is None else bool(status)}
    match = re.search(r"\+g([0-9a-f]{7,40})", version)
    return {"version": version, "commit": match.group(1) if match else None, "modified": None}


def describe() -> str:
    """One line: ``smcilc 0.1.dev5+gabc1234 (commit abc1234..., modified)``."""
    v = code_version()
    if v["commit"] is None:
        return f"smcilc {v['version']}"
    state = {True: ", modified", False: "", None: ""}[v["modified"]]
    return f"smcilc {v['version']} (commit {v['commit']}{state})"
