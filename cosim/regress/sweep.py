"""Grids and Monte Carlo over scenario keys: ``smcilc sweep SCENARIO --set KEY=VALUES ...``.

Values of one ``--set KEY=VALUES``:

=================  ==========================================================
``lo:hi:n``        n points from lo to hi, both included, linearly spaced
``lo:hi:n:log``    n points from lo to hi, geometrically spaced (lo, hi > 0)
``a..b``           the integers a, a + 1, ..., b
``v1,v2,...``      a list of values
``v``              one value
=================  ==========================================================

Each value is read as a TOML value (``1``, ``2.5``, ``true``, ``"auto"``; a bare word is a string).  Keys are
scenario keys as in a suite's ``set`` (``seed``, ``law.gamma``, ``observer.l``, ``plant.fmi``,
``plant.start_values.x0[1]``, ...).  The points are the Cartesian product of all ``--set`` options, in their
order; every point is validated before anything runs.  Keys named ``seed`` or ``*.seed`` are the Monte Carlo
dimension: the figures show bands over them.

Files written into ``--out``: ``sweep.csv`` (one row per point: the parameters, initial/final/min RMS,
trials to 10 % and 1 %, trials run, ``diverged``, ``diverged_at``, gamma, l, the certificate verdict with
``--verify``, and the error of a point that failed), ``curves.csv`` (``point,iteration,rms``) and
``sweep.json`` (scenario, parameters, engine, counts, wall time).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.identity import EXCLUDED, CampaignIdentity, campaign_identity
from smcilc.cosim.io import toml_value, write_json, write_text_atomic
from smcilc.cosim.regress.baseline import CaseData
from smcilc.cosim.regress.case import run_scenario
from smcilc.cosim.regress.engine import Engine, EngineConfig
from smcilc.cosim.regress.shipping import case_bundles
from smcilc.cosim.result_set import refuse_other_sets
from smcilc.cosim.scenario import Scenario, ScenarioError, load_scenario
from smcilc.cosim.summary import format_table
from smcilc.cosim.verification import check_verifiable
from smcilc.fmus.build import BuildError
from smcilc.fmus.spec import SpecError

MAX_POINTS = 100_000
RESULT_COLUMNS = ("initial_rms", "final_rms", "min_rms", "trials_to_10pct", "trials_to_1pct", "trials_run",
                  "diverged", "diverged_at", "gamma", "l", "certificate", "error")


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its parameters and the scenario they give (the engine's task input)."""

    index: int
    params: dict
    scenario: Scenario
    identity: CampaignIdentity
    verify: bool
    in_process: bool = False


@dataclass
class SweepResult:
    """The points of a sweep and what each gave.

    Attributes
    ----------
    keys : list of str
        The swept scenario keys, in the order given.
    points : list of SweepPoint
        Every point: its parameters, scenario and identity.
    data : list of CaseData
        What each point gave (summary, gains, certificate verdict, RMS curve) or its error.
    rows : list of dict
        The rows of ``sweep.csv``.
    record : dict
        The content of ``sweep.json``.
    out : Path
        The output folder.
    figures : list of Path
        The figures written (by :func:`smcilc.cosim.api.sweep`; empty from :func:`run_sweep`).
    """

    keys: list[str]
    points: list[SweepPoint]
    data: list[CaseData]
    rows: list[dict] = field(default_factory=list)
    record: dict = field(default_factory=dict)
    out: Path = Path(".")
    figures: list[Path] = field(default_factory=list)

    @property
    def seed_keys(self) -> list[str]:
        return [k for k in self.keys if is_seed_key(k)]


def is_seed_key(key: str) -> bool:
    """Keys that draw random realisations (the Monte Carlo dimension)."""
    return key == "seed" or key.endswith(".seed")


def _value(text: str, option: str):
    text = text.strip()
    if not text:
        raise InputError(f"--set {option}: empty value")
    try:
        return toml_value(text)
    except ValueError:
        return text  # a bare word, e.g. auto or lyapunov


def _number(text: str, option: str) -> float:
    value = _value(text, option)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"--set {option}: expected a number in lo:hi:n, found {text!r}")
    return float(value)


