"""The public API (import smcilc) and the version that names the code; the README example runs in test_install.py."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import smcilc
from smcilc.cosim import version
from smcilc.cosim.cli import main
from smcilc.cosim.regress.sweep import parse_sets

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("casadi", "matplotlib", "distributed", "fmpy", "numpy", "importlib.metadata")


def test_every_public_name_resolves_and_import_stays_cheap():
    assert sorted(dir(smcilc)) == sorted(smcilc.__all__)
    for name in smcilc.__all__:
        assert getattr(smcilc, name) is not None, name
    assert smcilc.Certificate.__module__ == "smcilc.optim.certificate" and issubclass(smcilc.InputError, ValueError)
    with pytest.raises(AttributeError, match="no attribute 'run'"):
        smcilc.run  # noqa: B018
    code = (f"import json, sys, smcilc; before = [m for m in {HEAVY} if m in sys.modules]; smcilc.run_campaign; "
            f"smcilc.verify; print(json.dumps([before, [m for m in {HEAVY} if m in sys.modules]]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported_by_import, imported_by_lookup = json.loads(done.stdout)
    assert imported_by_import == [] and not {"casadi", "matplotlib", "distributed"} & set(imported_by_lookup)


def test_api_refuses_what_it_cannot_do_with_one_line(tmp_path):
    with pytest.raises(smcilc.InputError, match="resume=True needs the result folder"):
        smcilc.run_campaign("gantry_nominal_p", resume=True)
    with pytest.raises(smcilc.InputError, match=r"key 'law.gama': unknown key 'gama' in \[law\]"):
        smcilc.load_scenario("gantry_nominal_p", {"law.gama": 1.0})
    result = smcilc.run_campaign(smcilc.load_scenario("gantry_nominal_p", {"trials": 3}), keep_signals=False,
                                 in_process=True)
    with pytest.raises(smcilc.InputError, match="verify needs the campaign's signals"):
        smcilc.verify(result)
    taken = tmp_path / "scenario.toml"
    taken.write_text("# mine\n")
    with pytest.raises(smcilc.InputError, match="exists; choose another --out or pass --force"):
        smcilc.init_scenario(tmp_path / "none.fmu", "u", "y", out=taken)
    assert taken.read_text() == "# mine\n"
    with pytest.raises(smcilc.InputError, match="not_a_suite"):
        smcilc.run_suite("not_a_suite", out=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_sweep_sets_as_a_mapping_equal_the_options():
    assert parse_sets({"law.gamma": [200.0, 400.0], "seed": range(1, 3), "trials": 5}) == \
        parse_sets(["law.gamma=200.0,400.0", "seed=1..2", "trials=5"])
    with pytest.raises(smcilc.InputError, match="sets: key 'seed': no values"):
        parse_sets({"seed": []})


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def test_code_version_names_this_checkout_and_the_cli_prints_it(capsys):
    v = smcilc.code_version()
    assert v["commit"] == git("rev-parse", "HEAD")  # computed independently, by git here
    assert v["modified"] == bool(git("status", "--porcelain", "--untracked-files=no"))
    assert v["version"] == smcilc.__version__ and smcilc.__version__ not in ("", "unknown")
    assert main(["--version"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"smcilc {smcilc.__version__}, commit {v['commit']}") and out.count("\n") == 1


def test_release_strings_and_records_are_read_as_setuptools_scm_writes_them():
    assert version.release_commit("0.1.dev5+gabc1234") == ("abc1234", False)
    assert version.release_commit("0.1.dev5+gabc1234.d20250101") == ("abc1234", True)
    assert version.release_commit("0.2.0") == (None, None)
    record = {"version": "0.1.dev5+gabc1234", "commit": "abc1234def", "modified": False}
    assert version.describe(record) == "smcilc 0.1.dev5+gabc1234, commit abc1234def"
    moved = {**record, "commit": "fedcba98", "modified": True}
    assert version.describe(moved) == ("smcilc 0.1.dev5+gabc1234, commit fedcba98 (tracked files modified); the "
                                       "release was computed at commit abc1234 when this checkout was installed")
    assert version.describe({"version": "0.2.0", "commit": None, "modified": None}) == "smcilc 0.2.0"


def test_release_is_not_taken_from_another_installed_smcilc(tmp_path, monkeypatch):
    """A distribution named smcilc that does not hold this code (a stale egg-info, another environment)."""
    other = tmp_path / "smcilc-9.9.9.dist-info"
    other.mkdir()
    (other / "METADATA").write_text("Metadata-Version: 2.1\nName: smcilc\nVersion: 9.9.9\n")
    (other / "RECORD").write_text("smcilc/__init__.py,,\n")
    real = version.release()
    monkeypatch.syspath_prepend(str(tmp_path))
    version.release.cache_clear()
    try:
        assert "9.9.9" in [d.version for d in metadata.distributions(name="smcilc")]  # visible, and first
        assert version.release() == real != "9.9.9"
    finally:
        version.release.cache_clear()
