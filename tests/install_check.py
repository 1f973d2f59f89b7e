"""The install path of a pip user, checked end to end (``make check-install``; ``.ci/run`` runs it).

The wheel (tests/wheel_build.py: ``$SMCILC_WHEEL``, else built here) is installed with its dependencies and
pythonfmu into a fresh virtual environment outside the checkout; then, in a scratch folder with an empty FMU
cache and nothing of the checkout on any path, the commands a pip user runs: ``smcilc --version``, ``smcilc fmus
build``, ``run``, ``verify``, ``verify --recheck``, ``regress nightly --cases PATTERN`` (against the baselines the
wheel carries), ``reproduce`` and the README's "Bring your own FMU" walk-through as written.  Each step must exit 0
and leave what it promises; the time of each is printed.  Exit status 0 when every step passed, 1 otherwise.

Usage: ``python tests/install_check.py [--keep]`` (``--keep``: leave the temporary folder for a look).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from fnmatch import fnmatch
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

from readme_blocks import byof_commands
from wheel_build import ROOT, WheelError, the_wheel

REGRESS_CASES = "gantry_nominal_*"
"""The nightly cases the check runs (full length, verified where a certificate applies)."""


class StepFailed(RuntimeError):
    """A step exited non-zero or did not leave what it promises."""


class Check:
    """The venv, the scratch folder and the environment the steps run in; the time each step took."""

    def __init__(self, root: Path) -> None:
        self.root, self.venv, self.work = root, root / "venv", root / "work"
        self.bin = self.venv / "bin"
        self.times: list[tuple[str, float]] = []
        keep = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "SMCILC_"))}
        self.env = {**keep, "PATH": f"{self.bin}{os.pathsep}{os.environ.get('PATH', '')}",
                    "SMCILC_FMU_DIR": str(root / "fmu-cache"), "PIP_DISABLE_PIP_VERSION_CHECK": "1"}

    def step(self, name: str, argv: list[str], cwd: Path | None = None, timeout: float = 1200) -> str:
        """Run ``argv`` (its program from the venv) and return its output; raise :class:`StepFailed` unless 0."""
        program = self.bin / argv[0]
        command = [str(program) if program.exists() else argv[0], *argv[1:]]
        start = time.perf_counter()
        try:
            done = subprocess.run(command, cwd=cwd or self.work, env=self.env, capture_output=True, text=True,
                                  timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            raise StepFailed(f"{name}: no end within {timeout:g} s: {shlex.join(argv)}") from exc
        self.times.append((name, time.perf_counter() - start))
        if done.returncode != 0:
            tail = "\n".join((done.stdout + done.stderr).splitlines()[-30:])
            raise StepFailed(f"{name}: exit status {done.returncode}: {shlex.join(argv)}\n{tail}")
        print(f"  {name:<34} {self.times[-1][1]:7.1f} s", flush=True)
        return done.stdout

    def expect(self, name: str, condition: bool, what: str) -> None:
        if not condition:
            raise StepFailed(f"{name}: {what}")


def wheel_version(wheel: Path) -> str:
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        return next(line.split(":", 1)[1].strip() for line in z.read(meta).decode().splitlines()
                    if line.startswith("Version:"))


def run_checks(check: Check, wheel: Path) -> None:
    """Every step of the module docstring, in order."""
    check.step("venv", [sys.executable, "-m", "venv", str(check.venv)], cwd=check.root)
    check.step("pip install wheel + pythonfmu", ["python", "-m", "pip", "install", "--quiet", str(wheel), "pythonfmu"],
               cwd=check.root)
    check.work.mkdir()
    where = check.step("import location", ["python", "-c", "import smcilc; print(smcilc.__file__)"]).strip()
    check.expect("import location", Path(where).is_relative_to(check.venv) and not Path(where).is_relative_to(ROOT),
                 f"smcilc imported from {where}, not from the fresh environment")

    version = check.step("smcilc --version", ["smcilc", "--version"])
    check.expect("smcilc --version", version.startswith(f"smcilc {wheel_version(wheel)}"),
                 f"expected smcilc {wheel_version(wheel)}, got {version.strip()!r}")

    check.step("smcilc fmus build", ["smcilc", "fmus", "build"])
    built = sorted(Path(check.env["SMCILC_FMU_DIR"]).glob("*.fmu"))
    # 4 plants (gantry, injection, positioning stage, two-axis stage) x FMI 2/3 co-simulation + the two continuous
    # plants' model-exchange variants on FMI 2/3
    check.expect("smcilc fmus build", len(built) == 12, f"expected the 12 bundled FMUs, found {len(built)}")

    check.step("smcilc run", ["smcilc", "run", "gantry_nominal_smc", "--out", "run", "--quiet"])
    summary = json.loads((check.work / "run" / "manifest.json").read_text())["summary"]
    check.expect("smcilc run", summary["final_rms"] < 1e-6 * summary["initial_rms"], f"did not learn: {summary}")

    check.step("smcilc verify", ["smcilc", "verify", "gantry_nominal_smc", "--out", "verify", "--quiet"])
    certificate = json.loads((check.work / "verify" / "certificate.json").read_text())
    check.expect("smcilc verify", certificate["passed"] and (check.work / "verify" / "report.html").is_file(),
                 "no passing certificate and report")
    check.step("smcilc verify --recheck", ["smcilc", "verify", "--recheck", "verify/certificate.json"])

    check.step(f"smcilc regress nightly --cases {REGRESS_CASES}",
               ["smcilc", "regress", "nightly", "--cases", REGRESS_CASES, "--out", "regress", "--quiet"])
    record = json.loads((check.work / "regress" / "regress.json").read_text())
    verdicts = {c["name"]: c["verdict"] for c in record["cases"]}
    suite = tomllib.loads((ROOT / "cosim" / "suites" / "nightly.toml").read_text(encoding="utf-8"))
    expected = {c["name"] for c in suite["case"] if fnmatch(c["name"], REGRESS_CASES)}
    check.expect("smcilc regress", set(verdicts) == expected and set(verdicts.values()) == {"pass"},
                 f"expected {len(expected)} passing cases, got {verdicts}")

    check.step("smcilc reproduce", ["smcilc", "reproduce", "--out", "reproduce", "--quiet"])
    figures = sorted((check.work / "reproduce").glob("fig*.png"))
    check.expect("smcilc reproduce", (check.work / "reproduce" / "summary.md").is_file() and len(figures) >= 10,
                 f"expected summary.md and the 10 figures, found {len(figures)} figures")

    byof = check.work / "byof"
    byof.mkdir()
    for command in byof_commands():
        argv = shlex.split(command)
        check.step(f"README: {command[:26]}", argv + (["--quiet"] if argv[1] in ("run", "verify") else []), cwd=byof)
    summary = json.loads((byof / "results" / "heater" / "manifest.json").read_text())["summary"]
    passed = json.loads((byof / "results" / "heater" / "verification" / "certificate.json").read_text())["passed"]
    check.expect("README walk-through", summary["final_rms"] <= 1e-6 * summary["initial_rms"] and passed,
                 f"the heater did not learn to 1e-6 or its certificate failed: {summary}")


def main(argv: list[str]) -> int:
    keep = "--keep" in argv
    root = Path(tempfile.mkdtemp(prefix="smcilc-install-check-"))
    start = time.perf_counter()
    try:
        wheel = the_wheel(root / "dist")
        print(f"install check: {wheel.name} into a fresh environment in {root}", flush=True)
        run_checks(Check(root), wheel)
    except (StepFailed, WheelError) as exc:
        print(f"install check FAILED: {exc}", file=sys.stderr)
        return 1
    finally:
        if keep:
            print(f"kept {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    print(f"install check passed in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
