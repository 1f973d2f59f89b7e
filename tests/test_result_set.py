"""The output folder as a set: lock, writability before the first trial, stale files, manifest hashes, readers."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from smcilc.cosim.campaign import check_memory
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.result_set import ResultSet, write_npz
from smcilc.cosim.scenario import bundled_scenarios, folder_name, load_scenario
from smcilc.reports.results import ResultError, load_campaign

SCENARIO = str(bundled_scenarios()["gantry_nominal_p"])


def test_a_second_run_into_a_locked_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    with ResultSet(out):
        assert main(["run", SCENARIO, "--trials", "2", "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "in use by another smcilc command (pid " in err and str(out) in err
    assert main(["run", SCENARIO, "--trials", "2", "--out", str(out), "--quiet", "--in-process"]) == 0  # released
    assert not (out / ".smcilc.lock").exists()


def test_unwritable_output_is_refused_before_the_first_trial(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for out in (blocker, blocker / "sub"):
        assert main(["run", SCENARIO, "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert str(blocker) in err and "output folder" in err and err.count("\n") == 1
    assert blocker.read_text() == "not a folder"


def test_only_the_previous_sets_own_files_are_removed(tmp_path):
    out = tmp_path / "out"
    assert main(["run", SCENARIO, "--trials", "3", "--out", str(out), "--quiet", "--in-process"]) == 0
    (out / "extra.csv").write_text("written by someone else")
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"]["extra.csv"] = {"bytes": 0, "sha256": ""}  # listed, but not what the manifest records
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "notes.txt").write_text("mine")
    (out / ".metrics.csv.abc12345.partial").write_text("left by a killed run")
    (out / ".notes.txt.abc12345.partial").write_text("not a partial of the set")
    assert main(["run", SCENARIO, "--trials", "3", "--out", str(out), "--quiet", "--metrics-only", "--in-process"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".notes.txt.abc12345.partial", "extra.csv", "manifest.json",
                                                     "metrics.csv", "notes.txt"]  # the old signals.npz went
    assert list(json.loads((out / "manifest.json").read_text())["files"]) == ["metrics.csv"]


def test_readers_refuse_an_incomplete_or_changed_set(tmp_path):
    out = tmp_path / "out"
    assert main(["run", SCENARIO, "--trials", "3", "--out", str(out), "--quiet", "--in-process"]) == 0
    campaign = load_campaign(out)
    assert campaign.n_trials == 3 and campaign.manifest["status"] == "completed"
    text = (out / "metrics.csv").read_text()
    (out / "metrics.csv").write_text(text.replace("\n2,", "\n2,1", 1))
    with pytest.raises(ResultError, match=r"metrics\.csv: size or sha256 differs from manifest\.json"):
        load_campaign(out)
    (out / "metrics.csv").write_text(text)
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["files"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ResultError, match="not a complete result set"):
        load_campaign(out)


def test_signals_npz_bytes_depend_on_the_arrays_only(tmp_path):
    arrays = {"u": np.arange(6.0).reshape(2, 3), "t": np.linspace(0, 1, 3)}
    write_npz(tmp_path / "a.npz", arrays)
    write_npz(tmp_path / "b.npz", dict(reversed(list(arrays.items()))))
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert {i.date_time for i in zipfile.ZipFile(tmp_path / "a.npz").infolist()} == {(1980, 1, 1, 0, 0, 0)}
    with np.load(tmp_path / "a.npz") as z:
        assert np.array_equal(z["u"], arrays["u"])


@pytest.mark.parametrize(("name", "expected"), [("../../x", "x"), ("/etc/passwd", "etc_passwd"), ("..", "scenario"),
                                                ("a/../b", "a_.._b"), ("ok-name_1.2", "ok-name_1.2"),
                                                ("C:\\temp\\x", "C_temp_x"), ("", "scenario"), (".hidden", "hidden")])
def test_folder_names_from_scenarios_are_sanitised(name, expected):
    safe = folder_name(name)
    assert safe == expected and "/" not in safe and safe not in (".", "..") and not safe.startswith(".")


def test_a_scenario_named_outside_results_writes_inside(tmp_path, monkeypatch):
    path = tmp_path / "s.toml"
    path.write_text(open(SCENARIO).read().replace('name = "gantry_nominal_p"', 'name = "../../escaped"'))
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(path), "--trials", "2", "--quiet", "--in-process"]) == 0
    assert (tmp_path / "results" / "escaped" / "manifest.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results", "s.toml"]


def test_a_campaign_larger_than_memory_is_refused_naming_the_estimate(tmp_path, capsys):
    huge = load_scenario(SCENARIO).replace(horizon=2_000_000, trials=1_000_000)
    with pytest.raises(InputError, match=r"horizon 2000000 x trials 1000000: the campaign needs an estimated"):
        check_memory(huge, keep_signals=True)
    check_memory(load_scenario(SCENARIO), keep_signals=True)  # the bundled one fits
    out = tmp_path / "out"
    assert main(["run", SCENARIO, "--trials", "100000000", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "signals (7 x trials x horizon x 8 B)" in err and "--metrics-only" in err and not out.exists()


def test_a_file_system_that_cannot_lock_a_folder_falls_back_to_a_lock_file(tmp_path, monkeypatch):
    """As NFS does (flock on a read-only descriptor fails with EBADF): DIR/.smcilc.lock is locked instead, a
    second command is still refused, and the lock file goes with the command."""
    import errno
    import fcntl
    import os
    import stat

    from smcilc.cosim.result_set import OutputError

    flock = fcntl.flock

    def nfs_flock(fd, operation):
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError(errno.EBADF, os.strerror(errno.EBADF))
        return flock(fd, operation)

    monkeypatch.setattr(fcntl, "flock", nfs_flock)
    out = tmp_path / "out"
    with ResultSet(out):
        assert (out / ".smcilc.lock").is_file()
        with pytest.raises(OutputError, match="in use by another smcilc command"), ResultSet(out):
            pass
    assert not (out / ".smcilc.lock").exists()