def parse_set(option: str) -> tuple[str, list]:
    """``KEY=VALUES`` -> (key, list of values); see the module docstring for the forms of VALUES.

    Raises
    ------
    InputError
        Naming the option and what is wrong.
    """
    key, sep, values = option.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"--set {option}: expected KEY=VALUES, e.g. law.gamma=100:2000:20 or seed=1..50")
    values = values.strip()
    parts = values.split(":")
    if len(parts) in (3, 4) and not values.startswith(("[", "{", '"', "'")):
        lo, hi = _number(parts[0], option), _number(parts[1], option)
        n = _value(parts[2], option)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise InputError(f"--set {option}: the point count n in lo:hi:n must be an integer >= 1, "
                             f"found {parts[2]!r}")
        if len(parts) == 4:
            if parts[3].strip() != "log":
                raise InputError(f"--set {option}: expected lo:hi:n or lo:hi:n:log, found {values!r}")
            if lo <= 0 or hi <= 0:
                raise InputError(f"--set {option}: lo:hi:n:log needs lo, hi > 0")
            grid = np.geomspace(lo, hi, n)
        else:
            grid = np.linspace(lo, hi, n)
        return key, [float(v) for v in grid]
    if ".." in values and not values.startswith(("[", "{", '"', "'")):
        a, _, b = values.partition("..")
        lo, hi = _value(a, option), _value(b, option)
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (lo, hi)) or hi < lo:
            raise InputError(f"--set {option}: a..b needs integers a <= b, found {values!r}")
        return key, list(range(lo, hi + 1))
    if values.startswith(("[", "{")):
        return key, [_value(values, option)]
    return key, [_value(v, option) for v in values.split(",")]


def parse_sets(sets: Sequence[str] | Mapping[str, object]) -> list[tuple[str, list]]:
    """The grid of every swept key: ``--set`` options (:func:`parse_set`) or a mapping key -> values.

    A mapping's value is a list of values or one value (a string is one value).

    Raises
    ------
    InputError
        For a bad option, a repeated key or a key without values.
    """
    if isinstance(sets, Mapping):
        grids = [(str(k), list(v) if isinstance(v, (list, tuple, range, np.ndarray)) else [v])
                 for k, v in sets.items()]
        empty = [k for k, v in grids if not v]
        if empty:
            raise InputError(f"sets: key {empty[0]!r}: no values")
        return grids
    grids = [parse_set(option) for option in sets]
    keys = [k for k, _ in grids]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise InputError(f"--set {repeated[0]}: given more than once; give all its values in one --set")
    return grids


def sweep_points(path: Path, sets: Sequence[str] | Mapping[str, object],
                 verify: bool = False) -> tuple[list[str], list[SweepPoint]]:
    """Every point of a sweep, each validated as a scenario (``sets``: as :func:`parse_sets`).

    Raises
    ------
    InputError
        For a bad option, a repeated key, too many points, a value the scenario format refuses or two points
        that are one campaign.
    """
    grids = parse_sets(sets)
    keys = [k for k, _ in grids]
    count = math.prod(len(v) for _, v in grids)
    if count > MAX_POINTS:
        raise InputError(f"--set: {count} points, more than {MAX_POINTS}; use fewer values")
    points: list[SweepPoint] = []
    seen: dict[str, SweepPoint] = {}
    for index, combo in enumerate(itertools.product(*(v for _, v in grids))):
        params = dict(zip(keys, combo, strict=True))
        try:
            scenario = load_scenario(path, params, origin="--set")
        except ScenarioError as exc:
            raise InputError(f"{exc} (sweep point {index}: {_shown(params)})") from None
        if verify:
            check_verifiable(scenario, path)
        point = SweepPoint(index, params, scenario, campaign_identity(scenario), verify)
        twin = seen.setdefault(point.identity.digest, point)
        if twin is not point:
            raise InputError(f"--set: sweep points {twin.index} ({_shown(twin.params)}) and {index} "
                             f"({_shown(params)}) are the same campaign (same resolved scenario; keys "
                             f"{', '.join(EXCLUDED)} do not change results); sweep keys that do")
        points.append(point)
    return keys, points


def _shown(params: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in params.items())


def run_point(point: SweepPoint, shipped: list | None = None) -> CaseData:
    """The engine's task: one campaign (and verification) of a sweep point.

    ``shipped``: the point's files as sent to a cluster worker (:func:`smcilc.cosim.regress.shipping.materialize`).
    """
    name, scenario = f"point-{point.index}", point.scenario
    if shipped is not None:
        from smcilc.cosim.regress.shipping import ShippingError, materialize

        try:
            _, scenario = materialize(scenario, shipped)
        except (ShippingError, SpecError, BuildError) as exc:
            kind = "shipping" if isinstance(exc, ShippingError) else "build"
            return CaseData(name, {"status": "error", "error": {"kind": kind, "message": str(exc).splitlines()[0]}})
    record = {"params": point.params, "hash": point.identity.digest, "resolved": point.identity.keys}
    return run_scenario(name, scenario, point.verify, record, point.in_process)


