"""Tests of the HTML verification report (reports.verification_report)."""

from __future__ import annotations

import base64
import html
import re

import numpy as np
import pytest
from matplotlib.figure import Figure

from optim import Certificate, PredictedRmsProblem, verify
from reports.verification_report import (
    PAPER_L_SIGN_CHECK,
    figure_delta_v,
    figure_lemma1,
    figure_objective,
    figure_png,
    figure_spectral,
    render_report,
    write_report,
)

N = 8
ALPHA = 0.5
K_GAIN = 0.2
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
IMG_RE = re.compile(r'<img\b[^>]*\bsrc="([^"]*)"')
DATA_RE = re.compile(r"data:image/png;base64,([A-Za-z0-9+/=]+)")


def lower_toeplitz(markov: np.ndarray) -> np.ndarray:
    """Lifted lower-triangular Toeplitz matrix from Markov parameters."""
    n = markov.size
    H = np.zeros((n, n))
    for i in range(n):
        H[i, : i + 1] = markov[i::-1]
    return H


def observer_estimates(theta: np.ndarray, K: float, theta_hat0: np.ndarray) -> np.ndarray:
    """theta_hat_(k+1) = (1 - K) theta_hat_k + K theta_k, the observer (9) rewritten."""
    out = np.empty_like(theta)
    out[0] = theta_hat0
    for k in range(theta.shape[0] - 1):
        out[k + 1] = (1.0 - K) * out[k] + K * theta[k]
    return out


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(2024)
    markov = 0.1 * rng.normal(size=N)
    markov[0] = rng.uniform(0.5, 1.5)  # h0 > 0
    H = lower_toeplitz(markov)
    e0 = rng.normal(size=N)
    return H, e0


@pytest.fixture(scope="module")
def observer_case(data):
    """Observer with z0 = 0 (theta_hat0 = K e0), two gains, campaign data for Lemma 1."""
    H, e0 = data
    z0 = np.zeros(N)
    sol = PredictedRmsProblem(H, e0, K_GAIN, z0, ALPHA).solve()
    rng = np.random.default_rng(7)
    trials = 25
    theta = 0.5 + 0.1 * np.cumsum(rng.uniform(-1.0, 1.0, size=(trials, N)), axis=0)
    theta_hat = observer_estimates(theta, K_GAIN, K_GAIN * e0 - z0)
    args = dict(H=H, e0=e0, K=K_GAIN, z0=z0, alpha=ALPHA, rho=None, gamma_used=sol.gamma, l_used=sol.l,
                theta=theta, theta_hat=theta_hat)
    cert = verify(**args, inputs={"scenario": "random <Toeplitz> & observer"})
    return cert, args


@pytest.fixture(scope="module")
def one_gain_case(data):
    """No observer estimate: z0 = K e0 gives theta_hat0 = 0 and the one-gain problem."""
    H, e0 = data
    z0 = K_GAIN * e0
    sol = PredictedRmsProblem(H, e0, K_GAIN, z0, ALPHA).solve()
    args = dict(H=H, e0=e0, K=K_GAIN, z0=z0, alpha=ALPHA, rho=None, gamma_used=sol.gamma, l_used=None)
    cert = verify(**args, inputs={"scenario": "nominal one gain"})
    return cert, args


def strip_images(text: str) -> str:
    return DATA_RE.sub("data:image/png;base64,", text)


def assert_self_contained(page: str, min_images: int) -> None:
    assert page.startswith("<!DOCTYPE html>")
    assert page.count("<html") == 1 and page.count("</html>") == 1
    assert page.count("<body") == 1 and page.count("</body>") == 1
    srcs = IMG_RE.findall(page)
    assert len(srcs) >= min_images
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1], validate=True).startswith(PNG_MAGIC)
    text = strip_images(page).lower()
    assert "http" not in text
    assert "<script" not in text and "<link" not in text and "href=" not in text


def verdict(page: str) -> str:
    m = re.search(r'<div class="banner (pass|fail)" id="verdict" data-passed="(true|false)">(PASS|FAIL)', page)
    assert m is not None
    cls, flag, word = m.groups()
    assert cls == word.lower() and flag == ("true" if word == "PASS" else "false")
    return word


