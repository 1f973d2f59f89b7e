"""The version of the code that runs: the release, and the commit it was built from or runs from.

:func:`release` is the version of the installed distribution that holds *this* code, computed by
setuptools-scm from the git history when it was built or installed (``0.1.devN+g<commit>`` between tags,
``.dYYYYMMDD`` appended when the tree had modified tracked files).  Another installed ``smcilc`` (a stale
``smcilc.egg-info`` in the working folder, a second environment on the path) is not taken for it.

An editable install keeps running from its checkout after later commits, so :func:`code_version` asks git
for the checkout's own commit and whether tracked files are modified; an installed wheel names the commit
of its build (from the release).  Manifests, certificates, regression sidecars and JUnit properties record
:func:`code_version`; ``smcilc --version`` prints :func:`describe`.  Dependency-free (standard library only)
and cheap to import: git and the distribution metadata are read on first use, once per process.
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # smcilc/ in a wheel, the repository in a checkout
DISTRIBUTION = "smcilc"
_LOCAL = re.compile(r"\+g(?P<commit>[0-9a-f]{7,40})(?P<dirty>\.d\d{8})?$")
_GIT_ENV = ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE", "GIT_OBJECT_DIRECTORY", "GIT_CEILING_DIRECTORIES")


def _owns_this_code(dist) -> bool:
    """True if the distribution ``dist`` installed the package running here (normally or editable)."""
    try:
        direct = json.loads(dist.read_text("direct_url.json") or "null")
    except ValueError:
        direct = None
    if isinstance(direct, dict) and (direct.get("dir_info") or {}).get("editable"):
        url = str(direct.get("url", ""))
        return url.startswith("file://") and Path(url[len("file://"):]).resolve() == PACKAGE_ROOT
    try:
        return Path(str(dist.locate_file("smcilc/__init__.py"))).resolve() == PACKAGE_ROOT / "__init__.py"
    except OSError:
        return False


@functools.lru_cache(maxsize=1)
def release() -> str:
    """The version of the installed distribution that holds this code, ``"unknown"`` when none does."""
    from importlib import metadata

    for dist in metadata.distributions(name=DISTRIBUTION):
        if _owns_this_code(dist):
            return dist.version
    return "unknown"


def _git(*args: str) -> str | None:
    # the checkout of this file, nothing else; never the index lock (a status killed with its process would
    # leave index.lock behind, and a status beside the user's own git commands would block them)
    env = {**{k: v for k, v in os.environ.items() if k not in _GIT_ENV}, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        done = subprocess.run(["git", "-C", str(PACKAGE_ROOT), *args], capture_output=True, text=True, timeout=10,
                              env=env)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_version() -> dict:
    """``{"version", "commit", "modified"}`` of the running code.

    Returns
    -------
    dict
        ``version``: :func:`release`.  From a git checkout (the package's folder is the repository root):
        ``commit`` the full hash of ``HEAD`` and ``modified`` whether tracked files differ from it (None if
        git could not tell).  From an installed build: ``commit`` the abbreviated hash setuptools-scm put in
        the release and ``modified`` whether that build's tree had modified tracked files (None for a release
        without a commit in it, e.g. a tagged release or one built without git).
    """
    version = release()
    if (PACKAGE_ROOT / ".git").exists():
        commit = _git("rev-parse", "--verify", "HEAD")
        if commit:
            status = _git("status", "--porcelain", "--untracked-files=no")
            return {"version": version, "commit": commit, "modified": None if status is None else bool(status)}
    commit, modified = release_commit(version)
    return {"version": version, "commit": commit, "modified": modified}


def release_commit(version: str) -> tuple[str | None, bool | None]:
    """The commit a setuptools-scm release names and whether its tree was modified, ``(None, None)`` if it names
    none (``"0.1.dev5+gabc1234.d20250101"`` -> ``("abc1234", True)``)."""
    match = _LOCAL.search(version)
    return (None, None) if match is None else (match["commit"], match["dirty"] is not None)


def describe(version: dict | None = None) -> str:
    """One line naming the code, as ``smcilc --version`` prints it.

    ``smcilc 0.1.dev5+gabc1234, commit abc1234`` (an installed build), ``smcilc 0.1.dev5+gabc1234, commit
    abc1234... (tracked files modified)`` (a checkout), with a note when the checkout has moved on since the
    editable install computed its release.

    Parameters
    ----------
    version : dict, optional
        A :func:`code_version` record (e.g. read from a certificate); default: the running code's.
    """
    v = code_version() if version is None else version
    text = f"smcilc {v['version']}"
    if v["commit"] is None:
        return text
    state = {True: " (tracked files modified)", False: "", None: " (modified: unknown)"}[v["modified"]]
    text += f", commit {v['commit']}{state}"
    installed, _ = release_commit(v["version"])
    if installed and not v["commit"].startswith(installed):
        text += f"; the release was computed at commit {installed} when this checkout was installed"
    return text
