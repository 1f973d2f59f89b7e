"""`smcilc verify`: certificate, answers, exit codes, recheck, from co-simulated scenarios."""

from __future__ import annotations

import json

import numpy as np

from smcilc.cosim.api import verify
from smcilc.cosim.cli import main
from smcilc.cosim.scenario import bundled_scenarios
from smcilc.cosim.version import code_version

GANTRY = bundled_scenarios()["gantry_nominal_smc"].read_text()


def cert_json(path):
    return json.loads((path / "certificate.json").read_text())


def checks(d):
    return {c["name"]: c for c in d["checks"]}


def scenario(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "gantry_nominal_smc"', f'name = "{name}"').replace("trials = 500",
                                                                                          "trials = 100"))
    return path


def test_gantry_nominal_converges_not_monotone_and_exits_0(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["verify", str(scenario(tmp_path, "gn", GANTRY)), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "transient growth: max_k ||(I - gamma H)^k||_2 = 5.564 at trial 11" in text
    d = cert_json(out)
    answers = {k: v["answer"] for k, v in d["answers"].items() if k != "transient_growth"}
    assert answers["converges"] == "yes" and answers["monotone"] == "no" and answers["optimal"] == "yes"
    assert answers["well_posed"] == "yes" and answers["cosim_consistent"] == "yes" and d["passed"] is True
    assert answers["learns"] == "yes" and d["law"]["trial_map"]["form"] == "filter"
    assert d["law"]["trial_map"]["nonlinear"]
    assert d["answers"]["transient_growth"]["trial"] == 11 and d["answers"]["transient_growth"]["exact"]
    assert d["cosim"]["trials"] == 100 and d["cosim"]["diverged_at"] is None
    assert len(d["inputs"]["hashes"]["fmu_sha256"]) == 64 and "K" not in d["inputs"]["arrays"]
    assert d["inputs"]["versions"]["smcilc"] == code_version()  # the code that made the certificate
    assert {c["status"] for c in d["checks"]} <= {"pass", "fail", "not_applicable"}
    assert sorted(p.name for p in out.iterdir()) == ["arrays.npz", "certificate.json", "manifest.json", "report.html"]
    # recheck reproduces it without the FMU; an edited array and an edited status are caught
    assert main(["verify", "--recheck", str(out / "certificate.json")]) == 0
    assert "every status and answer reproduced" in capsys.readouterr().out
    arrays = dict(np.load(out / "arrays.npz"))
    arrays["e"][3, 4] += 1e-12
    np.savez(out / "arrays.npz", **arrays)
    assert main(["verify", "--recheck", str(out / "certificate.json")]) == 1
    assert "array 'e' was edited" in capsys.readouterr().out


def test_recheck_catches_an_edited_verdict(tmp_path, capsys):
    out = tmp_path / "v"
    main(["verify", str(scenario(tmp_path, "gn", GANTRY)), "--out", str(out), "--quiet"])
    d = cert_json(out)
    for c in d["checks"]:
        if c["name"].startswith("monotone"):
            c["status"] = "pass"
    (out / "certificate.json").write_text(json.dumps(d))
    capsys.readouterr()
    assert main(["verify", "--recheck", str(out / "certificate.json")]) == 1
    assert "NOT REPRODUCED: check 'monotone" in capsys.readouterr().out
    assert main(["verify", "--recheck", str(tmp_path / "none" / "certificate.json")]) == 2


def certify(scenario):
    """``smcilc verify``'s certificate as certificate.json holds it, and its exit status, without the report and
    the worker process (the certificate is what these tests check; the command's own path is tested above)."""
    certificate = verify(scenario, in_process=True)
    return json.loads(certificate.to_json()), 0 if certificate.passed else 1


def test_gain_outside_theorem1_interval_answers_no_and_exits_1(tmp_path):
    path = scenario(tmp_path, "big_gain", GANTRY.replace('gamma = "auto"', "gamma = 9000.0"))
    d, status = certify(path)
    assert status == 1
    assert d["answers"]["converges"]["answer"] == "no" and d["answers"]["optimal"]["answer"] == "no"
    assert d["answers"]["transient_growth"]["factor"] == "inf" and d["passed"] is False


def test_require_table_sets_the_exit_code(tmp_path, capsys):
    monotone = scenario(tmp_path, "need_monotone", GANTRY + '\n[verify]\nrequire = ["monotone"]\n')
    assert main(["verify", str(monotone), "--out", str(tmp_path / "m"), "--quiet"]) == 1
    assert cert_json(tmp_path / "m")["required"] == ["monotone"]
    bad = scenario(tmp_path, "bad_require", GANTRY + '\n[verify]\nrequire = ["fast"]\n')
    assert main(["verify", str(bad), "--out", str(tmp_path / "b"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "verify.require" in err and "'fast'" in err and not (tmp_path / "b").exists()


def test_injection_disturbed_design_is_ill_posed():
    d, status = certify("injection_disturbed_smc")
    assert status == 1
    well = checks(d)["design well-posed"]
    assert well["status"] == "fail" and well["values"]["cos2_ab"] > 0.999
    assert d["answers"]["well_posed"]["answer"] == "no"
    assert checks(d)["observer: Lemma 1 recursion on the co-simulated estimates"]["status"] == "pass"
    assert checks(d)["paper (32) as printed: l* = Pi2/Pi vs the law's optimum"]["status"] == "fail"


def test_norm_optimal_is_certified_from_its_trial_map(tmp_path, capsys):
    # verify refused this law before issue 18 ("applies the paper's theorems to the gamma-laws")
    assert main(["verify", "gantry_nominal_norm_optimal", "--out", str(tmp_path / "n"), "--quiet"]) == 0
    d = cert_json(tmp_path / "n")
    assert d["required"] == ["converges", "learns", "well_posed", "cosim_consistent"]  # no gain optimum
    answers = {k: v["answer"] for k, v in d["answers"].items() if k != "transient_growth"}
    assert answers["optimal"] == "n/a" and answers["converges"] == answers["monotone"] == answers["learns"] == "yes"
    assert d["law"]["trial_map"] == {"form": "norm_optimal", "q_weight": 1.0, "r_weight": 1e-07, "s_weight": 0.0}
    assert "(norm_optimal)" in capsys.readouterr().out


def test_verify_bad_input_exits_2(tmp_path, capsys):
    bad = scenario(tmp_path, "bad_tolerance", GANTRY + '\n[verify]\ntolerance = -1.0\n')
    assert main(["verify", str(bad), "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "verify.tolerance" in err and "-1.0" in err and not (tmp_path / "x").exists()
    assert main(["verify", str(tmp_path / "missing.toml"), "--quiet"]) == 2
    assert main(["verify", "--quiet"]) == 2
