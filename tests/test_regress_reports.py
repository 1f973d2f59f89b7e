"""Regression reports: JUnit a CI parses whatever an FMU logs, HTML ratios, history by run id, drift as share."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hostile import scenario_text
from junitparser import Error, JUnitXml
from regress_fixtures import write_suite

from smcilc.cosim.cli import main
from smcilc.cosim.regress.baseline import CaseData
from smcilc.reports.regress_html import figure_case, figure_drift, render_regress_html
from smcilc.reports.regress_junit import junit_timestamp, junit_xml, xml_safe


def test_an_fmu_log_with_control_characters_still_gives_valid_junit(tmp_path, faulty_fmu):
    """The FMU fails with colour codes and control characters in its log: the JUnit file stays valid XML."""
    folder = tmp_path / "suite"
    write_suite(folder, '[[case]]\nscenario = "control.toml"\n')
    (folder / "control.toml").write_text(scenario_text(faulty_fmu, "control", step=2))
    out = tmp_path / "out"
    assert main(["regress", str(folder / "suite.toml"), "--out", str(out), "--quiet"]) == 3
    message = json.loads((out / "regress.json").read_text())["cases"][0]["error"]["message"]
    assert "\x01" in message and "\x1b[31m" in message  # the raw log is kept in the JSON record
    with pytest.raises(ET.ParseError):  # what ElementTree writes for it unescaped is not XML
        ET.fromstring(ET.tostring(ET.Element("error", message=message)))
    suites = list(JUnitXml.fromfile(str(out / "junit.xml")))
    case = next(iter(suites[0]))
    error = next(r for r in case.result if isinstance(r, Error))
    assert "\\x01\\x02\\x0b\\x0c end of log" in error.message and "\\x1b[31mstate diverged" in error.message
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d", suites[0].timestamp)
    page = (out / "index.html").read_text()
    assert "\x01" not in page and "\\x01" in page


def test_xml_safe_and_the_junit_timestamp():
    assert xml_safe("tab\tnewline\nok é \u2603 \U0001f600") == "tab\tnewline\nok é \u2603 \U0001f600"
    assert xml_safe("a\x00b\x08c\x1fd\ufffee\ud800") == "a\\x00b\\x08c\\x1fd\\ufffee\\ud800"
    assert junit_timestamp("2026-03-04T05:06:07+00:00") == "2026-03-04T05:06:07"
    assert junit_timestamp("2026-03-04T05:06:07+02:00") == "2026-03-04T03:06:07"  # in UTC, no offset


def _entry(name: str, verdict: str, comparisons: list[dict], certificate=None) -> dict:
    return {"name": name, "scenario": {"source": "s", "overrides": {}, "hash": "h", "baseline_hash": "h"},
            "verify": certificate is not None, "verdict": verdict, "improved": False, "baseline_updated": False,
            "verdict_before_update": None, "error": None, "comparisons": comparisons,
            "summary": {"final_rms": 1e-9, "trials_to_1pct": 4}, "baseline_summary": {"final_rms": 1e-9},
            "gains": {"gamma": 1.0, "l": None}, "baseline_gains": {"gamma": 1.0, "l": None},
            "certificate": certificate, "plant": None, "fmu": {"file": "p.fmu", "sha256": "a" * 64},
            "baseline_fmu_sha256": "a" * 64, "versions": {}, "platform": "x",
            "tolerances": {"rms_rtol": 0.02, "rms_floor": 1e-9, "rms_atol": 0.0, "u_rtol": 0.01, "gains_rtol": 1e-3,
                           "trials_tol": 1, "plant_rtol": 1e-6}, "expectations": {}}


def _history(shares: list[float], second: int) -> dict:
    return {"run_id": f"20260304T0506{second:02d}Z-abc{second:03d}", "started": f"2026-03-04T05:06:{second:02d}+00:00",
            "suite": "demo", "counts": {"pass": 2}, "exit_status": 0,
            "cases": {"drifting": {"verdict": "pass", "improved": False, "shares": {"rms tube": shares[0]}},
                      "round_off": {"verdict": "pass", "improved": False, "shares": {"rms tube": shares[1]}}}}


def test_history_is_keyed_by_run_id_and_drift_is_a_share_of_the_tolerance():
    history = [_history([0.05 * (i + 1), 1e-9], second=10 * i) for i in range(3)]  # three runs in one minute
    assert figure_drift([_history([1e-6, 1e-9], 0)]) is None  # round-off far inside every tolerance: no drift
    fig = figure_drift(history)
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels == ["20260304T050600Z-abc000", "20260304T050610Z-abc010", "20260304T050620Z-abc020"]
    assert [line.get_label() for line in fig.axes[0].get_lines()][:1] == ["drifting"]  # round_off is not drawn
    record = {"suite": {"name": "demo", "description": ""}, "baseline": "b", "selection": None,
              "update_baseline": None, "baseline_rewritten": [], "counts": {"pass": 1, "fail": 1}, "improved": [],
              "exit_status": 1, "missing": [], "cases": [
                  _entry("drifting", "pass", []),
                  _entry("round_off", "fail", [], {"passed": False, "failed_answers": ["converges: no"],
                                                   "failed": ["Theorem 1"]})]}
    page = render_regress_html(record, {"started": "2026-03-04T05:06:20+00:00", "cases": {}}, history, {})
    assert all(f">{run['run_id']}</th>" in page for run in history)
    assert "fail: converges: no" in page and "share of its tolerance" in page


def test_case_figure_draws_ratios_inside_their_tolerances():
    rms = 0.5 * 0.6 ** np.arange(30)
    markov = 0.03 * 0.8 ** np.arange(12)
    record = {"plant": {"structure": "toeplitz", "noise": 0.0}}
    base = CaseData("c", record, rms, np.sin(np.linspace(0, 3, 12)), {}, markov)
    cur = CaseData("c", record, rms * 1.01, np.sin(np.linspace(0, 3, 12)) * 1.002, {}, markov * (1 + 3e-6))
    fig = figure_case(cur, base, _entry("c", "fail", [])["tolerances"], "c")
    rms_ax, u_ax, plant_ax = fig.axes
    assert rms_ax.get_yscale() == "log" and np.allclose(rms_ax.get_lines()[1].get_ydata(), 1.01, rtol=1e-12)
    lo, hi = rms_ax.get_ylim()
    assert lo < 1 / 1.02 and hi > 1.02  # the tube is on the scale, not lost beside the curves
    u = np.sin(np.linspace(0, 3, 12))
    assert np.max(np.abs(u_ax.get_lines()[1].get_ydata())) == pytest.approx(0.002 * np.max(u) / np.ptp(u), rel=1e-9)
    assert plant_ax.get_ylim()[1] >= 3e-6 and "outside" in plant_ax.get_legend_handles_labels()[1][-1]


def test_junit_names_the_run_and_a_stale_case_is_a_failure():
    record = {"suite": {"name": "demo", "file": "s.toml", "description": ""}, "baseline": "b", "selection": None,
              "update_baseline": "changed", "baseline_rewritten": ["a"], "counts": {"stale": 1}, "improved": [],
              "exit_status": 1, "missing": [],
              "cases": [_entry("a", "stale", [{"name": "scenario", "kind": "baseline", "passed": False,
                                               "detail": "trials: 1 -> 2", "direction": None, "share": None}])]}
    text = junit_xml(record, {"started": "2026-03-04T05:06:07+00:00", "run_id": "20260304T050607Z-1", "cases": {}})
    root = ET.fromstring(text)
    suite = root.find("testsuite")
    props = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert suite.get("timestamp") == "2026-03-04T05:06:07" and suite.get("hostname")
    assert props["run_id"] == "20260304T050607Z-1" and props["baseline_rewritten"] == "a"
    assert root.find(".//testcase/failure").get("type") == "stale-baseline"
