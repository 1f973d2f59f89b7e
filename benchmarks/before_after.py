"""Campaign cost at the paper's sizes (N = 11, 200) for two source trees, side by side.

Usage (from a clone of the repository, with its ``.venv``)::

    d=$(mktemp -d) && git archive <before-commit> | tar -x -C $d
    .venv/bin/python benchmarks/before_after.py --before $d --after . [--rounds 5] [--in-process]

Every bundled scenario named in ``SCENARIOS`` runs as ``smcilc run --metrics-only`` would run it
(open the FMU, identify H, every trial and update) in a fresh process whose ``PYTHONPATH`` is one of
the two trees; the trees alternate round by round so that machine noise hits both alike.  The wall
time of ``run_campaign`` is measured inside the child (interpreter start and imports excluded).  The
table shows the median over rounds and the ratio after/before.  ``--in-process`` opens the FMU in
the child itself in a tree whose ``run_campaign`` takes ``in_process`` (otherwise, since issue 10, it
starts a worker process per campaign); a tree without that option always runs in-process.
``--command`` instead times the whole command a user types, ``python -m smcilc.cosim.cli run NAME --metrics-only
--quiet`` (interpreter start, imports, worker, writing the result set), from outside the process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIOS = ("gantry_nominal_smc", "gantry_disturbed_smc_boundary", "gantry_nominal_norm_optimal",
             "gantry_disturbed_p", "injection_nominal_smc", "injection_disturbed_smc_boundary",
             "injection_disturbed_norm_optimal", "injection_disturbed_p")

CHILD = """
import inspect, json, sys, time
from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
scenario = load_scenario(bundled_scenarios()[sys.argv[1]])
kw = {"in_process": True} if sys.argv[2] == "1" and "in_process" in inspect.signature(run_campaign).parameters else {}
run_campaign(scenario.replace(trials=2), keep_signals=False, **kw)  # warm: FMU cache, native library, imports
start = time.perf_counter()
result = run_campaign(scenario, keep_signals=False, **kw)
wall = time.perf_counter() - start
import smcilc.cosim
print(json.dumps({"wall_s": wall, "trials": result.summary["trials_run"], "tree": smcilc.cosim.__file__,
                  "final_rms": result.summary["final_rms"]}))
"""


def _run(tree: Path, name: str, in_process: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", CHILD, name, "1" if in_process else "0"], capture_output=True,
                          text=True, env=env,
                          cwd=tree)
    if proc.returncode != 0:
        raise RuntimeError(f"{tree}: {name} failed:\n{proc.stderr.strip()}")
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    if not record["tree"].startswith(str(tree.resolve())):
        raise RuntimeError(f"{name}: imported cosim from {record['tree']}, not from {tree}")
    return record


def _run_command(tree: Path, name: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "smcilc", "run", name, "--metrics-only", "--quiet",
                               "--out", out], capture_output=True, text=True, env=env, cwd=tree)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"{tree}: smcilc run {name} failed:\n{proc.stderr.strip()}")
        summary = json.loads((Path(out) / "manifest.json").read_text())["summary"]
    return {"wall_s": wall, "trials": summary["trials_run"], "final_rms": summary["final_rms"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", type=Path, required=True, help="source tree of the old version")
    parser.add_argument("--after", type=Path, required=True, help="source tree of the new version")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per scenario (default 5)")
    parser.add_argument("--in-process", action="store_true", help="open the FMU in the measured process (no worker)")
    parser.add_argument("--command", action="store_true",
                        help="time the whole smcilc run command from outside (start-up and writing included)")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), metavar="NAME",
                        help="bundled scenarios (default: %(default)s)")
    args = parser.parse_args(argv)
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    rows = []
    for name in args.scenarios:
        walls: dict[str, list[float]] = {"before": [], "after": []}
        results: dict[str, dict] = {}
        for r in range(args.rounds):
            for label in (("before", "after") if r % 2 == 0 else ("after", "before")):
                results[label] = (_run_command(trees[label], name) if args.command
                                  else _run(trees[label], name, args.in_process))
                walls[label].append(results[label]["wall_s"])
        med = {label: float(np.median(w)) for label, w in walls.items()}
        same = np.isclose(results["before"]["final_rms"], results["after"]["final_rms"], rtol=1e-9)
        rows.append((name, results["after"]["trials"], med["before"], med["after"], med["after"] / med["before"],
                     same))
    what = "smcilc run (whole command)" if args.command else "run_campaign" + (" (in process)" * args.in_process)
    print(f"median wall time of {what} over {args.rounds} "
          "alternating rounds "
          f"(before: {trees['before']}, after: {trees['after']})")
    print(f"{'scenario':<36} {'trials':>6} {'before':>10} {'after':>10} {'after/before':>12}  final RMS equal")
    for name, trials, before, after, ratio, same in rows:
        print(f"{name:<36} {trials:>6} {before * 1e3:>8.1f}ms {after * 1e3:>8.1f}ms {ratio:>12.3f}  {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
