"""The exit-status convention of every command, as `smcilc --help` and docs/results.md ("Exit status") document it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from smcilc.cosim import cli
from smcilc.cosim.cli import EXIT_STATUS, main
from smcilc.cosim.errors import PlantError


def _scenario(tmp_path, plant_lines: str, name: str = "s.toml"):
    path = tmp_path / name
    path.write_text(f"trials = 3\nhorizon = 11\n[plant]\n{plant_lines}\n[reference]\nkind = \"paper_gantry\"\n"
                    "[law]\nkind = \"p\"\ngamma = 100.0\n")
    return path


def test_help_documents_every_exit_status():
    out = subprocess.run([sys.executable, "-m", "smcilc", "--help"], capture_output=True, text=True, check=True)
    for code, words in ((0, "success"), (1, "check failed"), (2, "bad input"), (3, "plant failed"),
                        (4, "internal error"), (130, "interrupted")):
        line = next(line for line in out.stdout.splitlines() if line.strip().startswith(f"{code} "))
        assert words in line
    assert EXIT_STATUS in out.stdout


def test_bad_cli_arguments_exit_2(capsys):
    for argv in (["run", "gantry_nominal_p", "--trials", "0"], ["run", "gantry_nominal_p", "--trials", "-3"],
                 ["run", "gantry_nominal_p", "--trials", "many"], ["frobnicate"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--help" in err and "Traceback" not in err
    assert main(["run", "x", "--trials", "0"]) == 2
    assert "--trials: expected an integer >= 1, found 0" in capsys.readouterr().err


def test_plant_failure_exits_3_naming_trial_and_sample(tmp_path, capsys):
    """A real FMI error status: the gantry FMU refuses a step size that is not its sample time."""
    path = _scenario(tmp_path, 'bundled = "gantry_x"\nstep_size = 0.5')
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "restart-check trial 1 (before identification trial 1 of 13), sample t=0: doStep returned Error" in err
    assert "not the sample time" in err


def test_internal_error_exits_4_traceback_only_with_debug(monkeypatch, capsys, tmp_path):
    def broken(args):
        return 1 / 0

    monkeypatch.setattr(cli, "cmd_run", broken)
    argv = ["run", "gantry_nominal_p", "--out", str(tmp_path)]
    assert main(argv) == 4
    err = capsys.readouterr().err
    assert "internal error (ZeroDivisionError" in err and "please report" in err and "Traceback" not in err
    assert main(["--debug", *argv]) == 4
    err = capsys.readouterr().err
    assert "Traceback" in err and "1 / 0" in err
    assert main([*argv, "--debug"]) == 4 and "Traceback" in capsys.readouterr().err


@pytest.mark.parametrize(("exc", "code", "words"), [
    (KeyboardInterrupt(), 130, "smcilc: interrupted"),
    (PlantError("the FMU did something"), 3, "smcilc: plant failed: the FMU did something"),
    (FileNotFoundError(2, "No such file or directory", "/nowhere/x"), 2, "/nowhere/x: No such file"),
])
def test_exception_families_map_to_their_exit_status(monkeypatch, capsys, exc, code, words):
    def raising(args):
        raise exc

    monkeypatch.setattr(cli, "cmd_run", raising)
    assert main(["run", "gantry_nominal_p"]) == code
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
