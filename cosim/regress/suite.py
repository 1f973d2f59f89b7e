"""Suite files: many campaigns, each with its tolerances and expectations, validated on load.

Format (docs/regression.md)::

    name = "nightly"                    # optional, default: the file stem
    description = "..."
    baseline = "baselines/nightly"      # optional, relative to this file; default: baselines/<name> beside it

    [tolerances]                        # suite defaults (see smcilc.cosim.regress.compare.Tolerances)
    rms_rtol = 0.02                     # RMS tube half-width, log space (a factor 1.02)
    rms_floor = 1e-9                    # tube floor relative to the baseline's initial RMS
    rms_atol = 0.0                      # absolute tube floor (output unit)
    u_rtol = 0.01                       # learned input, relative to the baseline input's range
    gains_rtol = 1e-3                   # gamma and l
    trials_tol = 1                      # trials to 10 % / 1 %, plus or minus

    [[case]]
    scenario = "gantry_nominal_smc"     # a bundled scenario, or a path relative to this file
    name = "gantry_nominal_smc-fmi3"    # optional, default: the scenario's name; unique in the suite
    set = { "plant.fmi" = 3 }           # optional scenario keys replaced (as `smcilc sweep --set`)
    verify = true                       # also verify the gains (certificate); default false
    converge_to = 0.01                  # expectation: RMS <= 0.01 x initial within the scenario's trials
    certificate = "any"                 # expectation: pass | fail | any (needs verify = true)
    reason = "..."                      # why the certificate is expected to be what it is (say it for a fail)
    max_final_rms = 1e-3                # expectation: RMS of the last trial
    tolerances = { rms_rtol = 0.05 }    # per-case overrides of the suite's tolerances

The scenarios are loaded and validated with the suite, so a bad case is reported before anything runs.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path

from smcilc.cosim.errors import InputError
from smcilc.cosim.identity import CampaignIdentity, campaign_identity
from smcilc.cosim.io import FileFormatError, read_toml
from smcilc.cosim.regress.compare import CERTIFICATE_EXPECTATIONS, Expectations, Tolerances
from smcilc.cosim.scenario import Scenario, ScenarioError, bundled_scenarios, load_scenario
from smcilc.cosim.verification import check_verifiable

SUITE_DIR = Path(__file__).resolve().parents[1] / "suites"
CASE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}$")
_SUITE_KEYS = {"name", "description", "baseline", "tolerances", "case"}
_CASE_KEYS = {"scenario", "name", "set", "verify", "converge_to", "certificate", "reason", "max_final_rms",
              "tolerances"}


class SuiteError(InputError):
    """A suite file is invalid; the message names the file, the case and the key."""


@dataclass(frozen=True)
class Case:
    """One case of a suite, with its scenario loaded.

    Attributes
    ----------
    name : str
        Unique in the suite; also the case's folder name.
    source : str
        The scenario as written in the suite (bundled name or path).
    overrides : dict
        Scenario keys replaced by the case (``set``).
    scenario : Scenario
        The resolved scenario.
    verify : bool
    tolerances : Tolerances
    expectations : Expectations
    identity : CampaignIdentity
        What decides the case's results (:func:`smcilc.cosim.identity.campaign_identity`): the baseline is
        stale when it was made from another.
    in_process : bool
        Run the FMU in the process running the case (``--in-process``, debugging), not in its own worker.
    """

    name: str
    source: str
    overrides: dict
    scenario: Scenario
    verify: bool
    tolerances: Tolerances
    expectations: Expectations
    identity: CampaignIdentity
    in_process: bool = False


@dataclass(frozen=True)
class Suite:
    """A validated suite."""

    path: Path
    name: str
    description: str
    baseline: Path
    cases: tuple[Case, ...]


def bundled_suites() -> dict[str, Path]:
    """Bundled suite files by name."""
    return {p.stem: p for p in sorted(SUITE_DIR.glob("*.toml"))}


def resolve_suite(name_or_path: str) -> Path:
    """A suite file path, or the bundled suite of that name."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise SuiteError(f"{path}: suite file not found")
        return path
    bundled = bundled_suites()
    if name_or_path not in bundled:
        raise SuiteError(f"{name_or_path!r} is neither a suite file nor a bundled suite; bundled: {', '.join(bundled)}")
    return bundled[name_or_path]


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, key: str, message: str) -> SuiteError:
        return SuiteError(f"{self.path}: {where}key '{key}': {message}")

    def number(self, table: dict, key: str, where: str, *, positive: bool, integer: bool = False):
        value = table[key]
        ok = not isinstance(value, bool) and isinstance(value, int if integer else (int, float))
        ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
        if not ok:
            kind = "an integer" if integer else "a number"
            raise self.fail(where, key, f"expected {kind} {'> 0' if positive else '>= 0'}, found {value!r}")
        return value if integer else float(value)

    def tolerances(self, table, base: Tolerances, where: str) -> Tolerances:
        if not isinstance(table, dict):
            raise self.fail(where, "tolerances", f"expected a table, found {table!r}")
        fields = {f.name: f.type for f in dataclasses.fields(Tolerances)}
        unknown = sorted(set(table) - set(fields))
        if unknown:
            raise self.fail(where, f"tolerances.{unknown[0]}", f"unknown tolerance; allowed: {', '.join(fields)}")
        values = {k: self.number(table, k, where, positive=False, integer=k == "trials_tol") for k in table}
        return dataclasses.replace(base, **values)

    def scenario_path(self, value, where: str) -> Path:
        if not isinstance(value, str) or not value:
            raise self.fail(where, "scenario", f"expected a bundled scenario name or a path, found {value!r}")
        if value.endswith(".toml") or "/" in value:
            path = (self.path.parent / value).resolve()
            if not path.is_file():
                raise self.fail(where, "scenario", f"file not found: {path}")
            return path
        bundled = bundled_scenarios()
        if value not in bundled:
            raise self.fail(where, "scenario", f"{value!r} is not a bundled scenario (bundled: {', '.join(bundled)}); "
                                               "give a path ending in .toml for a file")
        return bundled[value]


