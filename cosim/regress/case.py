"""Run one case: the campaign on its FMU and, where the case asks, the verification of its gains.

This is the task the engine fans out (serially or on Dask workers).  It never raises for a failing plant
or bad plant input: the case becomes an error record (``kind`` input, plant, build or internal, and a
one-line message) and the other cases go on.

Verification composes the campaign with :func:`optim.verify` exactly as ``smcilc verify`` does; this
module is therefore, beside the CLI, the one place in ``cosim`` allowed to import ``optim`` (lazily, only
when a case verifies; see the import rules in the README).
"""

from __future__ import annotations

import traceback
from pathlib import Path

from cosim.campaign import CampaignResult, run_campaign
from cosim.errors import InputError, PlantError
from cosim.regress.baseline import CaseData
from cosim.regress.suite import Case, scenario_fingerprint
from fmus.build import BuildError
from fmus.spec import SpecError

SUMMARY_KEYS = ("initial_rms", "final_rms", "min_rms", "trials_to_10pct", "trials_to_1pct", "trials_run",
                "diverged_at")


def certificate_record(result: CampaignResult) -> dict:
    """Verify a campaign's gains (as ``smcilc verify``): the verdict and every check's status by name."""
    from cosim.verification import verification_inputs
    from optim import verify

    v = verification_inputs(result, Path(result.scenario.path))
    certificate = verify(v.H, v.e0, v.K, v.z0, v.alpha, v.rho, v.gamma, v.l, theta=v.theta,
                         theta_hat=v.theta_hat, inputs=v.inputs, mode=v.mode, require_optimal=v.require_optimal)
    checks: dict[str, str] = {}
    for check in certificate.checks:
        status = getattr(check, "status", None) or ("pass" if check.passed else "fail")
        name, n = check.name, 2
        while name in checks:  # keep repeated names apart, in order
            name, n = f"{check.name} ({n})", n + 1
        checks[name] = str(status)
    return {"passed": bool(certificate.passed), "checks": checks}


def _scenario_record(case: Case) -> dict:
    return {"source": case.source, "overrides": case.overrides, "hash": case.scenario_hash,
            "resolved": scenario_fingerprint(case.scenario)}


def error_data(case: Case, kind: str, message: str, detail: str | None = None) -> CaseData:
    """The record of a case that did not produce results."""
    error = {"kind": kind, "message": message}
    if detail:
        error["traceback"] = detail
    return CaseData(case.name, {"status": "error", "scenario": _scenario_record(case), "error": error})


def run_case(case: Case) -> CaseData:
    """Run a case and return its results (or its error) as :class:`CaseData`.

    The record holds no wall time or date, so a case gives the same bytes wherever it runs.
    """
    try:
        result = run_campaign(case.scenario, keep_signals=True)
        certificate = certificate_record(result) if case.verify else None
    except (InputError, SpecError) as exc:
        return error_data(case, "input", str(exc))
    except PlantError as exc:
        return error_data(case, "plant", str(exc))
    except BuildError as exc:
        return error_data(case, "build", str(exc).splitlines()[0])
    except Exception as exc:  # noqa: BLE001 - a bug in one case must not stop the suite; reported as internal
        return error_data(case, "internal", f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=8))
    summary = {k: result.summary[k] for k in SUMMARY_KEYS}
    gains = result.manifest["gains"]
    plant, versions = result.manifest["plant"], result.manifest["versions"]
    record = {"status": "ok", "scenario": _scenario_record(case), "summary": summary,
              "gains": {"gamma": gains["gamma"], "l": gains["l"]}, "certificate": certificate}
    sidecar = {"tool": "smcilc", "versions": {k: versions.get(k) for k in ("smcilc", "fmpy", "numpy", "python")},
               "platform": versions.get("platform"),
               "fmu": {"file": Path(plant["path"]).name, "model_name": plant["model_name"],
                       "fmi_version": plant["fmi_version"], "sha256": plant["sha256"],
                       "restart_method": plant["restart_method"]}}
    return CaseData(case.name, record, result.metrics["rms"].copy(), result.signals["u"][-1].copy(), sidecar)
