"""The regression engine at scale: files shipped by content, partial results when the cluster goes away.

The default suite uses in-process runs and a LocalCluster; the end-to-end runs on an external cluster (a real
`dask scheduler` and two `dask worker` processes in separate folders with separate caches) are nightly.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
import sys
import threading
import time

import dask
import pytest
from distributed import Client, LocalCluster
from hostile import scenario_text
from junitparser import Error, JUnitXml
from regress_fixtures import build_test_plants, installed_copy, write_scenario, write_suite

from smcilc.cosim.cli import main
from smcilc.cosim.regress.case import run_case
from smcilc.cosim.regress.engine import ExternalCluster
from smcilc.cosim.regress.shipping import ShippingError, case_bundles, receive
from smcilc.cosim.regress.skew import expectation, skew
from smcilc.cosim.regress.suite import load_suite
from smcilc.cosim.version import code_version

REFERENCE = "sample,y_d\n" + "".join(f"{k},{0.1 * (k % 7)!r}\n" for k in range(25))


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    return build_test_plants(tmp_path_factory.mktemp("plants"))


def shipping_suite(folder, plant):
    """A user FMU with a CSV reference, and a bundled plant (shipped as its spec)."""
    suite = write_suite(folder, """
        [[case]]
        scenario = "user.toml"
        [[case]]
        scenario = "injection_nominal_p"
        set = { trials = 3, horizon = 20 }
    """, plant)
    write_scenario(folder / "user.toml", "plant.fmu", trials=4)
    (folder / "ref.csv").write_text(REFERENCE)
    text = (folder / "user.toml").read_text().replace('kind = "expression"\nexpression = "sin(0.25 * t)"',
                                                      'kind = "csv"\ncsv = "ref.csv"\ncolumn = "y_d"')
    (folder / "user.toml").write_text(text)
    return suite


def _shipped(case):
    return [(b, {name: open(source, "rb").read() for name, _, source in b.files}) for b in case_bundles(case.scenario)]


def test_a_shipped_case_runs_where_the_clients_files_are_not(tmp_path, plants, monkeypatch):
    """The worker side of shipping: the client's folder is gone, the case runs on the copies in the cache."""
    monkeypatch.setenv("SMCILC_FMU_DIR", str(tmp_path / "worker-fmus"))
    folder = tmp_path / "client"
    suite = load_suite(shipping_suite(folder, plants["a"]))
    local = [run_case(case) for case in suite.cases]
    shipped = [_shipped(case) for case in suite.cases]
    assert [b.role for b, _ in shipped[0]] == ["scenario", "fmu", "reference.csv"]
    assert [b.role for b, _ in shipped[1]] == ["scenario", "spec"]
    folder.rename(tmp_path / "moved")  # nothing of the client's is at its path any more
    remote = [run_case(case, s) for case, s in zip(suite.cases, shipped, strict=True)]
    for a, b in zip(local, remote, strict=True):
        assert b.ok and b.record == a.record and (b.rms == a.rms).all() and (b.u == a.u).all()
        assert (b.plant == a.plant).all() and b.sidecar["fmu"]["sha256"] == a.sidecar["fmu"]["sha256"]
    cache = tmp_path / "worker-fmus" / "shipped"
    fmu_bundle = next(b for b, _ in shipped[0] if b.role == "fmu")
    assert (cache / fmu_bundle.digest / "plant.fmu").read_bytes() == plants["a"].read_bytes()
    assert receive(fmu_bundle, {})[1] is True  # cached: nothing needs to be sent again


