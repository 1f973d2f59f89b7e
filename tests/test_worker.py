"""The worker process that hosts an FMU: same numbers as in-process, limits, crashes, Ctrl-C, daemonic parents."""

from __future__ import annotations

import dataclasses
import mmap
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from hostile import scenario_text

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.fmi.archive import FmuError, FmuInputError
from smcilc.cosim.fmi.worker import WorkerPlant, open_plant, private_resident
from smcilc.cosim.scenario import bundled_scenarios, load_scenario

SCENARIOS = bundled_scenarios()


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid``."""
    return [child.pid for child in psutil.Process(pid).children()]


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_worker_trials_are_bit_identical_to_in_process():
    scenario = load_scenario(SCENARIOS["injection_disturbed_smc"])
    rng = np.random.default_rng(3)
    with WorkerPlant(scenario, capacity=8) as remote, open_plant(scenario) as local:
        assert remote.start_time == local.start_time and remote.step_size == local.step_size
        assert remote.info() == local.info() and remote.restart_method == "snapshot"  # forwarded attribute
        for n in (5, 200, 2000):  # 200 and 2000 grow the shared arrays past capacity 8
            u, tau = rng.standard_normal((2, n))
            assert np.array_equal(remote.trial(u, tau, 1), local.trial(u, tau, 1))
        assert np.array_equal(remote.trial(np.ones(7)), local.trial(np.ones(7)))  # tau omitted
        assert remote.pid in _children(os.getpid())
        pid = remote.pid
    assert not _alive(pid)


def test_a_job_runs_the_handler_its_caller_names_without_the_campaign(monkeypatch):
    """The worker imports a job's handler by its path: here one of the tests, so no campaign module loads."""
    from worker_jobs import trials_into_region

    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    scenario = load_scenario(SCENARIOS["gantry_nominal_smc"])
    inputs = np.random.default_rng(5).standard_normal((3, 11))
    region, updates = [], []
    with WorkerPlant(scenario, capacity=4) as remote, open_plant(scenario) as local:
        value = remote.run_job(trials_into_region, {"inputs": inputs}, samples=11, region_bytes=inputs.nbytes,
                               setup=lambda r: (r.fill(255), region.append(r)), on_update=updates.append)
        outputs = region[0].view(np.float64).reshape(3, 11).copy()
        expected = np.array([local.trial(u, None, k) for k, u in enumerate(inputs)])
        orphan = _nested_handler()
        orphan.__module__, orphan.__qualname__ = "smcilc_no_such_module", "handler"
        for handler in (lambda *args: None, _nested_handler(), remote.trial, orphan):  # not importable by a path
            with pytest.raises(ValueError, match="module-level function"):
                remote.run_job(handler, {}, samples=1, region_bytes=0, setup=print, on_update=print)
        assert np.array_equal(remote.trial(inputs[0]), expected[0])  # a refused job sent nothing
    assert value == {"trials": 3, "campaign_modules_loaded": []}
    assert updates == [{"trial": 0}, {"trial": 1}, {"trial": 2}]
    assert np.array_equal(outputs, expected)


def _nested_handler():
    def handler(plant, job, region, progress, send):
        return None

    return handler


def test_campaign_isolated_equals_in_process():
    s = load_scenario(SCENARIOS["gantry_disturbed_smc"]).replace(trials=6)
    a, b = run_campaign(s), run_campaign(s, in_process=True)
    for key in ("u", "y", "theta", "theta_hat"):
        assert np.array_equal(a.signals[key], b.signals[key], equal_nan=True)
    for key in ("rms", "delta_v"):
        assert np.array_equal(a.metrics[key], b.metrics[key], equal_nan=True)


