"""The certificate and manifest JSON Schemas (package data) hold for the files the tool writes, and refuse wrong ones.

Files validated: a campaign's manifest (with an export recorded in it), a metrics-only campaign's, a verification's
manifest and certificate (here), and the manifests of failed campaigns (the hostile corpus, tests/test_hostile.py).
"""

from __future__ import annotations

import copy
import json

import pytest
from json_schemas import SCHEMAS, check_file, problems

import smcilc
from smcilc.cosim.io import CERTIFICATE_FORMAT


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A short verified campaign with an export, and a metrics-only campaign: the files as smcilc writes them."""
    root = tmp_path_factory.mktemp("schemas")
    scenario = smcilc.load_scenario("gantry_disturbed_smc", {"trials": 4})
    campaign = smcilc.run_campaign(scenario, out=root / "run", in_process=True)
    smcilc.verify(campaign, out=root / "verification")
    from smcilc.cosim.export import export

    export(root / "run", "csv")
    smcilc.run_campaign(smcilc.load_scenario("injection_nominal_p", {"trials": 2}), out=root / "metrics",
                        keep_signals=False, in_process=True)
    return root


def test_the_schemas_are_package_data_and_name_the_current_format():
    from json_schemas import validator

    for name in SCHEMAS:
        assert validator(name).schema["$schema"].endswith("2020-12/schema")
    assert validator("certificate").schema["properties"]["format_version"] == {
        "const": CERTIFICATE_FORMAT, "description": "smcilc.cosim.io.CERTIFICATE_FORMAT; a reader refuses another"}


def test_every_file_written_conforms(written):
    manifest = json.loads((written / "run" / "manifest.json").read_text())
    assert "feedforward.csv" in manifest["exports"] and manifest["status"] == "completed"
    for folder in ("run", "metrics", "verification"):
        check_file(written / folder / "manifest.json", "manifest")
    check_file(written / "verification" / "certificate.json", "certificate")


def _broken(document: dict, path: tuple, value) -> dict:
    out = copy.deepcopy(document)
    target = out
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return out


@pytest.mark.parametrize("path, value, where", [
    (("format_version",), 99, "format_version"),
    (("answers", "converges", "answer"), "maybe", "answers/converges/answer"),
    (("checks", 0, "status"), "passed", "checks/0/status"),
    (("inputs", "arrays_file"), "../arrays.npz", "inputs/arrays_file"),
    (("law", "trial_map"), KeyError, "law"),
    (("inputs", "inputs_sha256"), "not-a-digest", "inputs/inputs_sha256"),
    (("cosim", "rms", 0), None, "cosim/rms/0"),
    (("passed",), KeyError, "(top)"),
    (("unexpected",), 1, "(top)"),
])
def test_a_wrong_certificate_is_refused_where_it_is_wrong(written, path, value, where):
    document = json.loads((written / "verification" / "certificate.json").read_text())
    assert problems(document, "certificate") == []
    found = problems(_broken(document, path, value), "certificate")
    assert found and all(p.startswith(where + ":") for p in found), found


@pytest.mark.parametrize("folder, path, value, where", [
    ("run", ("status",), "done", "status"),
    ("run", ("files", "metrics.csv", "sha256"), "ABC", "files/metrics.csv/sha256"),
    ("run", ("files", "../metrics.csv"), {"bytes": 1, "sha256": "0" * 64}, "files"),
    ("run", ("summary", "final_rms"), "small", "summary/final_rms"),
    ("run", ("failed_at",), {"stage": "trial"}, "failed_at"),
    ("run", ("versions", "smcilc"), KeyError, "versions"),
    ("metrics", ("plant", "kind"), "co-simulation", "plant"),
    ("verification", ("status",), "failed", "status"),
    ("verification", ("passed",), KeyError, "(top)"),
])
def test_a_wrong_manifest_is_refused_where_it_is_wrong(written, folder, path, value, where):
    document = json.loads((written / folder / "manifest.json").read_text())
    found = problems(_broken(document, path, value), "manifest")
    assert found and all(p.startswith(where + ":") for p in found), found