def test_observer_report_is_self_contained_and_complete(observer_case, tmp_path):
    cert, args = observer_case
    # render from the JSON round trip: a report needs only the stored certificate and the arrays
    page = render_report(Certificate.from_json(cert.to_json()), **args)
    assert_self_contained(page, min_images=4)
    for check in cert.checks:
        assert html.escape(check.name, quote=True) in page
    assert verdict(page) == ("PASS" if cert.passed else "FAIL")
    # the law-consistent gains make only the printed-l* check fail (an honest paper finding)
    sign = next(c for c in cert.checks if c.name == PAPER_L_SIGN_CHECK)
    assert not sign.passed and not cert.passed
    assert verdict(page) == "FAIL"
    assert "paper discrepancy" in page and "honest discrepancy" in page
    # failing checks are listed first
    rows = re.findall(r'<tr class="(pass|fail|paper)" data-check=', page)
    n_fail = len(cert.failures())
    assert len(rows) == len(cert.checks)
    assert all(r != "pass" for r in rows[:n_fail]) and all(r == "pass" for r in rows[n_fail:])
    # text is escaped, not injected
    assert "random &lt;Toeplitz&gt; &amp; observer" in page
    out = write_report(tmp_path / "sub" / "report.html", page)
    assert out.read_text(encoding="utf-8") == page
    assert [p.name for p in out.parent.iterdir()] == ["report.html"]


def test_one_gain_report_renders(one_gain_case):
    cert, args = one_gain_case
    page = render_report(cert, **args, title="Nominal <one gain>")
    assert_self_contained(page, min_images=3)
    assert len(IMG_RE.findall(page)) == 3  # no Lemma 1 figure without campaign data
    assert "<title>Nominal &lt;one gain&gt;</title>" in page
    for check in cert.checks:
        assert html.escape(check.name, quote=True) in page
    assert verdict(page) == ("PASS" if cert.passed else "FAIL")
    assert cert.passed, [c.detail for c in cert.failures()]
    assert verdict(page) == "PASS"


def test_failing_gain_in_boundary_layer_mode(one_gain_case):
    _, args = one_gain_case
    bad_gamma = 3.0 / args["H"][0, 0]  # outside the Theorem 1 interval (0, 2/h0)
    bad_args = {**args, "gamma_used": bad_gamma, "rho": 0.5}
    bad = verify(**bad_args, require_optimal=False)
    assert bad.inputs.mode == "boundary_layer" and not bad.passed
    page = render_report(bad, **bad_args)
    assert_self_contained(page, min_images=3)
    assert verdict(page) == "FAIL"
    assert "samples in the boundary layer" in page
    assert 'class="fail" data-check="spectral radius 0 &lt; rho(I - gamma H) &lt; 1"' in page


def test_mismatched_data_are_refused(observer_case):
    cert, args = observer_case
    with pytest.raises(ValueError, match="hash of e0"):
        render_report(cert, **{**args, "e0": args["e0"] + 1e-9})
    with pytest.raises(ValueError, match="gamma_used"):
        render_report(cert, **{**args, "gamma_used": args["gamma_used"] * 1.01})
    with pytest.raises(ValueError, match="theta"):
        render_report(cert, **{**args, "theta": None, "theta_hat": None})


def test_figure_functions_return_figures(observer_case, one_gain_case):
    _, a = observer_case
    _, b = one_gain_case
    two = PredictedRmsProblem(a["H"], a["e0"], a["K"], a["z0"], a["alpha"])
    one = PredictedRmsProblem(b["H"], b["e0"], b["K"], b["z0"], b["alpha"])
    figs = [
        figure_objective(two, a["gamma_used"], a["l_used"]),
        figure_objective(one, b["gamma_used"]),
        figure_delta_v(two, a["gamma_used"], a["l_used"]),
        figure_delta_v(one, b["gamma_used"]),
        figure_spectral(a["H"], a["gamma_used"]),
        figure_lemma1(a["theta"], a["theta_hat"], a["K"]),
    ]
    assert all(isinstance(fig, Figure) for fig in figs)
    assert figure_png(figs[-1]).startswith(PNG_MAGIC)
    contour = figs[0].axes[0]
    assert len(contour.collections) >= 5  # filled contours, lines, optima markers
    assert len(figs[1].axes[0].lines) == 1 and len(figs[1].axes[0].collections) == 4


def test_write_report_replaces_atomically(tmp_path):
    target = tmp_path / "r.html"
    write_report(target, "<!DOCTYPE html><html></html>\n")
    write_report(target, "second\n")
    assert target.read_text(encoding="utf-8") == "second\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html"]