def test_isolated_bits_do_not_depend_on_blas_threads(tmp_path):
    """A dense H and a Cholesky factor: BLAS's thread count changes the last bits, so the worker fixes it to 1."""
    outs = {}
    for name, threads, extra in (("two", "2", []), ("one", "1", []), ("local", "1", ["--in-process"])):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        subprocess.run([sys.executable, "-m", "smcilc", "run", "stage_norm_optimal", "--trials", "6", "--quiet",
                        "--out", str(tmp_path / name), *extra], env=env, check=True, capture_output=True)
        outs[name] = [(tmp_path / name / f).read_bytes() for f in ("metrics.csv", "signals.npz")]
    assert outs["two"] == outs["one"] == outs["local"]


def test_worker_errors_keep_their_family(tmp_path, faulty_fmu):
    s = load_scenario(SCENARIOS["gantry_nominal_p"])
    with pytest.raises(FmuInputError, match="no variable 'speed'"):
        WorkerPlant(s.replace(plant=dataclasses.replace(s.plant, output="speed")))
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(faulty_fmu, "error", step=1, after=3))  # the restart check runs 2 probe trials
    with WorkerPlant(load_scenario(path)) as plant:
        assert np.array_equal(plant.trial(np.ones(3)), [1.0, 1.5, 1.75])  # step 1 reached 3 times: no fault yet
        with pytest.raises(FmuError, match="trial 5, sample t=1: doStep returned Error") as err:
            plant.trial(np.zeros(3), k=5)
        assert (err.value.trial, err.value.sample, err.value.cause) == (5, 1, "status")
        assert plant.info().model_name == "faulty" and _alive(plant.pid)  # the worker survives an error status
        with pytest.raises(FmuError, match="trial 6, sample t=1"):  # and the FMU keeps failing there
            plant.trial(np.zeros(3), k=6)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="shared pages are told apart on Linux only")
def test_the_memory_limit_counts_private_pages_not_shared_ones():
    """What --memory-limit measures: 64 MB of private pages count, 64 MB of shared memory (the trial arrays
    and a job's results live there, owned by the master) do not."""
    me, size = psutil.Process(), 64 << 20
    before = private_resident(me)
    shared_fd = os.memfd_create("test-shared", 0)
    try:
        os.ftruncate(shared_fd, size)
        with mmap.mmap(shared_fd, size) as shared:
            np.frombuffer(shared, dtype=np.uint8)[::mmap.PAGESIZE] = 1  # every page resident
            with_shared = private_resident(me)
            private = np.ones(size // 8)  # 64 MB of anonymous pages, touched
            with_private = private_resident(me)
            del private
    finally:
        os.close(shared_fd)
    assert abs(with_shared - before) < 16 << 20
    assert with_private - with_shared > 48 << 20


@pytest.mark.parametrize(("fault", "extra", "pattern", "cause"), [
    ("segfault", "", r"killed by SIGSEGV \(Segmentation fault\) during trial 2, sample t=3 of 6", "signal"),
    ("exit0", "", r"ended the worker process with exit status 0 during trial 2, sample t=3 of 6", "exit"),
    ("hang", "trial_timeout = 2", r"trial timeout of 2 s during trial 2, sample t=3 of 6", "timeout"),
    ("leak", "memory_limit = 200", r"past the limit of 200 MB, during trial 2", "memory"),
])
def test_worker_failure_names_cause_trial_and_sample(tmp_path, faulty_fmu, fault, extra, pattern, cause):
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(faulty_fmu, fault, step=3, after=4, extra_plant=extra))  # 2 probes, trials 0, 1
    with WorkerPlant(load_scenario(path)) as plant:
        for k in (0, 1):
            plant.trial(np.zeros(6), k=k)
        start = time.monotonic()
        with pytest.raises(FmuError, match=pattern) as err:
            plant.trial(np.zeros(6), k=2)
        assert err.value.cause == cause and err.value.trial == 2
        if fault == "hang":
            assert time.monotonic() - start < 2 + 1.0
        pid, tmp = plant.pid, plant._tmp
        with pytest.raises(FmuError, match="no longer running"):
            plant.trial(np.zeros(6), k=3)
    assert not _alive(pid) and not Path(tmp).exists()