def test_shipped_bytes_are_verified_and_a_corrupted_cache_is_replaced(tmp_path, plants):
    folder = tmp_path / "client"
    suite = load_suite(shipping_suite(folder, plants["a"]))
    bundle = next(b for b in case_bundles(suite.cases[0].scenario) if b.role == "fmu")
    data = plants["a"].read_bytes()
    with pytest.raises(ShippingError, match="arrived with sha256 .*corrupted in transit"):
        receive(bundle, {"plant.fmu": data[:-1] + b"x"}, tmp_path / "cache")
    with pytest.raises(ShippingError, match="not in this worker's cache"):
        receive(bundle, {}, tmp_path / "cache")
    where, cached = receive(bundle, {"plant.fmu": data}, tmp_path / "cache")
    assert not cached and (where / "plant.fmu").read_bytes() == data
    (where / "plant.fmu").write_bytes(b"tampered")
    with pytest.raises(ShippingError):
        receive(bundle, {}, tmp_path / "cache")  # a cached copy that lost its sha256 is never used
    assert receive(bundle, {"plant.fmu": data}, tmp_path / "cache") == (where, False)
    assert (where / "plant.fmu").read_bytes() == data
    bad = [(b, {n: c + b"!" for n, c in contents.items()}) for b, contents in _shipped(suite.cases[0])]
    error = run_case(suite.cases[0], bad)
    assert not error.ok and error.record["error"]["kind"] == "shipping"


def _wait_for(condition, what: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def loss_suite(folder, faulty_fmu, plant):
    """A quick case and one that sleeps 4 s in trial 0 (its FMU), so the cluster can go away under it."""
    suite = write_suite(folder, '[[case]]\nscenario = "quick.toml"\n[[case]]\nscenario = "slow.toml"\n', plant)
    write_scenario(folder / "quick.toml", "plant.fmu", trials=3, horizon=10)
    (folder / "slow.toml").write_text(scenario_text(faulty_fmu, "slow", step=2, after=12, seconds=4.0))
    return suite


def warm_caches(suite, cache=None) -> None:
    """Put the suite's files into a worker cache, as a first run would have."""
    for case in load_suite(suite).cases:
        for bundle, contents in _shipped(case):
            receive(bundle, contents, cache)


def _states(client) -> dict[str, str]:
    return client.run_on_scheduler(lambda dask_scheduler: {str(k): ts.state for k, ts in dask_scheduler.tasks.items()})


def _quick_done_slow_running(client, seen: set) -> bool:
    """The client has the quick case's result (its task, once seen, is forgotten) and the slow one runs.

    Meant for workers whose caches hold the suite's files: a first contact adds a round without content.
    """
    states = _states(client)
    seen.update(k for k in states if k.startswith("quick-"))
    quick_done = bool(seen) and all(k not in states for k in seen)
    return quick_done and any(k.startswith("slow-") and s == "processing" for k, s in states.items())


def test_no_worker_left_keeps_the_finished_cases(tmp_path, plants, faulty_fmu, capsys):
    """All workers go mid-run: the quick case keeps its result, the other is an error; files written, exit 3."""
    suite = loss_suite(tmp_path / "suite", faulty_fmu, plants["a"])
    warm_caches(suite)  # the workers' cache is this process's FMU cache ($SMCILC_FMU_DIR)
    # workers closing under a task count as its failures: allow enough that it waits for a worker, not KilledWorker
    settings = {"distributed.scheduler.allowed-failures": 10, "distributed.worker.daemon": False}
    with dask.config.set(settings), LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                                  dashboard_address=None, silence_logs=logging.ERROR,
                                                  scheduler_kwargs={"dashboard_address": ":0"}) as cluster:
        status = {}
        out = tmp_path / "out"
        run = threading.Thread(target=lambda: status.update(code=main(
            ["regress", str(suite), "--out", str(out), "--quiet", "--scheduler", cluster.scheduler_address,
             "--cluster-wait", "2"])))
        run.start()
        with Client(cluster.scheduler_address) as watcher:
            seen: set = set()
            _wait_for(lambda: _quick_done_slow_running(watcher, seen), "the quick case to finish")
            cluster.scale(0)
        run.join(timeout=120)
    assert status["code"] == 3
    captured = capsys.readouterr()
    assert "Traceback" not in captured.out + captured.err
    record = json.loads((out / "regress.json").read_text())
    cases = {c["name"]: c for c in record["cases"]}
    assert cases["quick"]["verdict"] == "new" and (out / "cases" / "quick" / "rms.csv").is_file()
    assert cases["slow"]["verdict"] == "error" and cases["slow"]["error"]["kind"] == "cluster"
    assert cases["slow"]["error"]["message"].startswith("no Dask worker left at ")
    assert "cluster: no Dask worker left at" in captured.out
    assert (out / "index.html").is_file() and json.loads((out / "timing.json").read_text())["cluster_events"]
    error = next(r for c in next(iter(JUnitXml.fromfile(str(out / "junit.xml")))) if c.name == "slow"
                 for r in c.result if isinstance(r, Error))
    assert error.type == "cluster"


