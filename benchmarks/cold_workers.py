"""Where does `--workers 2` lose time against an external cluster of the same size?  Start-up and cold workers.

For each kind of cluster, started afresh in every round (rounds interleaved):

- ``local``: the LocalCluster ``smcilc regress --workers 2`` starts (:class:`smcilc.cosim.regress.engine.Engine`);
- ``external``: a ``dask scheduler`` and two ``dask worker`` processes (loopback, separate folders and caches),
  connected to with ``--scheduler``;

it measures the start-up (until both workers are ready: the engine's ``__enter__``, for the external one the
processes' start as well) and then runs the same verified case ``--cases`` times on the two workers: the first task
on each worker is *cold* (its process imports smcilc, numpy, scipy, CasADi, builds or reads the FMU, ...),
the later ones are *warm*.  cold - warm is what a fresh worker pays once; ``--workers 2`` pays it on every run,
a long-running external cluster only on its first.  Case times come from the engine (time inside the task), so
they include the case's own FMU worker process but not the scheduling.

Usage::

    .venv/bin/python benchmarks/cold_workers.py [--rounds 2] [--scenario gantry_nominal_smc] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.regress.case import run_case
from smcilc.cosim.regress.compare import Expectations, Tolerances
from smcilc.cosim.regress.engine import Engine, EngineConfig, ExternalCluster
from smcilc.cosim.regress.shipping import case_bundles
from smcilc.cosim.regress.suite import Case
from smcilc.cosim.scenario import bundled_scenarios, load_scenario


def cases(name: str, count: int) -> list[Case]:
    scenario = load_scenario(bundled_scenarios()[name])
    identity = campaign_identity(scenario)
    return [Case(name=f"{name}-{i}", source=name, overrides={}, scenario=scenario, verify=True,
                 tolerances=Tolerances(), expectations=Expectations(), identity=identity) for i in range(count)]


def measure(engine: Engine, items: list[Case]) -> tuple[list[float], list[float]]:
    """Cold and warm case times: the first task each worker ran, and the others."""
    results = engine.map(run_case, items, [c.name for c in items], shipped=[case_bundles(c.scenario) for c in items])
    seen, cold, warm = set(), [], []
    for r in results:  # in submission order: with one task per worker in flight, each worker's first comes first
        if r.lost or not r.value.ok:
            raise RuntimeError(f"benchmark case failed: {r.lost or r.value.record.get('error')}")
        (warm if r.worker in seen else cold).append(r.wall_time_s)
        seen.add(r.worker)
    return cold, warm


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--scenario", default="gantry_nominal_smc")
    parser.add_argument("--cases", type=int, default=4, help="tasks per cluster and round (the first 2 are cold)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    items = cases(args.scenario, args.cases)
    run_case(items[0])  # builds the bundled FMU into this machine's cache once, untimed
    out: dict = {kind: {"start_s": [], "cold_s": [], "warm_s": []} for kind in ("local", "external")}
    for _ in range(args.rounds):
        start = time.perf_counter()
        with Engine(EngineConfig(workers=2, recycle_after=0)) as engine:
            out["local"]["start_s"].append(time.perf_counter() - start)
            cold, warm = measure(engine, items)
        out["local"]["cold_s"] += cold
        out["local"]["warm_s"] += warm
        with tempfile.TemporaryDirectory(prefix="smcilc-cold-") as tmp:
            start = time.perf_counter()
            with ExternalCluster(Path(tmp), 2) as cluster, \
                    Engine(EngineConfig(scheduler=cluster.address, recycle_after=0)) as engine:
                out["external"]["start_s"].append(time.perf_counter() - start)
                cold, warm = measure(engine, items)
        out["external"]["cold_s"] += cold
        out["external"]["warm_s"] += warm
    for kind, r in out.items():
        med = {k: statistics.median(v) for k, v in r.items()}
        r.update({f"{k}_median": v for k, v in med.items()})
        print(f"{kind:9s} start-up {med['start_s']:6.2f} s   first case on a fresh worker {med['cold_s']:6.2f} s   "
              f"later cases {med['warm_s']:6.2f} s   cold - warm {med['cold_s'] - med['warm_s']:6.2f} s   "
              f"(start-up rounds: {', '.join(f'{x:.2f}' for x in r['start_s'])})", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
