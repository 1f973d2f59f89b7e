"""One import root: the wheel installs the package `smcilc` and nothing else beside it, with its package data, and
runs (`smcilc verify`, the README's Python API example as written) from a folder holding a user's own `cosim.py`,
`fmus.py`, `optim.py` and `reports.py`.

The wheel is built offline from the tracked files (what a fresh clone holds), with the build requirements of
pyproject.toml installed by the test extras (tests/wheel_build.py; the one ``make wheel`` built when
``$SMCILC_WHEEL`` names it), and used unzipped on PYTHONPATH ahead of the editable install.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from wheel_build import WheelError, the_wheel, tracked_files

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("cosim", "fmus", "optim", "reports")
DATA = ("fmus/specs/", "fmus/templates/", "cosim/scenarios/", "cosim/suites/", "cosim/schemas/",
        "reports/templates/", "cosim/fmi/native_loop.c")


def readme_example() -> str:
    """The code block of the README's section "Python API", as written."""
    section = (ROOT / "README.md").read_text(encoding="utf-8").split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("\n```", 1)[0] + "\n"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    try:
        return the_wheel(tmp_path_factory.mktemp("dist"))
    except WheelError as exc:
        pytest.fail(str(exc))


def test_the_wheel_holds_one_import_name_and_the_package_data(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        dist_info = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info"))
        top_level = z.read(f"{dist_info}/top_level.txt").decode().split()
        entry_points = z.read(f"{dist_info}/entry_points.txt").decode()
    assert {n.split("/")[0] for n in names} == {"smcilc", dist_info}
    assert top_level == ["smcilc"] and "smcilc = smcilc.cosim.cli:main" in entry_points
    tracked = tracked_files()
    code = [f for f in tracked if f.endswith(".py") and (f.split("/")[0] in SUBPACKAGES or "/" not in f)]
    data = [f for f in tracked if f.startswith(DATA)]
    assert "__init__.py" in code and "__main__.py" in code and len(data) > 300  # the baselines are most of it
    missing = sorted(f for f in code + data if f"smcilc/{f}" not in names)
    assert missing == [], missing
    assert not [n for n in names if n.startswith(("smcilc/tests/", "smcilc/benchmarks/"))]


def test_it_runs_beside_user_files_named_like_its_subpackages(wheel, tmp_path):
    site, work = tmp_path / "site", tmp_path / "work"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    work.mkdir()
    for name in SUBPACKAGES:
        (work / f"{name}.py").write_text(f"raise ImportError(\"the user's own {name}.py was imported\")\n")
    (work / "script.py").write_text(readme_example() + "import sys\nprint('FILE', smcilc.__file__)\n"
                                    "print('VERSION', smcilc.__version__, smcilc.code_version())\n"
                                    f"print('SHADOWED', sorted(m for m in sys.modules if m in {SUBPACKAGES!r}))\n")
    env = {**os.environ, "PYTHONPATH": str(site)}
    # the scratch files do shadow a top-level import of those names (so the runs below would catch one)
    probe = subprocess.run([sys.executable, "-c", "import reports"], cwd=work, env=env, capture_output=True, text=True)
    assert probe.returncode == 1 and "the user's own reports.py was imported" in probe.stderr
    runs = {"script": subprocess.Popen([sys.executable, "script.py"], cwd=work, env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True),
            "verify": subprocess.Popen([sys.executable, "-m", "smcilc", "verify", "gantry_nominal_smc", "--out", "v",
                                        "--quiet"], cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       text=True)}
    done = {name: (p.communicate(timeout=600), p.returncode) for name, p in runs.items()}
    for name, ((out, err), status) in done.items():
        assert status == 0, f"{name}: exit {status}\n{out}\n{err}"
    (script_out, _), _ = done["script"]
    assert f"FILE {site / 'smcilc' / '__init__.py'}" in script_out and "SHADOWED []" in script_out
    assert "converges: yes | passed: True" in script_out and "bad input:" in script_out
    assert (work / "gantry" / "manifest.json").is_file()
    assert (work / "gantry" / "verification" / "report.html").is_file()
    # the checkout's setuptools-scm release (tests/wheel_build.py): the commit built, '.dYYYYMMDD' if modified
    release = wheel.name.split("-")[1]
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    found = re.search(r"VERSION (\S+) \{'version': '(\S+)', 'commit': '([0-9a-f]{7,})', 'modified': (True|False)\}",
                      script_out)
    assert found and found[1] == found[2] == release and f"+g{found[3]}" in release, script_out
    assert head.startswith(found[3]) and found[4] == str(".d" in release.split("+")[1])
    (verify_out, _), _ = done["verify"]
    assert "gantry_nominal_smc (smc): gamma = " in verify_out and ": PASS" in verify_out
    assert (work / "v" / "certificate.json").is_file()
