"""A regression run: select cases, run them on the engine, compare with the baseline, write the records.

Files written into ``--out`` (docs/regression.md):

``regress.json``
    The run's verdicts: per case the verdict (pass, fail, error, new, stale), whether it improved, every
    comparison with its numbers, the current and baseline summaries and FMU sha256, and ``missing``
    (baseline folders of cases the suite no longer has).  It holds no dates or wall times: serial and
    distributed runs of the same suite write the same bytes.
``cases/<case>/``
    Each case's results, in the baseline format (:mod:`smcilc.cosim.regress.baseline`).
``timing.json``
    Engine, start time, wall time of the run and of every case, the worker that ran it, workers recycled.
``history.jsonl``
    One JSON line per run (appended): its ``run_id`` (start time to the second, UTC, and a random suffix),
    start time, counts and per case the verdict, the final RMS against the baseline's and the share of each
    tolerance used (:attr:`Comparison.share`), for the history and drift in the HTML summary.

Every result is checked for version skew (:mod:`smcilc.cosim.regress.skew`: the code, FMU and scenario identity
the worker ran against the client's); a mismatch makes the case an error of kind ``skew``.

Exit status (:func:`exit_status`): 3 if a case is an error (plant, build, worker, cluster, version skew), else
1 if a case failed or its baseline is stale (made from a different resolved scenario: review it), else 0; a bad
suite, baseline file or option is an :class:`InputError` before anything runs (2).  With ``update_baseline``
``"changed"`` the cases whose verdict is not pass (fail, stale, new) are written into the baseline, with
``"all"`` every case that ran without error; their comparisons with the previous baseline are kept as
information and they pass unless an expectation fails.  A baseline inside an installed package is never
written (give another folder as ``baseline``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import fnmatch
import secrets
import site
import sysconfig
import time
from dataclasses import dataclass, field
from pathlib import Path

from smcilc.cosim.errors import InputError
from smcilc.cosim.io import REGRESS_FORMAT, dumps, loads, read_json, write_json
from smcilc.cosim.regress.baseline import (
    BaselineError,
    CaseData,
    baseline_cases,
    read_case,
    write_case,
)
from smcilc.cosim.regress.case import error_data, run_case, scenario_record
from smcilc.cosim.regress.compare import Verdict, judge
from smcilc.cosim.regress.engine import Engine, EngineConfig, TaskResult
from smcilc.cosim.regress.shipping import case_bundles
from smcilc.cosim.regress.skew import expectation, skew
from smcilc.cosim.regress.suite import Case, Suite, SuiteError
from smcilc.cosim.result_set import refuse_other_sets
from smcilc.cosim.summary import format_table
from smcilc.cosim.version import PACKAGE_ROOT

REGRESS_FILE, TIMING_FILE, HISTORY_FILE, CASES_DIR = "regress.json", "timing.json", "history.jsonl", "cases"
UPDATE_MODES = ("changed", "all")
SHARE_CAP = 1e6  # shares stored in the history are capped here (an infinite share: nothing was allowed)


@dataclass
class SuiteRun:
    """Everything a regression run produced (what the reports render).

    Attributes
    ----------
    record : dict
        The content of ``regress.json``.
    timing : dict
        The content of ``timing.json``.
    history : list of dict
        Every line of ``history.jsonl``, this run's last.
    pairs : dict
        Case name -> (current, baseline) :class:`CaseData` for cases with both (the baseline as it was
        before an update).
    out : Path
        The result folder.
    junit, html : Path or None
        The JUnit XML file and the HTML summary (written by :func:`smcilc.cosim.api.run_suite`; None from
        :func:`run_suite`, which writes neither).
    """

    record: dict
    timing: dict
    history: list[dict]
    pairs: dict[str, tuple[CaseData, CaseData]] = field(default_factory=dict)
    out: Path = Path(".")
    junit: Path | None = None
    html: Path | None = None

    @property
    def exit_status(self) -> int:
        return int(self.record["exit_status"])


def select_cases(suite: Suite, patterns: list[str] | None) -> list[Case]:
    """The suite's cases whose names match any of the glob ``patterns`` (all cases without patterns)."""
    if not patterns:
        return list(suite.cases)
    chosen = [c for c in suite.cases if any(fnmatch.fnmatchcase(c.name, p) for p in patterns)]
    if not chosen:
        raise SuiteError(f"--cases {','.join(patterns)}: no case of {suite.path} matches; cases: "
                         + ", ".join(c.name for c in suite.cases))
    return chosen


