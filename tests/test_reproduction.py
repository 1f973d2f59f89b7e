"""The paper reproduction: readings of the printed gains, claims with a margin, both readings of upsilon."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lifted_campaign import gantry_H

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.paper.readings import (
    REACHING,
    TrialZero,
    alpha_intervals,
    format_intervals,
    printed_value,
    reference_on,
    scan_example,
)
from smcilc.cosim.paper.reproduce import FASTER_MARGIN, compare_lower, run_reproduction, write_summary
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.cosim.signals import Disturbance, gantry_reference, injection_reference


def test_printed_value_tolerance_is_half_the_last_digit():
    assert printed_value("511.78") == (511.78, pytest.approx(0.005, rel=1e-12))
    assert printed_value("-0.0027") == (-0.0027, pytest.approx(5e-5, rel=1e-12))


def test_alpha_intervals_of_known_functions():
    (lo, hi), = alpha_intervals(lambda a: 1000.0 * a, 511.78, 0.005)
    np.testing.assert_allclose([lo, hi], [0.511775, 0.511785], rtol=1e-8)
    two = alpha_intervals(lambda a: (a - 0.5) ** 2, 0.01, 1e-4)  # roots at 0.4 and 0.6
    assert len(two) == 2 and two[0][0] < 0.4 < two[0][1] and two[1][0] < 0.6 < two[1][1]
    assert alpha_intervals(lambda a: 3.0, 3.0, 0.1) == [[0.002, 0.998]] and alpha_intervals(lambda a: 3.0, 5, 1) == []
    assert format_intervals([]) == "none" and format_intervals([[0.5, 0.5]]) == "0.50000"


def test_reference_readings_match_the_bundled_references():
    np.testing.assert_allclose(reference_on("gantry", 11, "t=1..N"), gantry_reference(11), rtol=1e-15)
    np.testing.assert_allclose(reference_on("injection", 200, "t=1..N"), injection_reference(200), rtol=1e-15)
    np.testing.assert_allclose(reference_on("gantry", 11, "t=0..N-1")[1:], gantry_reference(10), rtol=1e-15)


def test_gantry_readings_scan_finds_the_printed_gamma_only_where_it_is():
    """Scan on the paper's lifted gantry (no FMU); each match is re-checked by the hand formula m'e/m'm."""
    data = {}
    for n in (10, 11, 12):
        H = gantry_H(n)
        data[n] = TrialZero(H=H, omega=np.zeros(n), y0_disturbed=np.zeros(n), theta0=np.zeros(n))
    rows = [r for r in scan_example("gantry", data) if r.case == "gantry_nominal"]
    assert len(rows) == 24
    stated = next(r for r in rows if r.N == 11 and r.axis == "t=1..N" and r.reaching == REACHING[0])
    assert stated.is_default and not stated.gamma_alpha  # the stated horizon with (14) as printed: no alpha
    hits = [r for r in rows if r.gamma_alpha]
    assert any(r.N == 10 and r.reaching == REACHING[0] for r in hits)
    for r in hits:
        for lo, hi in r.gamma_alpha:
            a = 0.5 * (lo + hi)
            e = reference_on("gantry", r.N, r.axis)
            q = 1.0 - a
            f = {REACHING[0]: np.tanh(np.abs(e) ** q) * np.abs(e) ** a * np.sign(e),
                 REACHING[1]: np.abs(e) ** a * np.sign(e),
                 REACHING[2]: np.tanh(np.abs(e)) ** q * np.abs(e) ** a * np.sign(e), REACHING[3]: e}[r.reaching]
            m = data[r.N].H @ f
            assert abs(m @ e / (m @ m) - 511.78) <= 0.005 + 1e-9


def test_compare_lower_needs_the_margin():
    assert compare_lower(0.066970, 0.066980) == "tie"  # the 1e-4 relative "faster" of the old verdict
    assert compare_lower(0.9, 1.0) == "yes" and compare_lower(1.0, 0.9) == "no"
    assert compare_lower(1.0, 1.0 + 0.5 * FASTER_MARGIN) == "tie"
    assert compare_lower(1.0, math.inf) == "yes" and compare_lower(math.inf, 1.0) == "no"


def test_upsilon_fixed_per_campaign_reading():
    redrawn, fixed = (Disturbance(kind, 200, seed=1) for kind in ("paper_example2", "paper_example2_fixed_upsilon"))
    t = np.arange(200.0)
    v1, v2 = np.random.default_rng([1, 0]).uniform(0.0, 1.0, size=2)
    for k in (0, 1, 7):
        np.testing.assert_allclose(fixed.trial(k), 5.0 * np.sin(v1 * 0.1 * t + v2 * 0.2 * k), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(fixed.trial(0), redrawn.trial(0))
    assert not np.allclose(fixed.trial(3), redrawn.trial(3))


def test_signals_hold_tau_omega_and_theta():
    s = load_scenario(bundled_scenarios()["gantry_disturbed_smc"]).replace(trials=4)
    r = run_campaign(s)
    sig = r.signals
    dist = Disturbance(s.disturbance.kind, 11, seed=s.disturbance.seed)
    for k in range(sig["e"].shape[0]):
        np.testing.assert_array_equal(sig["tau"][k], dist.trial(k))
    np.testing.assert_allclose(sig["theta"][:-1], sig["omega"][:-1] - sig["omega"][1:], rtol=0, atol=1e-15)
    nominal = run_campaign(load_scenario(bundled_scenarios()["gantry_nominal_p"]).replace(trials=2)).signals
    assert np.all(nominal["tau"] == 0.0) and np.all(np.isnan(nominal["omega"]))


def test_reproduce_writes_figures_readings_and_both_upsilon_readings(tmp_path):
    rep = run_reproduction(tmp_path, trials_scale=0.04, readings=("gantry",))
    from smcilc.reports.paper_figures import render_paper_figures

    figures = render_paper_figures(tmp_path)
    summary = write_summary(rep, figures).read_text()
    assert len(figures) == 10 and all((tmp_path / f).read_bytes()[:4] == b"\x89PNG" for f in figures)
    for printed in ("511.8", "198.9", "-1436", "0.0201", "0.0188", "-0.0027"):
        assert printed in summary
    assert "reconstruction" in summary and "chosen to match" in summary
    assert "### gantry_nominal: gamma = 511.78" in summary and "readings reproduce it" in summary
    assert "upsilon redrawn every trial" in summary and "upsilon fixed per campaign" in summary
    assert "injection_disturbed_smc_upsilon_fixed" in rep.campaigns
    assert {c["verdict"] for c in rep.claims} <= {"reproduced", "not reproduced", f"tie (within {FASTER_MARGIN:.0%})"}
    assert all(c["reproduced"] == (c["verdict"] == "reproduced") for c in rep.claims)
    assert len(rep.claims) == 17
