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
``--command`` instead times the whole command a user types, ``python -m smcilc run NAME --metrics-only
--quiet`` (``python -m cosim.cli ...`` in an old tree; interpreter start, imports, worker, writing the result
set), from outside the process.

Both layouts of the repository work, in either role.  An old tree has the top-level packages ``cosim``,
``fmus``, ... : the tree itself goes on ``PYTHONPATH``.  Since issue 17 the tree's root *is* the package
``smcilc`` (root ``__init__.py``, ``smcilc.cosim`` = ``cosim/``): a temporary folder holding the symlink
``smcilc -> TREE`` goes on ``PYTHONPATH`` instead.  Each child checks that it imported the master from its tree.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCENARIOS = ("gantry_nominal_smc", "gantry_disturbed_smc_boundary", "gantry_nominal_norm_optimal",
             "gantry_disturbed_p", "injection_nominal_smc", "injection_disturbed_smc_boundary",
             "injection_disturbed_norm_optimal", "injection_disturbed_p")

# argv: scenario name, "1" for in-process, the master's package ("cosim" or "smcilc.cosim")
CHILD = """
import importlib, inspect, json, sys, time
master = sys.argv[3]
run_campaign = importlib.import_module(master + ".campaign").run_campaign
scenarios = importlib.import_module(master + ".scenario")
scenario = scenarios.load_scenario(scenarios.bundled_scenarios()[sys.argv[1]])
kw = {"in_process": True} if sys.argv[2] == "1" and "in_process" in inspect.signature(run_campaign).parameters else {}
run_campaign(scenario.replace(trials=2), keep_signals=False, **kw)  # warm: FMU cache, native library, imports
start = time.perf_counter()
result = run_campaign(scenario, keep_signals=False, **kw)
wall = time.perf_counter() - start
print(json.dumps({"wall_s": wall, "trials": result.summary["trials_run"],
                  "tree": importlib.import_module(master).__file__, "final_rms": result.summary["final_rms"]}))
"""


@dataclass(frozen=True)
class Tree:
    """A source tree and how to import it: ``PYTHONPATH``, the master's package, the module ``-m`` runs."""

    path: Path
    pythonpath: Path
    master: str
    cli: str


def open_tree(path: Path, scratch: Path) -> Tree:
    """The tree at ``path`` in either layout (module docstring); a new one gets its symlink under ``scratch``."""
    path = path.resolve()
    if not (path / "cosim" / "__init__.py").is_file():
        raise SystemExit(f"{path}: not a source tree of smcilc (no cosim/__init__.py)")
    if not (path / "__init__.py").is_file():  # old layout: cosim, fmus, ... are top-level packages
        return Tree(path, path, "cosim", "cosim.cli")
    folder = Path(tempfile.mkdtemp(prefix="tree-", dir=scratch))
    (folder / "smcilc").symlink_to(path, target_is_directory=True)
    return Tree(path, folder, "smcilc.cosim", "smcilc")


def _env(tree: Tree) -> dict:
    return {**os.environ, "PYTHONPATH": str(tree.pythonpath)}


def _run(tree: Tree, name: str, in_process: bool) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, name, "1" if in_process else "0", tree.master],
                          capture_output=True, text=True, env=_env(tree), cwd=tree.path)
    if proc.returncode != 0:
        raise RuntimeError(f"{tree.path}: {name} failed:\n{proc.stderr.strip()}")
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(record["tree"]).resolve().is_relative_to(tree.path):
        raise RuntimeError(f"{name}: imported {tree.master} from {record['tree']}, not from {tree.path}")
    return record


def _run_command(tree: Tree, name: str) -> dict:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", tree.cli, "run", name, "--metrics-only", "--quiet",
                               "--out", out], capture_output=True, text=True, env=_env(tree), cwd=tree.path)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"{tree.path}: smcilc run {name} failed:\n{proc.stderr.strip()}")
        summary = json.loads((Path(out) / "manifest.json").read_text())["summary"]
    return {"wall_s": wall, "trials": summary["trials_run"], "final_rms": float(summary["final_rms"])}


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
    scratch = Path(tempfile.mkdtemp(prefix="smcilc-before-after-"))
    try:
        trees = {"before": open_tree(args.before, scratch), "after": open_tree(args.after, scratch)}
        rows = _measure(args, trees)
    finally:
        shutil.rmtree(scratch)
    what = "smcilc run (whole command)" if args.command else "run_campaign" + (" (in process)" * args.in_process)
    print(f"median wall time of {what} over {args.rounds} "
          "alternating rounds "
          f"(before: {trees['before'].path}, after: {trees['after'].path})")
    print(f"{'scenario':<36} {'trials':>6} {'before':>10} {'after':>10} {'after/before':>12}  final RMS equal")
    for name, trials, before, after, ratio, same in rows:
        print(f"{name:<36} {trials:>6} {before * 1e3:>8.1f}ms {after * 1e3:>8.1f}ms {ratio:>12.3f}  {same}")
    return 0


def _measure(args: argparse.Namespace, trees: dict[str, Tree]) -> list[tuple]:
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
    return rows


if __name__ == "__main__":
    sys.exit(main())