def estimated_cost(case: Case, previous: dict) -> float:
    """Wall time of the case in the previous run, else an estimate from trials and horizon."""
    known = previous.get(case.name, {}).get("wall_time_s")
    if isinstance(known, (int, float)) and known == known:
        return float(known)
    s = case.scenario
    quadratic = s.observer is not None or s.law.kind == "norm_optimal"
    campaign = 1e-6 * s.trials * s.horizon * (1.0 + (s.horizon / 50.0 if quadratic else 0.0))
    return campaign + (1.0 if case.verify else 0.0)


def exit_status(verdicts: list[str]) -> int:
    """3 an error, 1 a failure or a stale baseline (needs review), 0 otherwise (new and missing cases do not fail)."""
    if "error" in verdicts:
        return 3
    return 1 if "fail" in verdicts or "stale" in verdicts else 0


def installed_package(folder: Path) -> Path | None:
    """The installed package or site-packages folder holding ``folder``, or None (a checkout or user folder).

    Installed means under an interpreter's site-packages (``sysconfig`` purelib/platlib, ``site``), or under
    the smcilc package itself when the package is not a source checkout (no ``.git`` beside it).
    """
    folder = folder.resolve()
    roots = {Path(sysconfig.get_paths()[key]) for key in ("purelib", "platlib")}
    roots |= {Path(p) for p in site.getsitepackages()} | {Path(site.getusersitepackages())}
    if not (PACKAGE_ROOT / ".git").exists():
        roots.add(PACKAGE_ROOT)
    for root in sorted(roots):
        root = root.resolve()
        if folder == root or root in folder.parents:
            return root
    return None


def check_update_target(folder: Path, given: bool) -> None:
    """Refuse to write a baseline into an installed package unless the folder was given (``--baseline DIR``)."""
    root = None if given else installed_package(folder)
    if root is not None:
        raise InputError(f"--update-baseline: the suite's baseline {folder} is inside the installed package "
                         f"{root}; an update there is lost on reinstall and cannot be reviewed: give --baseline DIR "
                         "to write it elsewhere")


def _read_baselines(directory: Path, cases: list[Case]) -> dict[str, CaseData | None]:
    out: dict[str, CaseData | None] = {}
    for case in cases:
        folder = directory / case.name
        if not folder.exists():
            out[case.name] = None
            continue
        data = read_case(folder)
        if data.name != case.name:
            raise BaselineError(f"{folder}: holds case '{data.name}', expected '{case.name}'")
        if not data.ok:
            raise BaselineError(f"{folder}: a baseline must hold results, found an error record")
        out[case.name] = data
    return out


def _summary_only(data: CaseData | None) -> dict | None:
    return None if data is None or not data.ok else data.record["summary"]


def _case_entry(case: Case, data: CaseData, baseline: CaseData | None, verdict: Verdict, updated: bool,
                was: str | None) -> dict:
    sidecar, base_sidecar = data.sidecar, (baseline.sidecar if baseline is not None else {})
    certificate = data.record.get("certificate")
    return {
        "name": case.name,
        "scenario": {"source": case.source, "overrides": case.overrides, "hash": case.identity.digest,
                     "baseline_hash": None if baseline is None else baseline.record["scenario"].get("hash")},
        "verify": case.verify,
        "verdict": verdict.verdict,
        "improved": verdict.improved,
        "baseline_updated": updated,
        "verdict_before_update": was,
        "error": data.record.get("error"),
        "comparisons": [c.to_dict() for c in verdict.comparisons],
        "summary": _summary_only(data),
        "baseline_summary": _summary_only(baseline),
        "gains": data.record.get("gains"),
        "baseline_gains": None if baseline is None else baseline.record.get("gains"),
        "certificate": None if certificate is None else {
            "passed": certificate["passed"], "failed_answers": certificate.get("failed_answers"),
            "failed": [n for n, s in certificate["checks"].items() if s == "fail"]},
        "plant": data.record.get("plant"),
        "fmu": sidecar.get("fmu"),
        "baseline_fmu_sha256": (base_sidecar.get("fmu") or {}).get("sha256"),
        "versions": sidecar.get("versions"),
        "platform": sidecar.get("platform"),
        "tolerances": dataclasses.asdict(case.tolerances),
        "expectations": dataclasses.asdict(case.expectations),
    }


