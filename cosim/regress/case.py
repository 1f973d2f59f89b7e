"""Run one case: the campaign on its FMU and, where the case asks, the verification of its gains.

This is the task the engine fans out (serially or on Dask workers).  It never raises for a failing plant
or bad plant input: the case becomes an error record (``kind`` input, plant, build or internal, and a
one-line message) and the other cases go on.

Verification composes the campaign with :func:`smcilc.optim.verify` exactly as ``smcilc verify`` does; this
module is therefore, beside the CLI, the one place in ``cosim`` allowed to import ``optim`` (lazily, only
when a case verifies; see the import rules in docs/development.md).
"""

from __future__ import annotations

import dataclasses
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smcilc.cosim.campaign import CampaignResult, run_campaign
from smcilc.cosim.errors import InputError, PlantError
from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.regress.baseline import CaseData
from smcilc.cosim.regress.fingerprint import plant_fingerprint
from smcilc.cosim.regress.suite import Case
from smcilc.cosim.result_layout import output_rms_column
from smcilc.cosim.scenario import Scenario
from smcilc.fmus.build import BuildError
from smcilc.fmus.spec import SpecError

if TYPE_CHECKING:
    from smcilc.optim import Certificate, VerificationData

SUMMARY_KEYS = ("initial_rms", "final_rms", "min_rms", "trials_to_10pct", "trials_to_1pct", "trials_run",
                "diverged_at")


def certify(result: CampaignResult) -> tuple[Certificate, VerificationData, str]:
    """Verify a campaign's gains: the one composition of a campaign with its verification.

    ``smcilc verify`` (:func:`smcilc.cosim.api.verify`) and a regression case with ``verify = true`` both
    call it.  The campaign must have kept its signals.

    Returns
    -------
    tuple
        The certificate, the data it was computed from and how theta was obtained (a note for the report).
    """
    from smcilc.cosim.verification import verification_data
    from smcilc.optim import VerificationData, verify

    kwargs, theta_note = verification_data(result, Path(result.scenario.path))
    data = VerificationData(**kwargs)
    return verify(data, result.scenario.verify.require), data, theta_note


def certificate_record(result: CampaignResult) -> dict:
    """Verify a campaign's gains (:func:`certify`): the verdict, the answers (those required that are not
    ``yes`` as ``failed_answers``, ``"name: answer"``) and every check's status by name."""
    certificate, _, _ = certify(result)
    checks = {check.name: check.status for check in certificate.checks}  # names are unique in a certificate
    answers = {name: a["answer"] for name, a in certificate.answers.items() if name != "transient_growth"}
    return {"passed": bool(certificate.passed), "answers": answers, "failed_answers": certificate.failures(),
            "checks": checks}


def scenario_record(case: Case) -> dict:
    """How a case's record names its scenario: source, overrides, and its identity (``hash``: the digest,
    ``resolved``: the keys, :func:`smcilc.cosim.identity.campaign_identity`)."""
    return {"source": case.source, "overrides": case.overrides, "hash": case.identity.digest,
            "resolved": case.identity.keys}


def error_data(name: str, scenario: dict, kind: str, message: str, detail: str | None = None) -> CaseData:
    """The record of a case that did not produce results (``kind``: input, plant, build, internal, ...)."""
    error = {"kind": kind, "message": message}
    if detail:
        error["traceback"] = detail
    return CaseData(name, {"status": "error", "scenario": scenario, "error": error})


def run_scenario(name: str, scenario: Scenario, verify: bool, scenario_record: dict,
                 in_process: bool = False) -> CaseData:
    """Run a scenario (and verify its gains when asked); results or the error as :class:`CaseData`.

    The FMU runs in its own worker process (a crash is a ``plant`` error) unless ``in_process`` (debugging:
    a crash then ends the process running the case, i.e. the Dask worker, and the case is ``worker_lost``).
    The record holds no wall time or date, so a scenario gives the same bytes wherever it runs.
    """
    try:
        result = run_campaign(scenario, keep_signals=True, in_process=in_process)
        certificate = certificate_record(result) if verify else None
    except (InputError, SpecError) as exc:
        return error_data(name, scenario_record, "input", str(exc))
    except PlantError as exc:
        return error_data(name, scenario_record, "plant", str(exc))
    except BuildError as exc:
        return error_data(name, scenario_record, "build", str(exc).splitlines()[0])
    except Exception as exc:  # noqa: BLE001 - a bug in one case must not stop the suite; reported as internal
        return error_data(name, scenario_record, "internal", f"{type(exc).__name__}: {exc}",
                          traceback.format_exc(limit=8))
    summary = {k: result.summary[k] for k in SUMMARY_KEYS}
    gains = result.manifest["gains"]
    plant, versions = result.manifest["plant"], result.manifest["versions"]
    fingerprint, plant_values = plant_fingerprint(result.identification)
    record = {"status": "ok", "scenario": scenario_record, "summary": summary, "plant": fingerprint,
              "gains": {"gamma": gains["gamma"], "l": gains["l"]}, "certificate": certificate}
    if gains.get("constraints"):  # constrained ILC: the bounds its learned input's active set is compared against
        record["bounds"] = gains["constraints"]
    sidecar = {"tool": "smcilc", "versions": {k: versions.get(k) for k in ("smcilc", "fmpy", "numpy", "python")},
               "platform": versions.get("platform"),
               "fmu": {"file": Path(plant["path"]).name, "model_name": plant["model_name"],
                       "fmi_version": plant["fmi_version"], "sha256": plant["sha256"],
                       "restart_method": plant["restart_method"]}}
    outputs = result.scenario.plant.outputs if result.scenario.plant.mimo else ()
    if outputs:
        record["channels"] = {"inputs": list(result.scenario.plant.inputs), "outputs": list(outputs)}
    per_output = np.column_stack([result.metrics[output_rms_column(i)] for i in range(len(outputs))]) if outputs \
        else np.zeros((result.metrics["rms"].size, 0))
    return CaseData(name, record, result.metrics["rms"].copy(), result.signals["u"][-1].copy(), sidecar,
                    plant=plant_values, channel_rms=per_output)


def run_case(case: Case, shipped: list | None = None) -> CaseData:
    """Run a suite case (the engine's task): :func:`run_scenario` with the case's scenario record.

    ``shipped``: the case's files as sent to a cluster worker (``[(Bundle, {name: bytes}), ...]``,
    :mod:`smcilc.cosim.regress.shipping`); they are stored in (or found in) this worker's cache and the case
    runs on them.  A file that arrives corrupted makes the case an error of kind ``shipping``.  The sidecar of
    a case that ran records what ran: the code (``versions.smcilc``, from the campaign), the FMU, and
    ``ran.identity``, the campaign identity as resolved here.
    """
    scenario = case.scenario
    if shipped is not None:
        from smcilc.cosim.regress.shipping import ShippingError, materialize

        named = {"source": case.source, "overrides": case.overrides, "hash": case.identity.digest}
        try:
            localized, scenario = materialize(scenario, shipped)
            case = dataclasses.replace(case, scenario=localized)  # reads the copies: names and content as sent
        except ShippingError as exc:
            return error_data(case.name, named, "shipping", str(exc))
        except (SpecError, BuildError) as exc:
            return error_data(case.name, named, "build", str(exc).splitlines()[0])
    data = run_scenario(case.name, scenario, case.verify, scenario_record(case), case.in_process)
    if data.ok:  # the identity as this worker resolves it, for the client's skew check (smcilc.cosim.regress.skew)
        data.sidecar["ran"] = {"identity": campaign_identity(case.scenario).digest}
    return data
