"""Do two source trees produce the same result sets?  Runs a handful of bundled scenarios, records hashes.

Usage (from a clone of the repository, with its ``.venv``)::

    d=$(mktemp -d) && mkdir $d/smcilc && git archive main | tar -x -C $d/smcilc
    .venv/bin/python benchmarks/same_results.py --tree $d/smcilc --json before.json
    .venv/bin/python benchmarks/same_results.py --json after.json          # the tree the venv imports
    .venv/bin/python benchmarks/same_results.py --compare before.json after.json

Each case is ``python -m smcilc run NAME --out DIR --quiet`` with some options (``--metrics-only``,
``--in-process``, ``--trials``), run in a fresh process.  The record of a case is the sha256 of its
``metrics.csv`` and ``signals.npz`` and of its ``manifest.json`` without the fields that cannot repeat: the
wall times (every key containing ``wall``) and ``versions.smcilc`` (which names the code, so it differs
between two trees by design); paths inside the tree are written relative to it.  The ``resumed`` case
stops a long campaign with SIGINT at a random point, continues it with ``--resume`` and records the files
of the resumed run, next to the same campaign run without interruption: the two must agree with each
other (checked here) and with the other tree.
``--tree`` runs the source tree in a folder named ``smcilc`` (put on ``PYTHONPATH``, so it is imported instead
of the installed one; the worker process follows it); without it, whatever ``python -m smcilc`` imports.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {  # name: (scenario, options)
    "gantry_nominal_smc": ("gantry_nominal_smc", ()),
    "injection_disturbed_smc": ("injection_disturbed_smc", ()),
    "stage_norm_optimal": ("stage_norm_optimal", ()),
    "injection_disturbed_norm_optimal_metrics_only": ("injection_disturbed_norm_optimal", ("--metrics-only",)),
    "gantry_disturbed_smc_boundary_in_process": ("gantry_disturbed_smc_boundary", ("--in-process",)),
    "gantry_disturbed_p_50_trials": ("gantry_disturbed_p", ("--trials", "50")),
}
LONG = ("gantry_disturbed_smc_boundary", ("--trials", "20000", "--metrics-only", "--checkpoint-every", "0.2"))
RESUMED = f"{LONG[0]}_{LONG[1][1]}_trials_resumed"
STOP_AFTER_S = 1.5  # SIGINT this long after the long campaign's start-up (measured from its first checkpoint)


def _env(tree: Path | None) -> dict:
    env = dict(os.environ)
    if tree is not None:
        if tree.name != "smcilc":
            raise SystemExit(f"--tree {tree}: the folder must be named smcilc (the import package)")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tree.absolute().parent), env.get("PYTHONPATH")]))
    return env


def _cmd(scenario: str, out: Path, options) -> list[str]:
    return [sys.executable, "-m", "smcilc", "run", scenario, "--out", str(out), "--quiet", *options]


def _strip(obj, root: str, path: str = ""):
    """The manifest without wall times and the smcilc version, paths inside the tree relative to it."""
    if isinstance(obj, dict):
        return {k: _strip(v, root, f"{path}.{k}") for k, v in obj.items()
                if "wall" not in k and f"{path}.{k}" != ".versions.smcilc"}
    if isinstance(obj, list):
        return [_strip(v, root, path) for v in obj]
    if isinstance(obj, str) and obj.startswith(root + os.sep):
        return "<tree>" + obj[len(root):]
    return obj


def _record(out: Path, root: str) -> dict:
    record = {}
    for name in ("metrics.csv", "signals.npz"):
        path = out / name
        record[name] = hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None
    manifest = _strip(json.loads((out / "manifest.json").read_text()), root)
    record["manifest (no wall times, no smcilc version)"] = hashlib.sha256(
        json.dumps(manifest, sort_keys=False).encode()).hexdigest()
    record["final_rms"] = manifest["summary"]["final_rms"]
    record["trials_run"] = manifest["summary"]["trials_run"]
    return record


def _run(scenario: str, out: Path, options, env: dict, root: str) -> dict:
    """Run one case; its record (:func:`_record`)."""
    proc = subprocess.run(_cmd(scenario, out, options), capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"smcilc run {scenario} {' '.join(options)}: exit {proc.returncode}\n{proc.stderr}")
    return _record(out, root)


def _interrupted_then_resumed(out: Path, env: dict, root: str) -> dict:
    scenario, options = LONG
    proc = subprocess.Popen(_cmd(scenario, out, options), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env=env)
    state = out / "checkpoint" / "state.json"
    deadline = time.monotonic() + 120
    while not state.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(STOP_AFTER_S)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode != 130:
        raise RuntimeError(f"the long campaign was to be interrupted (exit 130), got {proc.returncode}: {err}\n"
                           "raise its --trials if it finished first")
    done = json.loads(state.read_text())["k"]
    record = _run(scenario, out, (*options, "--resume"), env, root)
    record["interrupted_at_trial"] = done
    return record


def collect(tree: Path | None) -> dict:
    """Run every case in ``tree`` (None: the installed smcilc) and return their records."""
    env = _env(tree)
    probe = subprocess.run([sys.executable, "-c", "import smcilc; print(smcilc.__file__)"], capture_output=True,
                           text=True, env=env, check=True).stdout.strip()
    root = str(Path(probe).parent)
    records: dict = {"tree": probe, "cases": {}}
    with tempfile.TemporaryDirectory(prefix="same-results-") as tmp:
        for case, (scenario, options) in CASES.items():
            records["cases"][case] = _run(scenario, Path(tmp) / case, options, env, root)
            print(f"{case:<48} {records['cases'][case]['final_rms']!r}", flush=True)
        scenario, options = LONG
        whole = _run(scenario, Path(tmp) / "long", options, env, root)
        resumed = _interrupted_then_resumed(Path(tmp) / "resumed", env, root)
        at = resumed.pop("interrupted_at_trial")
        if resumed != whole:
            raise RuntimeError(f"the resumed campaign differs from the uninterrupted one:\n{resumed}\n{whole}")
        records["cases"][RESUMED] = resumed
        print(f"{RESUMED:<48} {resumed['final_rms']!r} (interrupted after trial {at}, resumed: identical to the "
              "uninterrupted run)")
    return records


def compare(before: dict, after: dict) -> int:
    """Print one line per case and field; 0 when every hash agrees, 1 otherwise."""
    bad = 0
    for case in sorted(set(before["cases"]) | set(after["cases"])):
        b, a = before["cases"].get(case), after["cases"].get(case)
        if a is None or b is None:
            print(f"{case}: only in {'before' if a is None else 'after'}")
            bad += 1
            continue
        for field in b:
            same = b[field] == a.get(field)
            bad += not same
            shown = str(b[field])[:16] if same else f"{b[field]} != {a.get(field)}"
            print(f"{case:<48} {field:<44} {'same' if same else 'DIFFERENT'}  {shown}")
    print(f"\n{before['tree']}\n{after['tree']}\n" + ("identical" if not bad else f"{bad} field(s) differ"))
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", type=Path, help="a source tree in a folder named smcilc (default: installed)")
    parser.add_argument("--json", type=Path, help="write the records here")
    parser.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"), help="compare two records")
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*(json.loads(p.read_text()) for p in args.compare))
    records = collect(args.tree)
    if args.json:
        args.json.write_text(json.dumps(records, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