def _read_history(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            entry = loads(line)
        except ValueError:
            continue  # a torn line (a run killed while appending) is skipped
        if isinstance(entry, dict) and isinstance(entry.get("cases"), dict):
            lines.append(entry)
    return lines


def run_id(started: dt.datetime) -> str:
    """A run's identity in the history: its start to the second (UTC) and a random suffix."""
    return f"{started.strftime('%Y%m%dT%H%M%SZ')}-{secrets.token_hex(3)}"


def _history_entry(run: str, started: str, record: dict) -> dict:
    cases = {}
    for entry in record["cases"]:
        s, b = entry["summary"] or {}, entry["baseline_summary"] or {}
        shares = {c["name"]: min(c["share"], SHARE_CAP) for c in entry["comparisons"] if c.get("share") is not None}
        cases[entry["name"]] = {"verdict": entry["verdict"], "improved": entry["improved"],
                                "final_rms": s.get("final_rms"), "baseline_final_rms": b.get("final_rms"),
                                "trials_to_1pct": s.get("trials_to_1pct"), "shares": shares}
    return {"run_id": run, "started": started, "suite": record["suite"]["name"], "counts": record["counts"],
            "exit_status": record["exit_status"], "cases": cases}


def run_suite(suite: Suite, out: str | Path, engine: EngineConfig | None = None, baseline: str | Path | None = None,
              update_baseline: str | None = None, patterns: list[str] | None = None,
              in_process: bool = False) -> SuiteRun:
    """Run (a selection of) a suite and compare every case with its baseline.

    Parameters
    ----------
    suite : Suite
    out : path
        Output folder (see the module docstring).
    engine : EngineConfig
        Serial, local cluster or an existing cluster.
    baseline : path, optional
        Baseline folder; default: the suite's.
    update_baseline : {None, "changed", "all"}
        Write into the baseline the cases whose verdict is not pass (``changed``: fail, stale, new) or every
        case that ran without error (``all``).
    patterns : list of str, optional
        Glob patterns of case names to run.
    in_process : bool
        Open each FMU in the process running its case instead of a worker process of its own (debugging).

    Raises
    ------
    SuiteError, BaselineError, InputError
        Before anything runs, for a bad selection, an unreadable baseline, an unknown update mode or an
        update of a baseline inside an installed package.
    """
    out = Path(out)
    refuse_other_sets(out, "regress")  # never mixed into a run's, a verification's or a sweep's set
    engine = engine or EngineConfig()
    if update_baseline not in (None, *UPDATE_MODES):
        raise InputError(f"--update-baseline: expected one of {', '.join(UPDATE_MODES)}, found {update_baseline!r}")
    base_dir = Path(baseline).resolve() if baseline is not None else suite.baseline
    if update_baseline:
        check_update_target(base_dir, baseline is not None)
    cases = [dataclasses.replace(c, in_process=in_process) for c in select_cases(suite, patterns)]
    baselines = _read_baselines(base_dir, cases)
    previous = {}
    if (out / TIMING_FILE).is_file():
        try:
            previous = read_json(out / TIMING_FILE).get("cases", {})
        except ValueError:
            previous = {}
    now = dt.datetime.now(dt.timezone.utc)
    started, run = now.isoformat(timespec="seconds"), run_id(now)
    start = time.perf_counter()
    counts: dict[str, int] = {}

    def postfix(result: TaskResult) -> str:
        ok = result.value is not None and result.value.ok
        counts["ok" if ok else "error"] = counts.get("ok" if ok else "error", 0) + 1
        return ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))

    shipped = [case_bundles(c.scenario) for c in cases] if engine.workers or engine.scheduler else None
    with Engine(engine) as eng:
        results = eng.map(run_case, cases, [c.name for c in cases], [estimated_cost(c, previous) for c in cases],
                          label=f"regress {suite.name}", postfix=postfix, shipped=shipped)
        recycled, events = eng.recycled, list(eng.events)
    wall = time.perf_counter() - start

    entries, pairs, timing_cases = [], {}, {}
    for case, result in zip(cases, results, strict=True):
        data = result.value if result.lost is None else error_data(case.name, scenario_record(case), result.kind,
                                                                   result.lost)
        differs = skew(expectation(case.scenario, case.identity.digest), data.sidecar) if data.ok else []
        if differs:
            data = error_data(case.name, data.record["scenario"], "skew", "version skew: " + "; ".join(differs))
        old = baselines[case.name]
        write_case(out / CASES_DIR / case.name, data)
        if not data.ok:
            verdict, was = Verdict("error"), None
        else:
            verdict = judge(data, old, case.tolerances, case.expectations)
            was = None
            if update_baseline == "all" or (update_baseline and verdict.verdict != "pass"):
                was = verdict.verdict
                expectation_failed = any(not c.passed and c.kind == "expectation" for c in verdict.comparisons)
                verdict = dataclasses.replace(verdict, verdict="fail" if expectation_failed else "pass")
                write_case(base_dir / case.name, data)
            if old is not None:
                pairs[case.name] = (data, old)
        entries.append(_case_entry(case, data, old, verdict, was is not None, was))
        timing_cases[case.name] = {"wall_time_s": result.wall_time_s, "worker": result.worker}

    missing = [] if patterns else sorted(set(baseline_cases(base_dir)) - {c.name for c in suite.cases})
    verdicts = [e["verdict"] for e in entries]
    tally = {v: verdicts.count(v) for v in ("pass", "fail", "error", "new", "stale") if v in verdicts}
    if missing:
        tally["missing"] = len(missing)
    record = {
        "format_version": REGRESS_FORMAT,
        "suite": {"name": suite.name, "file": str(suite.path), "description": suite.description},
        "baseline": str(base_dir),
        "selection": patterns or None,
        "update_baseline": update_baseline,
        "baseline_rewritten": [e["name"] for e in entries if e["baseline_updated"]],
        "counts": tally,
        "improved": [e["name"] for e in entries if e["improved"]],
        "exit_status": exit_status(verdicts),
        "cases": entries,
        "missing": missing,
    }
    timing = {"run_id": run, "engine": engine.describe(), "started": started, "wall_time_s": wall,
              "workers_recycled": recycled, "cluster_events": events, "cases": timing_cases}
    write_json(out / REGRESS_FILE, record)
    write_json(out / TIMING_FILE, timing)
    history = _read_history(out / HISTORY_FILE)
    line = _history_entry(run, started, record)
    with open(out / HISTORY_FILE, "a", encoding="utf-8") as fh:
        fh.write(dumps(line, indent=None) + "\n")
    return SuiteRun(record=record, timing=timing, history=[*history, line], pairs=pairs, out=out)


