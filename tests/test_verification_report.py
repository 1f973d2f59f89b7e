"""Tests of the HTML verification report (smcilc.reports.verification_report)."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest
from lifted_campaign import data_kwargs, gantry_H, gantry_reference, simulate, toeplitz_lower
from markupsafe import escape
from matplotlib.figure import Figure

from smcilc.optim import Certificate, PredictedRmsProblem, VerificationData, closed_form_gains, verify
from smcilc.optim.problem import law_coefficient
from smcilc.reports.verification_report import (
    figure_delta_v,
    figure_lemma1,
    figure_objective,
    figure_png,
    figure_spectral,
    figure_transient,
    render_report,
    write_report,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
IMG_RE = re.compile(r'<img\b[^>]*\bsrc="([^"]*)"')
DATA_RE = re.compile(r"data:image/png;base64,([A-Za-z0-9+/=]+)")
H8 = toeplitz_lower([1.0, 0.2, 0.04, 0.008, 0.0, 0.0, 0.0, 0.0])
Y8 = np.sin(np.linspace(0.3, 2.5, 8))


@pytest.fixture(scope="module")
def observer_case():
    rng = np.random.default_rng(3)
    omega = 0.05 * np.cumsum(rng.uniform(-1, 1, (21, 8)), axis=0)
    sim = simulate(H8, Y8, trials=20, K=0.2, z0=0.2 * (Y8 - omega[0]) - 0.3 * rng.normal(size=8), l="auto",
                   omega=omega)
    data = VerificationData(**data_kwargs(sim, H8, scenario="random <Toeplitz> & observer"))
    return verify(data), data


@pytest.fixture(scope="module")
def gantry_case():
    sim = simulate(gantry_H(), gantry_reference(), trials=100)
    data = VerificationData(**data_kwargs(sim, gantry_H(), scenario="gantry"))
    return verify(data), data


def assert_self_contained(page: str, min_images: int) -> None:
    assert page.startswith("<!DOCTYPE html>")
    assert page.count("<html") == 1 and page.count("</html>") == 1
    srcs = IMG_RE.findall(page)
    assert len(srcs) >= min_images
    for src in srcs:
        assert base64.b64decode(src.split(",", 1)[1], validate=True).startswith(PNG_MAGIC)
    text = DATA_RE.sub("data:image/png;base64,", page).lower()
    assert "http" not in text and "<script" not in text and "<link" not in text and "href=" not in text


def banner_answers(page: str) -> dict[str, str]:
    return dict(re.findall(r'data-answer="(\w+)" data-value="([\w/]+)"', page))


def test_banner_states_the_answers_not_a_bare_fail(gantry_case, tmp_path):
    cert, data = gantry_case
    page = render_report(Certificate.from_json(cert.to_json()), data, title="Gantry <nominal>")
    assert_self_contained(page, min_images=4)
    answers = banner_answers(page)
    assert answers["converges"] == "yes" and answers["monotone"] == "no" and answers["paper_conditions"] == "no"
    assert 'id="verdict" data-passed="true"' in page and "PASS: every required answer is yes" in page
    growth = cert.answers["transient_growth"]
    assert f"max_k ||(I - gamma H)^k||_2 = {growth['factor']:.4g} at trial {growth['trial']}" in page
    assert "<title>Gantry &lt;nominal&gt;</title>" in page
    for check in cert.checks:
        assert escape(check.name) in page
    # not-applicable checks are shown as such, never as passed
    na = re.findall(r'data-check="([^"]+)" data-status="not_applicable"', page)
    assert escape("observer gains |1 - k_i| < 1") in na
    out = write_report(tmp_path / "sub" / "report.html", page)
    assert out.read_text(encoding="utf-8") == page and [p.name for p in out.parent.iterdir()] == ["report.html"]


def test_observer_report_has_lemma1_figure_and_paper_finding(observer_case):
    cert, data = observer_case
    page = render_report(cert, data)
    assert_self_contained(page, min_images=5)
    assert "finding about the paper" in page
    assert "random &lt;Toeplitz&gt; &amp; observer" in page
    rows = re.findall(r'data-status="(pass|fail|not_applicable)"', page)
    order = {"fail": 0, "pass": 1, "not_applicable": 2}
    assert [order[r] for r in rows] == sorted(order[r] for r in rows)


def test_failing_design_shows_fail_banner(gantry_case):
    _, data = gantry_case
    bad = VerificationData(**{**data.scalars(), **data.arrays(), "gamma": 3.0 / data.H[0, 0], "design_law": None})
    cert = verify(bad)
    page = render_report(cert, bad)
    assert 'data-passed="false"' in page and banner_answers(page)["converges"] == "no"
    assert "unbounded" in page


def test_mismatched_data_are_refused(observer_case):
    cert, data = observer_case
    other = VerificationData(**{**data.scalars(), **data.arrays(), "e0": data.e0 + 1e-9, "e": None, "u": None})
    with pytest.raises(ValueError, match="do not match"):
        render_report(cert, other)


def test_figure_functions_return_figures(observer_case, gantry_case):
    _, d = observer_case
    prob = PredictedRmsProblem(d.H, d.e0, alpha=0.5, K=d.K, z0=d.z0)
    sol = prob.solve()
    cf = closed_form_gains(d.H, d.e0, d.theta_hat0, law_coefficient(d.e0, "smc", 0.5))
    _, g = gantry_case
    one = PredictedRmsProblem(g.H, g.e0, alpha=0.5)
    one_cf = closed_form_gains(g.H, g.e0, np.zeros(11), law_coefficient(g.e0, "smc", 0.5))
    figs = [figure_objective(prob, cf, sol, d.gamma, d.l), figure_objective(one, one_cf, one.solve(), g.gamma),
            figure_delta_v(prob, d.gamma, d.l), figure_spectral(g.H, g.gamma),
            figure_transient(g.H, g.gamma, g.e, g.linear_from, 11), figure_lemma1(d.theta, d.theta_hat, d.K)]
    assert all(isinstance(f, Figure) for f in figs)
    assert figure_png(figs[-1]).startswith(PNG_MAGIC)
    assert len(figs[4].axes[0].lines) == 4  # growth, co-simulated error, 1, peak