def _case(r: _Reader, index: int, table, defaults: Tolerances) -> Case:
    where = f"case #{index + 1}: "
    if not isinstance(table, dict):
        raise SuiteError(f"{r.path}: case #{index + 1}: expected a [[case]] table")
    unknown = sorted(set(table) - _CASE_KEYS)
    if unknown:
        raise r.fail(where, unknown[0], f"unknown key; allowed: {', '.join(sorted(_CASE_KEYS))}")
    if "scenario" not in table:
        raise r.fail(where, "scenario", "missing")
    path = r.scenario_path(table["scenario"], where)
    overrides = table.get("set", {})
    if not isinstance(overrides, dict):
        raise r.fail(where, "set", f"expected a table of scenario keys, found {overrides!r}")
    try:
        scenario = load_scenario(path, overrides, origin=f"{r.path}: case #{index + 1}: set")
    except ScenarioError as exc:
        raise SuiteError(f"{exc}" + (f" (case #{index + 1} of {r.path} sets {', '.join(overrides)})"
                                     if overrides else f" (case #{index + 1} of {r.path})")) from None
    name = table.get("name", scenario.name)
    if not isinstance(name, str) or not CASE_NAME.match(name):
        raise r.fail(where, "name", f"expected letters, digits and _ . + - (a folder name), found {name!r}")
    where = f"case '{name}': "
    verify = table.get("verify", False)
    if not isinstance(verify, bool):
        raise r.fail(where, "verify", f"expected true or false, found {verify!r}")
    if verify:
        try:
            check_verifiable(scenario, path)
        except ScenarioError as exc:
            raise SuiteError(f"{exc} (case '{name}' of {r.path} has verify = true)") from None
    certificate = table.get("certificate", "any")
    if certificate not in CERTIFICATE_EXPECTATIONS:
        allowed = ", ".join(CERTIFICATE_EXPECTATIONS)
        raise r.fail(where, "certificate", f"expected one of {allowed}, found {certificate!r}")
    if certificate != "any" and not verify:
        raise r.fail(where, "certificate", f"expects a certificate '{certificate}' but the case has verify = false")
    reason = table.get("reason")
    if reason is not None and (not isinstance(reason, str) or not reason.strip() or certificate == "any"):
        raise r.fail(where, "reason", f"expected a non-empty string beside certificate = \"pass\" or \"fail\", "
                                      f"found {reason!r} (certificate = {certificate!r})")
    if certificate == "fail" and reason is None:
        raise r.fail(where, "reason", "missing: a case expected to fail its certificate says why")
    expect = Expectations(
        converge_to=r.number(table, "converge_to", where, positive=True) if "converge_to" in table else None,
        certificate=certificate, reason=reason,
        max_final_rms=r.number(table, "max_final_rms", where, positive=False) if "max_final_rms" in table else None)
    if expect.converge_to is not None and expect.converge_to >= 1.0:
        raise r.fail(where, "converge_to",
                     f"expected a fraction of the initial RMS below 1, found {expect.converge_to}")
    tol = r.tolerances(table["tolerances"], defaults, where) if "tolerances" in table else defaults
    return Case(name=name, source=table["scenario"], overrides=dict(overrides), scenario=scenario, verify=verify,
                tolerances=tol, expectations=expect, identity=campaign_identity(scenario))


def load_suite(path: str | Path) -> Suite:
    """Read and validate a suite file and every scenario it names.

    Raises
    ------
    SuiteError
        Naming the file, the case and the key.
    """
    path = Path(path).resolve()
    r = _Reader(path)
    try:
        data = read_toml(path, "suite")
    except FileFormatError as exc:
        raise SuiteError(str(exc)) from None
    unknown = sorted(set(data) - _SUITE_KEYS)
    if unknown:
        raise r.fail("", unknown[0], f"unknown key; allowed: {', '.join(sorted(_SUITE_KEYS))}")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not CASE_NAME.match(name):
        raise r.fail("", "name", f"expected letters, digits and _ . + -, found {name!r}")
    baseline = data.get("baseline", f"baselines/{name}")
    if not isinstance(baseline, str) or not baseline:
        raise r.fail("", "baseline", f"expected a folder path, found {baseline!r}")
    defaults = r.tolerances(data.get("tolerances", {}), Tolerances(), "")
    tables = data.get("case", [])
    if not isinstance(tables, list) or not tables:
        raise SuiteError(f"{path}: no [[case]] tables (a suite needs at least one case)")
    cases = [_case(r, i, t, defaults) for i, t in enumerate(tables)]
    seen: dict[str, int] = {}
    for i, case in enumerate(cases):
        if case.name in seen:
            raise SuiteError(f"{path}: case #{i + 1}: name '{case.name}' is already used by case "
                             f"#{seen[case.name] + 1}; "
                             "give each case a unique 'name'")
        seen[case.name] = i
    return Suite(path=path, name=name, description=str(data.get("description", "")),
                 baseline=(path.parent / baseline).resolve(), cases=tuple(cases))