def summary_table(run: SuiteRun) -> str:
    """What ``smcilc regress`` prints: one row per case, then the counts and where the files are."""
    record, times = run.record, run.timing["cases"]

    def g(x) -> str:
        return "-" if x is None else f"{x:.4g}" if isinstance(x, float) else str(x)

    rows = []
    for e in record["cases"]:
        failed = [c for c in e["comparisons"] if not c["passed"]]
        what = (e["error"] or {}).get("message", "") if e["verdict"] == "error" else \
            "; ".join(f"{c['name']}: {c['detail']}" for c in failed)
        verdict = e["verdict"] + (" (improved)" if e["improved"] else "")
        s, b = e["summary"] or {}, e["baseline_summary"] or {}
        wall = times.get(e["name"], {}).get("wall_time_s")
        rows.append([e["name"], verdict, g(s.get("final_rms")), g(b.get("final_rms")), g(s.get("trials_to_1pct")),
                     f"{wall:.2f} s" if isinstance(wall, float) and wall == wall else "-",
                     what if len(what) <= 90 else what[:87] + "..."])
    rows += [[name, "missing", "-", "-", "-", "-", "baseline only"] for name in record["missing"]]
    table = format_table(["case", "verdict", "final RMS", "baseline", "to 1 %", "time", "what changed"], rows)
    counts = ", ".join(f"{n} {k}" for k, n in record["counts"].items())
    events = run.timing.get("cluster_events") or []
    cluster = f"\ncluster: {'; '.join(events)}" if events else ""
    return (f"{table}\n\n{record['suite']['name']}: {counts} in {run.timing['wall_time_s']:.1f} s "
            f"({run.timing['engine']}); exit status {record['exit_status']}{cluster}")