@pytest.fixture
def external_cluster(tmp_path):
    cluster = ExternalCluster(tmp_path / "cluster")
    yield cluster
    cluster.stop()


@pytest.mark.nightly  # starting a scheduler and two workers takes 5-15 s on a loaded 2-core machine
def test_external_cluster_needs_no_shared_path_and_survives_losing_its_scheduler(tmp_path, plants, faulty_fmu,
                                                                                 external_cluster):
    suite = shipping_suite(tmp_path / "suite", plants["a"])
    cmd = [sys.executable, "-m", "smcilc", "regress", str(suite), "--quiet"]
    serial = subprocess.run([*cmd, "--out", str(tmp_path / "serial")], capture_output=True, text=True)
    remote = subprocess.run([*cmd, "--out", str(tmp_path / "remote"), "--scheduler", external_cluster.address],
                            capture_output=True, text=True)
    assert serial.returncode == remote.returncode == 0, remote.stderr
    assert (tmp_path / "serial" / "regress.json").read_bytes() == (tmp_path / "remote" / "regress.json").read_bytes()
    caches = [d / "fmus" / "shipped" for d in external_cluster.worker_dirs]
    assert any(c.is_dir() and any(c.glob("*/plant.fmu")) for c in caches)  # the FMU came by content
    assert any(c.is_dir() and any(c.glob("*/injection_molding.toml")) for c in caches)  # the spec as well
    sweep = [sys.executable, "-m", "smcilc", "sweep", str(tmp_path / "suite" / "user.toml"), "--quiet",
             "--set", "law.alpha=0.4,0.6"]
    swept = [subprocess.run([*sweep, "--out", str(tmp_path / name), *extra], capture_output=True, text=True)
             for name, extra in (("sweep_serial", ()), ("sweep_remote", ("--scheduler", external_cluster.address)))]
    assert [p.returncode for p in swept] == [0, 0], swept[1].stderr
    csvs = [(tmp_path / name / "sweep.csv").read_bytes() for name in ("sweep_serial", "sweep_remote")]
    assert csvs[0] == csvs[1]  # a sweep ships its files too

    loss = loss_suite(tmp_path / "loss", faulty_fmu, plants["a"])
    for folder in external_cluster.worker_dirs:
        warm_caches(loss, folder / "fmus" / "shipped")
    out = tmp_path / "lost"
    proc = subprocess.Popen([sys.executable, "-m", "smcilc", "regress", str(loss), "--quiet", "--out", str(out),
                             "--scheduler", external_cluster.address, "--cluster-wait", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with Client(external_cluster.address, timeout="10s") as watcher:
            seen: set = set()
            _wait_for(lambda: _quick_done_slow_running(watcher, seen), "the quick case to finish")
            external_cluster.kill_scheduler()
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3 and "Traceback" not in stdout + stderr, stderr
    assert len(stderr.strip().splitlines()) <= 1
    assert "scheduler" in stdout and "lost at" in stdout and "3 reconnect attempts over 3 s failed" in stdout
    cases = {c["name"]: c for c in json.loads((out / "regress.json").read_text())["cases"]}
    assert cases["quick"]["verdict"] == "new"
    assert cases["slow"]["error"]["kind"] == "cluster" and cases["slow"]["error"]["message"].startswith(
        "scheduler lost at ")
    assert (out / "index.html").is_file() and list(JUnitXml.fromfile(str(out / "junit.xml")))


def test_version_skew_names_what_differs(tmp_path, plants):
    """A real case's record of what ran matches the client; each kind of difference fed to the check is named."""
    suite = load_suite(shipping_suite(tmp_path / "suite", plants["a"]))
    user, bundled = suite.cases
    data = run_case(bundled)
    expected = expectation(bundled.scenario, bundled.identity.digest)
    assert data.sidecar["versions"]["smcilc"] == code_version() and skew(expected, data.sidecar) == []
    assert data.sidecar["ran"]["identity"] == bundled.identity.digest
    assert expected["fmu_file"] == data.sidecar["fmu"]["file"]  # the client knows the name its spec builds
    older = {"version": "0.0.9", "commit": "0123abcd"}
    old = {**data.sidecar, "versions": {**data.sidecar["versions"], "smcilc": older}}
    [message] = skew(expected, old)
    assert message.startswith("the worker ran smcilc 0.0.9 (commit 0123abcd), this client runs smcilc ")
    abbreviated = {**code_version(), "commit": (code_version()["commit"] or "")[:9] or None}
    assert skew(expected, {**data.sidecar, "versions": {**data.sidecar["versions"], "smcilc": abbreviated}}) == []
    other_plant = {**data.sidecar, "fmu": {**data.sidecar["fmu"], "file": "injection_molding-fmi2-000000000000.fmu"}}
    assert "bundled plant: the worker ran injection_molding-fmi2-000000000000.fmu" in skew(expected, other_plant)[0]
    other_scenario = {**data.sidecar, "ran": {"identity": "f" * 64}}
    assert "campaign identity ffffffffffffffff on the worker" in skew(expected, other_scenario)[0]
    user_expected = expectation(user.scenario, user.identity.digest)
    assert user_expected["fmu_sha256"] == hashlib.sha256(plants["a"].read_bytes()).hexdigest()
    changed_fmu = {**data.sidecar, "ran": {"identity": user.identity.digest},
                   "fmu": {"file": "plant.fmu", "sha256": "0" * 64}}
    assert skew(user_expected, changed_fmu) == ["FMU plant.fmu: the worker ran sha256 0000000000000000, this "
                                                f"client's is {user_expected['fmu_sha256'][:16]}"]


@pytest.mark.nightly  # a second external cluster, on another installation of the code
def test_workers_on_other_code_make_every_case_a_skew_error(tmp_path, plants):
    """Workers import a copy of the package installed at another commit: no case passes silently."""
    site = installed_copy(tmp_path / "site")
    probe = subprocess.run([sys.executable, "-c", "from smcilc.cosim.version import code_version as v; print(v())"],
                           capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(site)})
    assert probe.returncode == 0 and str(code_version()["commit"]) not in probe.stdout
    suite = shipping_suite(tmp_path / "suite", plants["a"])
    with ExternalCluster(tmp_path / "cluster", env={"PYTHONPATH": str(site)}) as cluster:
        done = subprocess.run([sys.executable, "-m", "smcilc", "regress", str(suite), "--quiet", "--out",
                               str(tmp_path / "out"), "--scheduler", cluster.address], capture_output=True, text=True)
    assert done.returncode == 3, done.stderr
    cases = json.loads((tmp_path / "out" / "regress.json").read_text())["cases"]
    assert all(c["verdict"] == "error" and c["error"]["kind"] == "skew" for c in cases)
    assert all(c["error"]["message"].startswith("version skew: the worker ran smcilc ") for c in cases)


def test_an_unreachable_scheduler_is_a_cluster_failure(tmp_path, capsys):
    suite = write_suite(tmp_path / "suite", '[[case]]\nscenario = "injection_nominal_p"\n')
    assert main(["regress", str(suite), "--out", str(tmp_path / "out"), "--quiet", "--scheduler",
                 "tcp://127.0.0.1:1", "--cluster-wait", "1"]) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith("smcilc: cluster failed: --scheduler tcp://127.0.0.1:1: cannot reach the scheduler")
    assert len(err.splitlines()) == 1
