"""`smcilc verify`: certificate and report from a co-simulated scenario."""

from __future__ import annotations

import json

import numpy as np

from cosim.cli import main
from cosim.scenario import bundled_scenarios
from optim import Certificate


def _checks(path):
    return {c["name"]: c for c in json.loads(path.read_text())["checks"]}


def test_verify_writes_certificate_and_report(tmp_path, capsys):
    status = main(["verify", "gantry_nominal_smc", "--out", str(tmp_path), "--quiet"])
    out = capsys.readouterr().out
    cert = Certificate.from_json((tmp_path / "certificate.json").read_text())
    assert status == (0 if cert.passed else 1)
    assert "certificate" in out and "report" in out
    checks = _checks(tmp_path / "certificate.json")
    # the designed gamma* lies inside Theorem 1's interval (0, 2/h0); the bound (19) check reports that
    # ||I - gamma H|| >= 1 for every gamma on this non-normal H, which is why the certificate fails
    assert checks["spectral radius 0 < rho(I - gamma H) < 1"]["passed"]
    assert not checks["bound (19) finite: ||I - gamma H||_2 < 1"]["passed"] and status == 1
    for c in checks.values():
        assert {"name", "equation", "values", "tolerance", "passed"} <= set(c)
    hashes = json.loads((tmp_path / "certificate.json").read_text())["inputs"]["hashes"]
    assert len(hashes["fmu_sha256"]) == 64 and len(hashes["scenario_sha256"]) == 64
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "http://" not in html and "https://" not in html


def test_gain_outside_theorem1_interval_fails(tmp_path):
    text = bundled_scenarios()["gantry_nominal_smc"].read_text().replace('gamma = "auto"', "gamma = 9000.0")
    path = tmp_path / "big_gain.toml"
    path.write_text(text.replace('name = "gantry_nominal_smc"', 'name = "big_gain"'))
    assert main(["verify", str(path), "--out", str(tmp_path / "v"), "--quiet"]) == 1
    checks = _checks(tmp_path / "v" / "certificate.json")
    assert not checks["spectral radius 0 < rho(I - gamma H) < 1"]["passed"]
    assert not checks["gains used equal the predicted-RMS optimum"]["passed"]


def test_verify_with_observer_reports_paper_sign_and_lemma1(tmp_path):
    main(["verify", "gantry_disturbed_smc", "--out", str(tmp_path), "--quiet"])
    checks = _checks(tmp_path / "certificate.json")
    sign = checks["paper l* vs law-consistent l*"]
    assert not sign["passed"]  # the printed (32) gives l* with the opposite sign: a reported discrepancy
    assert np.isclose(sign["values"]["l_paper_printed"], -sign["values"]["l_law_optimum"], rtol=1e-9)
    assert any("Lemma 1" in c["equation"] or "(12)" in c["equation"] for c in checks.values())


def test_verify_bad_input_exits_2(tmp_path, capsys):
    assert main(["verify", "gantry_nominal_norm_optimal", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "law.kind" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert main(["verify", str(tmp_path / "missing.toml"), "--quiet"]) == 2
