"""The README's "Bring your own FMU" commands, run as written (in a scratch folder)."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Bring your own FMU", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]


def test_readme_worked_example_runs_from_inspect_to_verify(tmp_path):
    commands = _commands()
    assert [c.split()[1] if c.startswith(".venv/bin/smcilc") else c.split()[0] for c in commands] == [
        ".venv/bin/pythonfmu", "inspect", "init", "run", "verify"]
    bin_dir = Path(sys.executable).parent
    for command in commands:
        argv = shlex.split(command.replace("tests/fmu_sources", str(ROOT / "tests" / "fmu_sources")))
        argv[0] = str(bin_dir / Path(argv[0]).name)
        done = subprocess.run(argv + (["--quiet"] if argv[1] in ("run", "verify") else []), cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
    summary = json.loads((tmp_path / "results" / "heater" / "manifest.json").read_text())["summary"]
    assert summary["final_rms"] <= 1e-6 * summary["initial_rms"]
    assert json.loads((tmp_path / "results" / "heater" / "verification" / "certificate.json").read_text())["passed"]
