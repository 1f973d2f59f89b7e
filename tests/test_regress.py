"""Regression suites end to end: real FMUs compiled here, real baselines on disk, a real Dask LocalCluster."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import dask
import pytest
from distributed import LocalCluster
from regress_fixtures import P, build_test_plants, installed_copy, write_scenario, write_suite

from smcilc.cosim.cli import main
from smcilc.cosim.version import code_version

SUITE = """
    name = "demo"
    [tolerances]
    rms_rtol = 0.02

    [[case]]
    scenario = "smc.toml"
    name = "plant_smc"
    verify = true

    [[case]]
    scenario = "p.toml"
    name = "plant_p"
    converge_to = 0.05

    [[case]]
    scenario = "injection_nominal_smc"
    name = "bundled_injection"
    set = { trials = 8, horizon = 40 }
"""


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    return build_test_plants(tmp_path_factory.mktemp("plants"))


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster for the module (worker processes, one thread each), like --workers 2."""
    settings = {"distributed.scheduler.allowed-failures": 1, "distributed.worker.daemon": False}
    with dask.config.set(settings), LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                                  dashboard_address=None, silence_logs=logging.ERROR,
                                                  scheduler_kwargs={"dashboard_address": ":0"}) as c:
        yield c


def demo_suite(folder, plant):
    suite = write_suite(folder, SUITE, plant)
    write_scenario(folder / "smc.toml", "plant.fmu")
    write_scenario(folder / "p.toml", "plant.fmu", law=P)
    return suite


def regress(suite, out, *extra):
    return main(["regress", str(suite), "--out", str(out), "--quiet", *extra])


def regress_here(suite, out, *extra):
    """``regress`` with every campaign in this process: for tests of suites, baselines and comparisons, not of
    the engine or of isolation."""
    return regress(suite, out, "--in-process", *extra)


def verdicts(out):
    record = json.loads((out / "regress.json").read_text())
    return {c["name"]: c["verdict"] for c in record["cases"]}, record


def test_suite_passes_unchanged_and_fails_when_the_plant_changes(tmp_path, plants, capsys):
    suite = demo_suite(tmp_path / "suite", plants["a"])
    out = tmp_path / "out"
    assert regress_here(suite, out) == 0  # no baseline yet: new cases do not fail
    assert verdicts(out)[0] == dict.fromkeys(("plant_smc", "plant_p", "bundled_injection"), "new")
    assert regress_here(suite, out, "--update-baseline") == 0
    baseline = tmp_path / "suite" / "baselines" / "demo"
    assert sorted(p.name for p in (baseline / "plant_smc").iterdir()) == ["input.csv", "plant.csv", "record.json",
                                                                          "rms.csv", "sidecar.json"]
    assert regress_here(suite, out) == 0
    assert set(verdicts(out)[0].values()) == {"pass"}

    shutil.copyfile(plants["b"], tmp_path / "suite" / "plant.fmu")  # same variables, a11 0.60 -> 0.63
    capsys.readouterr()
    assert regress_here(suite, out) == 1
    found, record = verdicts(out)
    assert found == {"plant_smc": "fail", "plant_p": "fail", "bundled_injection": "pass"}
    smc = next(c for c in record["cases"] if c["name"] == "plant_smc")
    failed = {c["name"] for c in smc["comparisons"] if not c["passed"]}
    assert {"rms tube", "gains", "plant response"} <= failed and not smc["improved"]
    plant = next(c for c in smc["comparisons"] if c["name"] == "plant response")
    assert plant["detail"].startswith("plant response changed by ") and "(allowed 1e-06)" in plant["detail"]
    assert smc["fmu"]["sha256"] != smc["baseline_fmu_sha256"]
    assert "plant response changed by" in capsys.readouterr().out

    junit = ET.parse(out / "junit.xml").getroot()
    suite_el = junit.find("testsuite")
    assert suite_el.get("tests") == "3" and suite_el.get("failures") == "2" and suite_el.get("errors") == "0"
    cases = {c.get("name"): c for c in suite_el.iter("testcase")}
    assert cases["plant_smc"].find("failure").get("type") == "regression"
    assert "rms tube" in cases["plant_smc"].find("failure").get("message")
    assert cases["bundled_injection"].find("failure") is None and cases["bundled_injection"].find("error") is None
    props = {p.get("name"): p.get("value") for p in cases["plant_smc"].find("properties")}
    assert props["fmu_sha256"] == smc["fmu"]["sha256"] and props["numpy_version"] and props["fmpy_version"]
    code = code_version()  # the code that ran, in the JUnit properties and the case's sidecar
    assert (props["smcilc_version"], props["smcilc_commit"]) == (code["version"], code["commit"])
    assert json.loads((out / "cases" / "plant_smc" / "sidecar.json").read_text())["versions"]["smcilc"] == code

    page = (out / "index.html").read_text()
    assert all(name in page for name in found) and page.count('<figure id="plot-') == 2

    # --update-baseline rewrites only the cases run; a rerun then passes
    untouched = {p.name: p.read_bytes() for p in (baseline / "plant_p").iterdir()}
    assert regress_here(suite, out, "--update-baseline", "--cases", "plant_s*") == 0
    assert {p.name: p.read_bytes() for p in (baseline / "plant_p").iterdir()} == untouched
    assert regress_here(suite, out, "--cases", "plant_smc,bundled_*") == 0
    assert regress_here(suite, out) == 1 and verdicts(out)[0]["plant_p"] == "fail"
    history = (out / "history.jsonl").read_text().splitlines()
    assert len(history) == 7 and json.loads(history[-1])["counts"] == {"pass": 2, "fail": 1}

    # --update-baseline rewrites the cases that did not pass, and only those; =all rewrites every case
    passing = {p.name: p.read_bytes() for p in (baseline / "bundled_injection").iterdir()}
    capsys.readouterr()
    assert regress_here(suite, out, "--update-baseline") == 0
    assert "baseline: 1 of 3 case(s) rewritten (cases whose verdict was not pass)" in capsys.readouterr().out
    assert verdicts(out)[1]["baseline_rewritten"] == ["plant_p"]
    assert {p.name: p.read_bytes() for p in (baseline / "bundled_injection").iterdir()} == passing


