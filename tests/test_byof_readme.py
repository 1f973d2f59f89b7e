"""The README's "Bring your own FMU" commands, run as written (in a scratch folder, as a pip-install user would)."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

from readme_blocks import byof_commands

from smcilc.cosim.cli import main
from smcilc.fmus.example import EXAMPLE


def test_readme_worked_example_runs_from_the_shipped_source_to_verify(tmp_path):
    commands = byof_commands()
    assert [" ".join(c.split()[:2]) for c in commands] == [
        "smcilc fmus", "pythonfmu build", "smcilc inspect", "smcilc init", "smcilc run", "smcilc verify"]
    bin_dir = Path(sys.executable).parent
    for command in commands:
        argv = shlex.split(command)
        argv[0] = str(bin_dir / argv[0])
        done = subprocess.run(argv + (["--quiet"] if argv[1] in ("run", "verify") else []), cwd=tmp_path,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
    assert (tmp_path / "Heater.py").read_bytes() == EXAMPLE.read_bytes()
    summary = json.loads((tmp_path / "results" / "heater" / "manifest.json").read_text())["summary"]
    assert summary["final_rms"] <= 1e-6 * summary["initial_rms"]
    assert json.loads((tmp_path / "results" / "heater" / "verification" / "certificate.json").read_text())["passed"]


def test_the_example_is_written_once_and_never_over_a_different_file(tmp_path, capsys):
    assert main(["fmus", "example", "--out", str(tmp_path / "new")]) == 0
    written = tmp_path / "new" / "Heater.py"
    assert written.read_bytes() == EXAMPLE.read_bytes() and "pythonfmu build -f" in capsys.readouterr().out
    assert main(["fmus", "example", "--out", str(tmp_path / "new")]) == 0  # the same file: kept
    written.write_text("# my own heater\n")
    assert main(["fmus", "example", "--out", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(written) in err and "--force" in err
    assert written.read_text() == "# my own heater\n"
    assert main(["fmus", "example", "--out", str(tmp_path / "new"), "--force"]) == 0
    assert written.read_bytes() == EXAMPLE.read_bytes()


def test_the_walk_through_needs_no_file_of_a_clone():
    """A pip-install user has no tests/ or .venv/: the commands may not name them."""
    assert not [c for c in byof_commands() if "tests/" in c or ".venv" in c]
