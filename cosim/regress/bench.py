"""Benchmark of the regression engine: ``python -m smcilc.cosim.regress.bench [--rounds R] [--json PATH]``.

Measured side by side, in interleaved rounds (machine noise hits every variant alike):

1. **Suite wall time**: ``smcilc regress SUITE`` (default the bundled ``nightly``: 48 full campaigns, 32 with
   verification) end to end in a fresh process each time, into a temporary folder with an empty baseline:
   serially with the default BLAS threads, serially with one BLAS thread (as a Dask worker has:
   ``OMP_NUM_THREADS=1`` etc.), and on a local cluster of ``--workers`` processes (cluster start-up included).
   Parallel efficiency = T_serial / (workers x T_workers), against the one-BLAS-thread serial run (like for
   like) and against the default one.
   Also the workers' busy fraction: the sum of the case times over (workers x the run's wall time), which
   shows what the engine itself loses (start-up, imports, scheduling, imbalance) even on a loaded machine,
   and the side-by-side slowdown: the sum of the case times on the workers over that of the one-BLAS-thread
   serial run, i.e. how much slower a case runs beside the others (the machine's contention: other load,
   shared caches and memory bandwidth, a host that gives two busy vCPUs less than twice one).  Efficiency is
   about busy fraction / slowdown.
   ``--external`` adds, in the same rounds, an external cluster of the same size (a ``dask scheduler`` and
   ``--workers`` ``dask worker`` processes on the loopback interface, each in its own folder and FMU cache,
   started once before the rounds: its start-up is not in its times) and a LocalCluster started by this
   process and kept across rounds (``smcilc regress --scheduler`` to it): the three cluster variants differ in
   start-up (``--workers`` starts its cluster inside the timed command), in cold workers (the first run on a
   fresh worker imports smcilc, numpy, scipy, CasADi...; ``cold`` is the first run on each kept cluster) and in
   how the workers were started (LocalCluster vs the ``dask worker`` command).
2. **Per-case engine overhead**: ``--tiny`` cases that do almost nothing (one trial of 5 samples on
   ``injection_molding``) in this process, serially and on one worker: (T_1 worker - T_serial) / cases is what
   the engine adds to each case (submission, pickling, scheduling, result transfer); and the time of one
   worker restart (recycling).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.io import read_json, write_json
from smcilc.cosim.regress.case import run_case
from smcilc.cosim.regress.compare import Expectations, Tolerances
from smcilc.cosim.regress.engine import Engine, EngineConfig, ExternalCluster
from smcilc.cosim.regress.suite import Case, load_suite, resolve_suite
from smcilc.cosim.scenario import bundled_scenarios, load_scenario


def tiny_cases(count: int) -> list[Case]:
    """Cases that cost almost nothing: one trial of 5 samples, P-ILC with a fixed gain."""
    path = bundled_scenarios()["injection_nominal_p"]
    scenario = load_scenario(path, {"trials": 1, "horizon": 5, "law.gamma": 0.01})
    identity = campaign_identity(scenario)
    return [Case(name=f"tiny{i}", source="injection_nominal_p", overrides={}, scenario=scenario, verify=False,
                 tolerances=Tolerances(), expectations=Expectations(), identity=identity) for i in range(count)]


def _timed_map(engine: Engine, cases: list[Case]) -> float:
    start = time.perf_counter()
    results = engine.map(run_case, cases, [c.name for c in cases])
    elapsed = time.perf_counter() - start
    bad = [r for r in results if r.lost or not r.value.ok]
    if bad:
        raise RuntimeError(f"benchmark case failed: {bad[0]}")
    return elapsed


SINGLE_BLAS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def cli_wall_time(suite: str, workers: int = 0, single_blas: bool = False,
                  scheduler: str | None = None) -> tuple[float, float, float]:
    """Wall time of ``smcilc regress SUITE [--workers N | --scheduler ADDRESS]`` in a fresh process (empty
    baseline, temp folder), the busy fraction of its workers (the sum of the case times over (workers x the
    run's wall time)) and the sum of the case times."""
    env = {**os.environ, **(SINGLE_BLAS if single_blas else {})}
    with tempfile.TemporaryDirectory(prefix="smcilc-bench-") as tmp:
        where = ["--workers", str(workers)] if workers and not scheduler else []
        where += ["--scheduler", scheduler] if scheduler else []
        command = [sys.executable, "-m", "smcilc", "regress", suite, "--out", f"{tmp}/out",
                   "--baseline", f"{tmp}/baseline", "--quiet", *where]
        start = time.perf_counter()
        proc = subprocess.run(command, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr.strip()[-500:]}")
        timing = read_json(Path(tmp, "out", "timing.json"))
    case_time = sum(c["wall_time_s"] for c in timing["cases"].values())
    return wall, case_time / (max(workers, 1) * timing["wall_time_s"]), case_time  # workers: the cluster's size


def run_bench(suite: str = "nightly", workers: int = 2, rounds: int = 2, tiny: int = 60, warm: bool = True,
              external: bool = False) -> dict:
    """Run both measurements; returns every number (see the module docstring).

    ``warm`` first runs the suite once untimed (it builds the bundled FMUs into the cache).  ``external`` adds
    the external cluster and the kept LocalCluster (each run once, cold, before the rounds).
    """
    cases = len(load_suite(resolve_suite(suite)).cases)
    if warm:
        cli_wall_time(suite)
    serial, serial1, parallel, busy, slowdown = [], [], [], [], []
    clusters: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="smcilc-bench-cluster-") as tmp, contextlib.ExitStack() as stack:
        if external:
            ext = stack.enter_context(ExternalCluster(Path(tmp), workers))
            local = stack.enter_context(Engine(EngineConfig(workers=workers)))  # its LocalCluster, kept
            for name, address in (("external", ext.address), ("local_kept", local.cluster.scheduler_address)):
                wall, fraction, beside = cli_wall_time(suite, workers, scheduler=address)
                clusters[name] = {"address": address, "cold_s": wall, "cold_busy": fraction, "cold_case_s": beside,
                                  "wall_s": [], "busy": [], "case_s": []}
            clusters["external"]["start_s"] = ext.start_s
        for _ in range(rounds):
            serial.append(cli_wall_time(suite)[0])
            wall, _, alone = cli_wall_time(suite, single_blas=True)
            serial1.append(wall)
            wall, fraction, beside = cli_wall_time(suite, workers)
            parallel.append(wall)
            busy.append(fraction)
            slowdown.append(beside / alone)
            for entry in clusters.values():
                wall, fraction, beside = cli_wall_time(suite, workers, scheduler=entry["address"])
                entry["wall_s"].append(wall)
                entry["busy"].append(fraction)
                entry["case_s"].append(beside / alone)
    t0, t1, tp = (statistics.median(x) for x in (serial, serial1, parallel))
    for entry in clusters.values():
        entry["median_s"] = statistics.median(entry["wall_s"])
        entry["efficiency"] = t1 / (workers * entry["median_s"])
        entry["busy_median"] = statistics.median(entry["busy"])
        entry["slowdown_median"] = statistics.median(entry["case_s"])
        del entry["address"]
    small = tiny_cases(tiny)
    tiny_serial, tiny_worker, restart = [], [], []
    for _ in range(rounds):
        with Engine(EngineConfig()) as engine:
            tiny_serial.append(_timed_map(engine, small))
        with Engine(EngineConfig(workers=1, recycle_after=0)) as engine:
            _timed_map(engine, small[:2])  # the worker's imports are start-up, not per-case overhead
            tiny_worker.append(_timed_map(engine, small))
            address = next(iter(engine.client.nthreads()))
            start = time.perf_counter()
            engine.client.restart_workers([address], timeout=120)
            restart.append(time.perf_counter() - start)
    ts, tw = statistics.median(tiny_serial), statistics.median(tiny_worker)
    return {
        "suite": suite, "cases": cases, "workers": workers, "rounds": rounds, "cpus": os.cpu_count(),
        "load_average_at_end": os.getloadavg()[0], "platform": platform.platform(),
        "serial_s": serial, "serial_single_blas_s": serial1, "parallel_s": parallel,
        "serial_median_s": t0, "serial_single_blas_median_s": t1, "parallel_median_s": tp,
        "speedup": t1 / tp, "efficiency": t1 / (workers * tp), "efficiency_vs_default_blas": t0 / (workers * tp),
        "workers_busy": busy, "workers_busy_median": statistics.median(busy),
        "side_by_side_slowdown": slowdown, "side_by_side_slowdown_median": statistics.median(slowdown),
        "clusters": clusters,
        "tiny_cases": tiny, "tiny_serial_per_case_s": ts / tiny, "tiny_worker_per_case_s": tw / tiny,
        "overhead_per_case_s": (tw - ts) / tiny, "worker_restart_s": statistics.median(restart),
    }


def report(r: dict) -> str:
    """The printed table."""
    ms = 1e3

    def rounds(key: str) -> str:
        return "(rounds: " + ", ".join(f"{x:.2f}" for x in r[key]) + ")"

    return "\n".join([
        f"smcilc regress {r['suite']}: {r['cases']} cases, end to end, {r['rounds']} interleaved round(s), "
        f"{r['cpus']} CPUs, load average {r['load_average_at_end']:.2f} at the end",
        f"  serial                        {r['serial_median_s']:8.2f} s   {rounds('serial_s')}",
        f"  serial, 1 BLAS thread         {r['serial_single_blas_median_s']:8.2f} s   {rounds('serial_single_blas_s')}",
        f"  {r['workers']} workers (start-up incl.)    {r['parallel_median_s']:8.2f} s   {rounds('parallel_s')}",
        f"  speed-up (vs 1 BLAS thread)   {r['speedup']:8.2f}",
        f"  parallel efficiency           {100 * r['efficiency']:7.1f} %   (goal >= 80 %; vs default BLAS "
        f"{100 * r['efficiency_vs_default_blas']:.1f} %)",
        f"  workers busy (case time / ({r['workers']} x wall))  {100 * r['workers_busy_median']:5.1f} %   "
        "(independent of other load on the machine)",
        f"  side-by-side slowdown         {r['side_by_side_slowdown_median']:8.2f}   (case time on the workers / "
        "serially: the machine's contention)",
        *(f"  {name.replace('_', ' '):13s} {e['median_s']:8.2f} s   (rounds: "
          + ", ".join(f"{x:.2f}" for x in e["wall_s"]) + f"; cold {e['cold_s']:.2f} s"
          + (f", start-up {e['start_s']:.2f} s not included" if "start_s" in e else "")
          + f")  efficiency {100 * e['efficiency']:.1f} %, busy {100 * e['busy_median']:.1f} %, "
          f"slowdown {e['slowdown_median']:.2f}" for name, e in r.get("clusters", {}).items()),
        f"per-case engine overhead ({r['tiny_cases']} tiny cases):",
        f"  serial per case               {ms * r['tiny_serial_per_case_s']:8.2f} ms",
        f"  1 worker per case             {ms * r['tiny_worker_per_case_s']:8.2f} ms",
        f"  overhead per case             {ms * r['overhead_per_case_s']:8.2f} ms",
        f"  worker restart (recycling)    {ms * r['worker_restart_s']:8.0f} ms",
        f"parallel efficiency on {r['workers']} workers: {100 * r['efficiency']:.1f} %",
    ])


def main(argv: list[str] | None = None) -> int:
    """Command line of the benchmark; returns 0."""
    parser = argparse.ArgumentParser(prog="python -m smcilc.cosim.regress.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="nightly", help="suite name or file (default nightly)")
    parser.add_argument("--workers", type=int, default=2, help="local cluster size (default 2)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds (default 2)")
    parser.add_argument("--tiny", type=int, default=60, help="tiny cases for the per-case overhead (default 60)")
    parser.add_argument("--external", action="store_true",
                        help="also an external cluster (dask scheduler + workers) and a kept LocalCluster")
    parser.add_argument("--json", metavar="PATH", help="also save every number as JSON")
    args = parser.parse_args(argv)
    result = run_bench(args.suite, args.workers, args.rounds, args.tiny, external=args.external)
    print(report(result))
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