def _start_hanging_run(tmp_path, faulty_fmu, **kwargs) -> tuple[subprocess.Popen, int]:
    """``smcilc run`` on an FMU that hangs (sleeping) in its first doStep; returns it once the worker sleeps."""
    path = tmp_path / "hang.toml"
    path.write_text(scenario_text(faulty_fmu, "hang", step=1, after=0, extra_plant="trial_timeout = 600"))
    proc = subprocess.Popen([sys.executable, "-m", "smcilc", "run", str(path), "--out", str(tmp_path / "out"),
                             "--quiet"], cwd=tmp_path, **kwargs)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        workers = _children(proc.pid)
        if workers and _sleeping(workers[0]):
            return proc, workers[0]
        time.sleep(0.02)
    proc.kill()
    raise AssertionError("the worker never reached the hang")


def _sleeping(pid: int) -> bool:
    """In the kernel's sleep (the FMU's hang), not merely waiting: Linux's ``wchan``, which psutil does not read."""
    try:
        return Path(f"/proc/{pid}/wchan").read_text() in ("hrtimer_nanosleep", "do_nanosleep")
    except OSError:
        return False


def test_ctrl_c_kills_a_hung_fmu_within_a_second(tmp_path, faulty_fmu):
    proc, worker = _start_hanging_run(tmp_path, faulty_fmu, stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=30)[1]
    assert time.monotonic() - start < 1.0
    assert proc.returncode == 130 and err.count("\n") == 1 and "interrupted" in err
    assert not _alive(worker)


def test_worker_ends_when_its_master_is_killed(tmp_path, faulty_fmu):
    proc, worker = _start_hanging_run(tmp_path, faulty_fmu, stderr=subprocess.DEVNULL)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not _alive(worker)


def _campaign_in_daemon(queue) -> None:
    s = load_scenario(SCENARIOS["gantry_nominal_p"]).replace(trials=3)
    queue.put(run_campaign(s).metrics["rms"].tolist())


def test_worker_starts_from_a_daemonic_process():
    """Dask workers are daemonic; multiprocessing refuses them children, subprocess does not."""
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_campaign_in_daemon, args=(queue,), daemon=True)
    proc.start()
    rms = queue.get(timeout=120)
    proc.join(timeout=30)
    s = load_scenario(SCENARIOS["gantry_nominal_p"]).replace(trials=3)
    assert rms == run_campaign(s, in_process=True).metrics["rms"].tolist()


WORKER_START_WITHOUT_SCIPY = """
import sys
# what the worker imports to serve a job
import smcilc.cosim.fmi.worker, smcilc.cosim.fmi.me, smcilc.cosim.isolation, smcilc.cosim.scenario
from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
run_campaign(load_scenario(bundled_scenarios()[sys.argv[1]]).replace(trials=3), keep_signals=False, in_process=True)
print(sorted(m for m in sys.modules if m == "scipy" or m.startswith("scipy.")))
"""


@pytest.mark.parametrize("name", ["gantry_nominal_smc", "injection_disturbed_p"])
def test_a_short_campaign_never_loads_scipy(name):
    # scipy's import (~0.3 s) was most of a worker's start, paid by every campaign; only long trials (FFT),
    # norm-optimal ILC and the paper's readings need it (benchmarks/README.md, "Worker start")
    proc = subprocess.run([sys.executable, "-c", WORKER_START_WITHOUT_SCIPY, name], capture_output=True, text=True,
                          timeout=120, check=True)
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout


def test_the_scipy_check_sees_a_campaign_that_loads_scipy():
    proc = subprocess.run([sys.executable, "-c", WORKER_START_WITHOUT_SCIPY, "gantry_nominal_norm_optimal"],
                          capture_output=True, text=True, timeout=120, check=True)
    assert "scipy.linalg" in proc.stdout.strip().splitlines()[-1]