def _row(point: SweepPoint, data: CaseData) -> dict:
    row: dict = {"point": point.index, **point.params}
    if not data.ok:
        error = data.record["error"]
        row.update(dict.fromkeys(RESULT_COLUMNS))
        row["error"] = f"{error['kind']}: {error['message']}"
        return row
    s, g, cert = data.record["summary"], data.record["gains"], data.record["certificate"]
    row.update({k: s[k] for k in ("initial_rms", "final_rms", "min_rms", "trials_to_10pct", "trials_to_1pct",
                                  "trials_run", "diverged_at")})
    row.update({"diverged": s["diverged_at"] is not None, "gamma": g["gamma"], "l": g["l"],
                "certificate": None if cert is None else ("pass" if cert["passed"] else "fail"), "error": None})
    return row


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def sweep_csv(keys: list[str], rows: list[dict]) -> str:
    """Text of ``sweep.csv`` (empty fields where a value does not exist)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    header = ["point", *keys, *RESULT_COLUMNS]
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in header])
    return buf.getvalue()


def curves_csv(points: list[SweepPoint], data: list[CaseData]) -> str:
    """Text of ``curves.csv``: ``point,iteration,rms`` for every point that ran."""
    lines = ["point,iteration,rms"]
    for point, d in zip(points, data, strict=True):
        lines += [f"{point.index},{k},{float(r)!r}" for k, r in enumerate(d.rms)]
    return "\n".join(lines) + "\n"


def run_sweep(path: str | Path, sets: Sequence[str] | Mapping[str, object], out: str | Path,
              engine: EngineConfig | None = None, verify: bool = False, in_process: bool = False) -> SweepResult:
    """Run every point of a sweep on the engine and write ``sweep.csv``, ``curves.csv`` and ``sweep.json``.

    ``sets`` are ``--set`` options or a mapping key -> values (:func:`parse_sets`).  ``in_process`` opens each
    FMU in the process running its point (debugging) instead of a worker of its own.
    """
    path, out, engine = Path(path), Path(out), engine or EngineConfig()
    refuse_other_sets(out, "sweep")  # never mixed into a run's, a verification's or a regression's set
    keys, points = sweep_points(path, sets, verify)
    points = [dataclasses.replace(p, in_process=in_process) for p in points]
    start = time.perf_counter()
    shipped = [case_bundles(p.scenario) for p in points] if engine.workers or engine.scheduler else None
    with Engine(engine) as eng:
        results = eng.map(run_point, points, [f"point-{p.index}" for p in points], label="sweep", shipped=shipped)
    data = [r.value if r.lost is None else CaseData(f"point-{p.index}", {"status": "error", "error": {
        "kind": r.kind, "message": r.lost}}) for p, r in zip(points, results, strict=True)]
    rows = [_row(p, d) for p, d in zip(points, data, strict=True)]
    diverged = sum(1 for r in rows if r["diverged"])
    errors = sum(1 for r in rows if r["error"])
    shown = dict(parse_sets(sets)) if isinstance(sets, Mapping) else list(sets)
    record = {"scenario": str(path.resolve()), "sets": shown, "keys": keys, "points": len(points),
              "diverged": diverged, "errors": errors, "verify": verify, "engine": engine.describe(),
              "wall_time_s": time.perf_counter() - start}
    write_text_atomic(out / "sweep.csv", sweep_csv(keys, rows))
    write_text_atomic(out / "curves.csv", curves_csv(points, data))
    write_json(out / "sweep.json", record)
    return SweepResult(keys=keys, points=points, data=data, rows=rows, record=record, out=out)


def sweep_table(result: SweepResult, max_rows: int = 40) -> str:
    """What ``smcilc sweep`` prints: every point (or, for many points, one row per non-seed parameter set
    with the median over its seeds), then the counts."""

    def g(x) -> str:
        return "-" if x is None else f"{x:.4g}" if isinstance(x, float) else str(x)

    keys = result.keys
    if len(result.rows) <= max_rows:
        header = ["point", *keys, "final RMS", "to 10 %", "to 1 %", "diverged", "certificate", "error"]
        rows = [[str(r["point"]), *(g(r[k]) for k in keys), g(r["final_rms"]), g(r["trials_to_10pct"]),
                 g(r["trials_to_1pct"]), "yes" if r["diverged"] else "no", g(r["certificate"]),
                 (r["error"] or "")[:60]] for r in result.rows]
    else:
        fixed = [k for k in keys if not is_seed_key(k)]
        groups: dict[tuple, list[dict]] = {}
        for r in result.rows:
            groups.setdefault(tuple(r[k] for k in fixed), []).append(r)

        def median(rows: list[dict], key: str):
            values = [r[key] for r in rows if r[key] is not None]
            return float(np.median(values)) if values else None

        header = [*fixed, "points", "median final RMS", "median to 1 %", "never 1 %", "diverged", "errors"]
        rows = [[*(g(v) for v in values), str(len(rs)), g(median(rs, "final_rms")), g(median(rs, "trials_to_1pct")),
                 str(sum(r["trials_to_1pct"] is None and not r["error"] for r in rs)),
                 str(sum(bool(r["diverged"]) for r in rs)), str(sum(bool(r["error"]) for r in rs))]
                for values, rs in groups.items()]
    rec = result.record
    return (f"{format_table(header, rows)}\n\n{rec['points']} points, {rec['diverged']} diverged, {rec['errors']} "
            f"error(s) in {rec['wall_time_s']:.1f} s ({rec['engine']})")
