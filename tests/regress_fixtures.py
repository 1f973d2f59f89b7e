"""Plants and suites the regression tests build for themselves (real FMUs compiled from C, real files)."""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

from smcilc.fmus.build import build_fmu
from smcilc.fmus.spec import load_spec

LINEAR_SPEC = """
name = "testplant"
description = "2-state discrete-time test plant"
source = "regression tests"
kind = "discrete_linear"
sample_time = 1.0
time_unit = "sample"
state_names = ["x1", "x2"]
[units]
u = "1"
tau = "1"
y = "1"
[descriptions]
u = "input"
tau = "disturbance"
y = "output"
[matrices]
A = [[{a11}, 0.3], [-0.2, 0.5]]
Bu = [1.0, 0.5]
Btau = [1.0, 0.0]
C = [1.0, 0.0]
x0 = [0.0, 0.0]
"""

# A plant whose doStep raises SIGSEGV once the input exceeds `limit` (the first identification impulse does).
CRASH_SPEC = """
name = "crashplant"
description = "first-order plant that segfaults on a large input"
source = "regression tests"
kind = "continuous_nonlinear"
sample_time = 0.1
time_unit = "s"
substeps = 2
rhs_file = "crash.c"
state_names = ["x"]
[units]
u = "1"
tau = "1"
y = "1"
[descriptions]
u = "input"
tau = "disturbance"
y = "output"
[matrices]
C = [1.0]
x0 = [0.0]
[parameters]
limit = { value = 0.5, unit = "1", description = "input beyond which the FMU crashes" }
"""

CRASH_C = """
#include <signal.h>
static void plant_rhs(const double *x, double u, double tau, const double *p, double *dx) {
    if (fabs(u) > p[0]) {
        raise(SIGSEGV);
    }
    dx[0] = -x[0] + u + tau;
}
"""

SCENARIO = """
trials = {trials}
horizon = {horizon}
seed = 3
[plant]
fmu = "{fmu}"
[reference]
kind = "expression"
expression = "{expression}"
[law]
{law}
"""

SMC = 'kind = "smc"\nalpha = 0.5\ngamma = "auto"'
P = 'kind = "p"\nalpha = 0.5\ngamma = "proposed"'


def build_test_plants(root: Path) -> dict[str, Path]:
    """Compile the test plants: ``a`` and ``b`` (a11 = 0.6 vs 0.63, same variables) and ``crash``."""
    root.mkdir(parents=True, exist_ok=True)
    plants = {}
    for key, a11 in (("a", 0.6), ("b", 0.63)):
        spec_dir = root / f"spec_{key}"
        spec_dir.mkdir(exist_ok=True)
        (spec_dir / "testplant.toml").write_text(LINEAR_SPEC.format(a11=a11))
        plants[key] = Path(build_fmu(load_spec(spec_dir / "testplant.toml"), 2, root / f"built_{key}").path)
    crash_dir = root / "spec_crash"
    crash_dir.mkdir(exist_ok=True)
    (crash_dir / "crashplant.toml").write_text(CRASH_SPEC)
    (crash_dir / "crash.c").write_text(CRASH_C)
    plants["crash"] = Path(build_fmu(load_spec(crash_dir / "crashplant.toml"), 2, root / "built_crash").path)
    return plants


def write_scenario(path: Path, fmu: str, law: str = SMC, trials: int = 12, horizon: int = 25,
                   expression: str = "sin(0.25 * t)") -> Path:
    path.write_text(SCENARIO.format(trials=trials, horizon=horizon, fmu=fmu, law=law, expression=expression))
    return path


def write_suite(folder: Path, body: str, plant: Path | None = None) -> Path:
    """A suite file ``suite.toml`` in ``folder``; ``plant`` is copied to ``folder/plant.fmu``."""
    folder.mkdir(parents=True, exist_ok=True)
    if plant is not None:
        shutil.copyfile(plant, folder / "plant.fmu")
    path = folder / "suite.toml"
    path.write_text(textwrap.dedent(body))
    return path


def installed_copy(site: Path) -> Path:
    """A copy of this package as a wheel installs it (``site/smcilc``, no git checkout): ``PYTHONPATH=site``."""
    from smcilc.cosim.version import PACKAGE_ROOT

    shutil.copytree(PACKAGE_ROOT, site / "smcilc", ignore=shutil.ignore_patterns(
        ".git", ".venv", "tests", "results", "benchmarks", "*.egg-info", "__pycache__", "build"))
    return site