def test_update_refuses_a_baseline_inside_an_installed_package(tmp_path, capsys):
    """A copy of the package outside a checkout (as a wheel installs it): its bundled baseline is not written."""
    import sysconfig

    from smcilc.cosim.regress.run import installed_package
    from smcilc.cosim.version import PACKAGE_ROOT

    site = installed_copy(tmp_path / "site")
    tiny = '[[case]]\nscenario = "injection_nominal_p"\nset = { trials = 2, horizon = 10 }\n'
    suites = site / "smcilc" / "cosim" / "suites"
    (suites / "tiny.toml").write_text(tiny)
    refused = subprocess.run([sys.executable, "-m", "smcilc", "regress", "tiny", "--quiet", "--out",
                              str(tmp_path / "out"), "--update-baseline=all"], capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": str(site)}, cwd=tmp_path)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr
    assert "inside the installed package" in refused.stderr and "--baseline DIR" in refused.stderr
    assert not (tmp_path / "out").exists() and not (suites / "baselines" / "tiny").exists()
    assert installed_package(PACKAGE_ROOT / "cosim" / "suites" / "baselines") is None  # this checkout: allowed
    purelib = Path(sysconfig.get_paths()["purelib"])
    assert installed_package(purelib / "smcilc" / "cosim") == purelib.resolve()
    # with --baseline DIR the update is written there; =all rewrites every case and lists it
    suite = write_suite(tmp_path / "mine", tiny)
    assert main(["regress", str(suite), "--quiet", "--out", str(tmp_path / "out"), "--update-baseline=all",
                 "--baseline", str(tmp_path / "elsewhere")]) == 0
    assert "1 of 1 case(s) rewritten (every case that ran)" in capsys.readouterr().out
    assert (tmp_path / "elsewhere" / "injection_nominal_p" / "plant.csv").is_file()


def identical_records(tmp_path, plants, outs, recycled):
    """The demo suite's baseline from plant a, then a run on plant b per engine (``outs``: name -> options):
    every engine writes the same regress.json and case files (some verdicts fail: more to compare); the
    ``cluster`` run's cases ran on its workers, ``recycled`` of which were restarted."""
    suite = demo_suite(tmp_path / "suite", plants["a"])
    assert regress_here(suite, tmp_path / "base", "--update-baseline") == 0
    shutil.copyfile(plants["b"], tmp_path / "suite" / "plant.fmu")
    for name, extra in outs.items():
        assert regress(suite, tmp_path / name, *extra) == 1
    texts = {name: (tmp_path / name / "regress.json").read_bytes() for name in outs}
    assert len(set(texts.values())) == 1, list(texts)
    for case in ("plant_smc", "plant_p", "bundled_injection"):
        files = {name: (tmp_path / name / "cases" / case / "rms.csv").read_bytes() for name in outs}
        assert len(set(files.values())) == 1
    timing = json.loads((tmp_path / "cluster" / "timing.json").read_text())
    assert timing["workers_recycled"] == recycled
    assert all(c["worker"].startswith("tcp://") for c in timing["cases"].values())


def test_serial_and_a_cluster_write_identical_records(tmp_path, plants, cluster):
    identical_records(tmp_path, plants, {"serial": (), "cluster": ("--scheduler", cluster.scheduler_address)}, 0)


# A LocalCluster of its own and three worker restarts (seconds each, minutes on a loaded machine): the cheaper test
# above keeps serial = cluster in the default suite.
@pytest.mark.nightly
def test_serial_one_worker_and_a_recycled_cluster_write_identical_records(tmp_path, plants, cluster):
    identical_records(tmp_path, plants, {"serial": (), "workers1": ("--workers", "1"),
                                         "cluster": ("--scheduler", cluster.scheduler_address, "--recycle-after", "1")},
                      3)


def crash_suite(folder, plants):
    suite = write_suite(folder, """
        [[case]]
        scenario = "good.toml"
        [[case]]
        scenario = "crash.toml"
        [[case]]
        scenario = "injection_nominal_p"
        set = { trials = 5, horizon = 30 }
    """, plants["a"])
    write_scenario(folder / "good.toml", "plant.fmu")
    shutil.copyfile(plants["crash"], folder / "crash.fmu")
    write_scenario(folder / "crash.toml", "crash.fmu", horizon=10)
    return suite


def test_a_crashing_fmu_is_an_error_while_the_other_cases_pass(tmp_path, plants, cluster):
    """The FMU's own worker process dies (SIGSEGV) inside a Dask worker: a plant error naming the signal."""
    folder = tmp_path / "suite"
    suite = crash_suite(folder, plants)
    assert regress(suite, tmp_path / "out", "--scheduler", cluster.scheduler_address, "--update-baseline") == 3
    found, record = verdicts(tmp_path / "out")
    assert found == {"good": "pass", "crash": "error", "injection_nominal_p": "pass"}
    crash = next(c for c in record["cases"] if c["name"] == "crash")
    assert crash["error"]["kind"] == "plant" and "SIGSEGV" in crash["error"]["message"]
    assert crash["baseline_updated"] is False and not (folder / "baselines" / "suite" / "crash").exists()
    junit = ET.parse(tmp_path / "out" / "junit.xml").getroot().find("testsuite")
    assert junit.get("errors") == "1" and junit.get("failures") == "0"
    error = next(c for c in junit.iter("testcase") if c.get("name") == "crash").find("error")
    assert error.get("type") == "plant" and "SIGSEGV" in error.get("message")


def test_a_dask_worker_that_dies_makes_its_case_an_error_after_the_retries(tmp_path, plants, cluster):
    """--in-process: the segfault kills the Dask worker itself; retried once, then the case is lost."""
    suite = crash_suite(tmp_path / "suite", plants)
    assert regress(suite, tmp_path / "out", "--scheduler", cluster.scheduler_address, "--in-process") == 3
    found, record = verdicts(tmp_path / "out")
    assert found == {"good": "new", "crash": "error", "injection_nominal_p": "new"}
    crash = next(c for c in record["cases"] if c["name"] == "crash")
    assert crash["error"]["kind"] == "worker_lost" and "died on every attempt" in crash["error"]["message"]


def test_stale_baseline_is_reported_not_compared(tmp_path, plants):
    suite = demo_suite(tmp_path / "suite", plants["a"])
    assert regress_here(suite, tmp_path / "out", "--update-baseline") == 0
    (tmp_path / "suite" / "smc.toml").write_text((tmp_path / "suite" / "smc.toml").read_text()
                                                 .replace("trials = 12", "trials = 13"))
    assert regress_here(suite, tmp_path / "out") == 1  # a stale baseline needs review, like a failure
    found, record = verdicts(tmp_path / "out")
    assert found == {"plant_smc": "stale", "plant_p": "pass", "bundled_injection": "pass"}
    smc = next(c for c in record["cases"] if c["name"] == "plant_smc")
    assert smc["scenario"]["hash"] != smc["scenario"]["baseline_hash"]
    assert [c["name"] for c in smc["comparisons"]] == ["scenario"]  # results not compared
    assert "trials: 12 -> 13" in smc["comparisons"][0]["detail"]
    assert ET.parse(tmp_path / "out" / "junit.xml").find(".//testcase[@name='plant_smc']/failure").get(
        "type") == "stale-baseline"


def test_missing_case_and_bad_baseline(tmp_path, plants, capsys):
    suite = demo_suite(tmp_path / "suite", plants["a"])
    assert regress_here(suite, tmp_path / "out", "--update-baseline") == 0
    baseline = tmp_path / "suite" / "baselines" / "demo"
    shutil.copytree(baseline / "plant_p", baseline / "old_case")
    (baseline / "old_case" / "record.json").write_text(
        (baseline / "old_case" / "record.json").read_text().replace('"plant_p"', '"old_case"'))
    assert regress_here(suite, tmp_path / "out") == 0
    assert verdicts(tmp_path / "out")[1]["missing"] == ["old_case"]
    (baseline / "plant_p" / "rms.csv").write_text("iteration,rms\n0,abc\n")
    capsys.readouterr()
    assert regress_here(suite, tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert "plant_p" in err and "rms.csv" in err and "line 2" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(("body", "needle"), [
    ('[[case]]\nscenario = "nope_scenario"\n', "is not a bundled scenario"),
    ('[[case]]\nscenario = "missing.toml"\n', "file not found"),
    ('[[case]]\nscenario = "injection_nominal_p"\nspeed = 1\n', "key 'speed': unknown key"),
    ('[[case]]\nscenario = "injection_nominal_p"\n[[case]]\nscenario = "injection_nominal_p"\n', "already used"),
    ('[[case]]\nscenario = "injection_nominal_p"\ncertificate = "pass"\n', "verify = false"),
    ('[[case]]\nscenario = "injection_nominal_p"\nverify = true\ncertificate = "fail"\n', "key 'reason': missing"),
    ('[[case]]\nscenario = "injection_nominal_p"\nverify = true\nreason = "x"\n', "beside certificate"),
    ('[[case]]\nscenario = "injection_nominal_p"\ntolerances = { rms_rtol = -1 }\n', "rms_rtol"),
    ('[[case]]\nscenario = "injection_nominal_p"\ntolerances = { rms_tol = 1 }\n', "unknown tolerance"),
    ('[[case]]\nscenario = "injection_nominal_p"\nset = { "law.gama" = 1 }\n', "unknown key 'gama'"),
    ('[[case]]\nscenario = "injection_nominal_p"\nset = { trials = 0 }\n', "trials"),
    ('[[case]]\nscenario = "injection_nominal_p"\nconverge_to = 2\n', "below 1"),
    ('[[case]]\nscenario = "injection_nominal_p"\nname = "../x"\n', "folder name"),
    ("name = 'x'\n", "no [[case]] tables"),
    ("[[case]\n", "not valid TOML"),
])
def test_bad_suite_is_one_line_and_exit_2(tmp_path, capsys, body, needle):
    suite = write_suite(tmp_path, body)
    assert regress(suite, tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and str(suite) in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_cases_pattern_that_matches_nothing_is_bad_input(tmp_path, plants, capsys):
    suite = demo_suite(tmp_path / "suite", plants["a"])
    assert regress(suite, tmp_path / "out", "--cases", "nothing*") == 2
    assert "plant_smc" in capsys.readouterr().err


def test_workers_and_scheduler_exclude_each_other(tmp_path, capsys):
    assert main(["regress", "nightly", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "not allowed with" in capsys.readouterr().err


def test_bundled_suites_load():
    from smcilc.cosim.regress.suite import bundled_suites, load_suite

    suites = {name: load_suite(path) for name, path in bundled_suites().items()}
    assert {"nightly", "paper"} <= set(suites)
    from smcilc.cosim.scenario import bundled_scenarios

    nightly = suites["nightly"]
    pairs = {(c.source, c.scenario.plant.fmi) for c in nightly.cases}
    assert pairs == {(name, v) for name in bundled_scenarios() for v in (2, 3)}
    # every SISO case verified, each with the verdict it must give; a case expected to fail says why (a plant with
    # several channels has no certificate yet)
    assert all(c.verify == (not c.scenario.plant.mimo) for c in nightly.cases)
    assert all(c.expectations.certificate in ("pass", "fail") for c in nightly.cases if c.verify)
    assert all(c.expectations.reason for c in nightly.cases if c.expectations.certificate == "fail")


@pytest.mark.nightly  # four fresh smcilc processes and two clusters: long for the default suite
def test_engine_benchmark_runs_and_reports_every_number(tmp_path, plants):
    from smcilc.cosim.regress.bench import report, run_bench

    suite = write_suite(tmp_path / "suite", '[[case]]\nscenario = "injection_nominal_p"\nset = { trials = 2 }\n')
    result = run_bench(str(suite), workers=1, rounds=1, tiny=2, warm=False)
    assert result["cases"] == 1 and len(result["serial_s"]) == len(result["parallel_s"]) == 1
    expected = result["serial_single_blas_median_s"] / result["parallel_median_s"]
    assert result["efficiency"] == pytest.approx(expected, rel=1e-12)
    assert result["side_by_side_slowdown_median"] > 0
    text = report(result)
    assert "parallel efficiency" in text and "side-by-side slowdown" in text
    assert text.splitlines()[-1].startswith("parallel efficiency on 1 workers")
