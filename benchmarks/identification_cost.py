"""The cost of identification (and of the whole ``smcilc run``) for two installs, side by side.

Usage::

    .venv/bin/python benchmarks/identification_cost.py --before /path/to/old/.venv/bin/python \\
        --after .venv/bin/python [--rounds 7] [--repeats 5] [--scenarios gantry_nominal_smc ...]

Each interpreter imports the ``smcilc`` it has installed (an editable install maps the name to its checkout).
Per round and scenario, in alternating order, each one runs in a fresh process: ``open_plant`` + ``identify_plant``
``--repeats`` times after one warm-up (the opening's restart check, the identification trials and, since issue 19,
the rollback check, the superposition trials at a tenth of the amplitude and the stepping self-check's fresh
instance), the median taken inside; then the whole command a user types, ``python -m smcilc run NAME
--metrics-only --quiet``, timed from outside.  The table shows medians over rounds and the ratios after/before.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIOS = ("gantry_nominal_smc", "injection_nominal_p", "stage_smc")

CHILD = """
import json, statistics, sys, time
import smcilc
from smcilc.cosim.campaign import identify_plant
from smcilc.cosim.fmi.worker import open_plant
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
scenario = load_scenario(bundled_scenarios()[sys.argv[1]])
times = []
for _ in range(int(sys.argv[2]) + 1):
    start = time.perf_counter()
    plant = open_plant(scenario)
    ident = identify_plant(scenario, plant)
    plant.close()
    times.append(time.perf_counter() - start)
print(json.dumps({"ident_s": statistics.median(times[1:]), "trials": ident.trials, "package": smcilc.__file__}))
"""


def _identification(python: str, name: str, repeats: int) -> dict:
    proc = subprocess.run([python, "-c", CHILD, name, str(repeats)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{python}: identifying {name} failed:\n{proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _command(python: str, name: str) -> float:
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([python, "-m", "smcilc", "run", name, "--metrics-only", "--quiet", "--out", out],
                              capture_output=True, text=True)
        wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{python}: smcilc run {name} failed:\n{proc.stderr.strip()}")
    return wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", required=True, help="python of the old install")
    parser.add_argument("--after", required=True, help="python of the new install")
    parser.add_argument("--rounds", type=int, default=7, help="alternating rounds per scenario (default 7)")
    parser.add_argument("--repeats", type=int, default=5, help="identifications per process (default 5)")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), metavar="NAME")
    args = parser.parse_args(argv)
    pythons = {"before": args.before, "after": args.after}
    print(f"medians over {args.rounds} alternating rounds; before: {args.before}, after: {args.after}")
    print(f"{'scenario':<22} {'trials':>13} {'identification':>26} {'ratio':>6} {'smcilc run':>22} {'ratio':>6}")
    for name in args.scenarios:
        ident: dict[str, list[float]] = {"before": [], "after": []}
        run: dict[str, list[float]] = {"before": [], "after": []}
        trials, packages = {}, {}
        for r in range(args.rounds):
            for label in (("before", "after") if r % 2 == 0 else ("after", "before")):
                record = _identification(pythons[label], name, args.repeats)
                ident[label].append(record["ident_s"])
                trials[label], packages[label] = record["trials"], Path(record["package"]).parent
                run[label].append(_command(pythons[label], name))
        if packages["before"] == packages["after"]:
            raise RuntimeError(f"both interpreters import smcilc from {packages['after']}")
        i = {k: float(np.median(v)) for k, v in ident.items()}
        c = {k: float(np.median(v)) for k, v in run.items()}
        print(f"{name:<22} {trials['before']:>5} -> {trials['after']:<5} {i['before'] * 1e3:>9.1f} -> "
              f"{i['after'] * 1e3:>7.1f} ms {i['after'] / i['before']:>6.2f} {c['before']:>8.2f} -> "
              f"{c['after']:>6.2f} s {c['after'] / c['before']:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
