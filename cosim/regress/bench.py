"""Benchmark of the regression engine: ``python -m cosim.regress.bench [--rounds R] [--json PATH]``.

Measured side by side, in interleaved rounds (machine noise hits every variant alike):

1. **Suite wall time**: every case of a suite (default the bundled ``nightly``: 48 full campaigns, 32 with
   verification) run by the engine serially and on a local cluster of ``--workers`` processes; the cluster's
   start-up is timed separately.  Parallel efficiency = T_serial / (workers x T_parallel), with and without
   the start-up.
2. **Per-case engine overhead**: ``--tiny`` cases that do almost nothing (one trial of 5 samples on
   ``injection_molding``), serially and on one worker: (T_1 worker - T_serial) / cases is what the engine adds
   to each case (submission, pickling, scheduling, result transfer).  Also: one worker restart (recycling).

Only the engine's ``map`` is timed for the suite (no comparisons, no files), so the numbers are about the
fan-out; ``smcilc regress`` adds its comparisons and report writing (well under a second for ``nightly``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from cosim.regress.case import run_case
from cosim.regress.compare import Expectations, Tolerances
from cosim.regress.engine import Engine, EngineConfig
from cosim.regress.suite import Case, load_suite, resolve_suite
from cosim.scenario import bundled_scenarios, load_scenario


def tiny_cases(count: int) -> list[Case]:
    """Cases that cost almost nothing: one trial of 5 samples, P-ILC with a fixed gain."""
    path = bundled_scenarios()["injection_nominal_p"]
    scenario = load_scenario(path, {"trials": 1, "horizon": 5, "law.gamma": 0.01})
    return [Case(name=f"tiny{i}", source="injection_nominal_p", overrides={}, scenario=scenario, verify=False,
                 tolerances=Tolerances(), expectations=Expectations(), scenario_hash="") for i in range(count)]


def _timed_map(engine: Engine, cases: list[Case]) -> float:
    start = time.perf_counter()
    results = engine.map(run_case, cases, [c.name for c in cases])
    elapsed = time.perf_counter() - start
    bad = [r for r in results if r.lost or not r.value.ok]
    if bad:
        raise RuntimeError(f"benchmark case failed: {bad[0]}")
    return elapsed


def _cluster_run(cases: list[Case], workers: int) -> tuple[float, float]:
    """(start-up time, map time) of a fresh local cluster."""
    start = time.perf_counter()
    with Engine(EngineConfig(workers=workers)) as engine:
        startup = time.perf_counter() - start
        return startup, _timed_map(engine, cases)


def run_bench(suite: str = "nightly", workers: int = 2, rounds: int = 2, tiny: int = 60) -> dict:
    """Run both measurements; returns every number (see the module docstring)."""
    cases = list(load_suite(resolve_suite(suite)).cases)
    serial, parallel, startup = [], [], []
    with Engine(EngineConfig()) as engine:
        # this process pays its imports and FMU builds once, as a CLI run does; the workers pay theirs in
        # every round, inside the timed parallel map
        _timed_map(engine, cases[:1])
    for _ in range(rounds):
        with Engine(EngineConfig()) as engine:
            serial.append(_timed_map(engine, cases))
        up, run = _cluster_run(cases, workers)
        startup.append(up)
        parallel.append(run)
    t1, tp, tu = statistics.median(serial), statistics.median(parallel), statistics.median(startup)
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
        "suite": suite, "cases": len(cases), "workers": workers, "rounds": rounds, "cpus": os.cpu_count(),
        "load_average_at_end": os.getloadavg()[0], "platform": platform.platform(),
        "serial_s": serial, "parallel_s": parallel, "startup_s": startup,
        "serial_median_s": t1, "parallel_median_s": tp, "startup_median_s": tu,
        "speedup": t1 / tp, "efficiency": t1 / (workers * tp), "efficiency_with_startup": t1 / (workers * (tp + tu)),
        "tiny_cases": tiny, "tiny_serial_per_case_s": ts / tiny, "tiny_worker_per_case_s": tw / tiny,
        "overhead_per_case_s": (tw - ts) / tiny, "worker_restart_s": statistics.median(restart),
    }


def report(r: dict) -> str:
    """The printed table."""
    ms = 1e3
    return "\n".join([
        f"suite {r['suite']}: {r['cases']} cases, {r['rounds']} interleaved round(s), {r['cpus']} CPUs, "
        f"load average {r['load_average_at_end']:.2f} at the end",
        f"  serial                      {r['serial_median_s']:8.2f} s   (rounds: "
        + ", ".join(f"{x:.2f}" for x in r["serial_s"]) + ")",
        f"  {r['workers']} workers (map)               {r['parallel_median_s']:8.2f} s   (rounds: "
        + ", ".join(f"{x:.2f}" for x in r["parallel_s"]) + ")",
        f"  cluster start-up            {r['startup_median_s']:8.2f} s",
        f"  speed-up                    {r['speedup']:8.2f}",
        f"  parallel efficiency         {100 * r['efficiency']:7.1f} %   (goal >= 80 %)",
        f"  efficiency incl. start-up   {100 * r['efficiency_with_startup']:7.1f} %",
        f"per-case engine overhead ({r['tiny_cases']} tiny cases):",
        f"  serial per case             {ms * r['tiny_serial_per_case_s']:8.2f} ms",
        f"  1 worker per case           {ms * r['tiny_worker_per_case_s']:8.2f} ms",
        f"  overhead per case           {ms * r['overhead_per_case_s']:8.2f} ms",
        f"  worker restart (recycling)  {ms * r['worker_restart_s']:8.0f} ms",
        f"parallel efficiency on {r['workers']} workers: {100 * r['efficiency']:.1f} %",
    ])


def main(argv: list[str] | None = None) -> int:
    """Command line of the benchmark; returns 0."""
    parser = argparse.ArgumentParser(prog="python -m cosim.regress.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="nightly", help="suite name or file (default nightly)")
    parser.add_argument("--workers", type=int, default=2, help="local cluster size (default 2)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds (default 2)")
    parser.add_argument("--tiny", type=int, default=60, help="tiny cases for the per-case overhead (default 60)")
    parser.add_argument("--json", metavar="PATH", help="also save every number as JSON")
    args = parser.parse_args(argv)
    result = run_bench(args.suite, args.workers, args.rounds, args.tiny)
    print(report(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
