"""The wheel, built once: offline, from the tracked files (what a fresh clone holds).

One build serves ``tests/test_install.py`` and the install check (``make check-install``): ``make wheel`` writes it
to ``dist/`` and ``.ci/run`` names it in ``$SMCILC_WHEEL`` for both; without that variable each builds its own.
Run as a script: ``python tests/wheel_build.py DIR`` builds into ``DIR`` and prints the wheel's path.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WHEEL_ENV = "SMCILC_WHEEL"


class WheelError(RuntimeError):
    """The wheel cannot be built or the named one does not exist."""


def tracked_files() -> list[str]:
    """The repository's tracked files that exist in the working tree."""
    done = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True)
    return [f for f in done.stdout.decode().split("\0") if f and (ROOT / f).is_file()]


def checkout_version() -> str:
    """The version setuptools-scm gives the checkout (``0.1.devN+g<commit>`` between tags): the copy the wheel is
    built from has no git history, and would otherwise get the fallback version of a release that does not exist."""
    from setuptools_scm import get_version

    return get_version(root=str(ROOT))


def build_wheel(out: Path) -> Path:
    """Build the wheel into ``out`` from a copy of the tracked files, with this environment's setuptools."""
    setuptools = tuple(int(p) for p in metadata.version("setuptools").split(".")[:2])
    if setuptools < (77, 0):
        raise WheelError(f"setuptools {metadata.version('setuptools')} cannot build this project (needs >= 77, a "
                         "test extra): reinstall with `make .venv/.installed` or `pip install -e '.[test]'`")
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="smcilc-src-") as tmp:
        src = Path(tmp)
        for name in tracked_files():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
        done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                               "--no-index", "-q", "-w", str(out)], capture_output=True, text=True,
                              env={**os.environ, "SETUPTOOLS_SCM_PRETEND_VERSION_FOR_SMCILC": checkout_version()})
    if done.returncode != 0:
        raise WheelError(f"pip wheel failed:\n{done.stdout}\n{done.stderr}")
    (found,) = out.glob("smcilc-*.whl")
    return found


def the_wheel(out: Path) -> Path:
    """The wheel ``$SMCILC_WHEEL`` names, else one built into ``out``."""
    named = os.environ.get(WHEEL_ENV)
    if not named:
        return build_wheel(out)
    path = Path(named)
    if not path.is_file() or not path.name.endswith(".whl"):
        raise WheelError(f"{WHEEL_ENV}={named}: expected a built .whl file (make wheel), found none")
    return path


if __name__ == "__main__":
    print(build_wheel(Path(sys.argv[1])))
