"""Nightly co-simulation regression (``make nightly`` / ``pytest -m nightly``): full-length campaigns."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.paper.reproduce import run_reproduction
from smcilc.cosim.scenario import bundled_scenarios, load_scenario

pytestmark = pytest.mark.nightly
SCENARIOS = bundled_scenarios()


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_bundled_scenario_is_identical_on_fmi2_and_fmi3(name):
    """Both FMI versions of a plant are the same C core: full campaigns must agree bit for bit."""
    scenario = load_scenario(SCENARIOS[name])
    runs = [run_campaign(scenario.replace(plant=dataclasses.replace(scenario.plant, fmi=v)), keep_signals=False)
            for v in (2, 3)]
    assert np.array_equal(runs[0].metrics["rms"], runs[1].metrics["rms"])
    assert runs[0].manifest["gains"] == runs[1].manifest["gains"]


@pytest.mark.parametrize("name", [n for n in SCENARIOS if "nominal_norm_optimal" in n] + ["stage_norm_optimal"])
def test_norm_optimal_learns_the_nominal_plants(name):
    result = run_campaign(load_scenario(SCENARIOS[name]), keep_signals=False)
    # measured: linear plants reach 1e-15 of the initial RMS, the nonlinear stage 2.6e-6
    assert result.summary["final_rms"] <= 1e-5 * result.summary["initial_rms"]


def test_full_reproduction_runs(tmp_path):
    rep = run_reproduction(tmp_path)
    assert len(rep.campaigns) == 29 and len(rep.claims) == 17
    # readings: the stated gantry horizon with (14) as printed does not give 511.78; N = 10 does (alpha 0.8713)
    nominal = [r for r in rep.readings if r.case == "gantry_nominal"]
    assert not next(r for r in nominal if r.is_default).gamma_alpha
    assert any(r.N == 10 and r.gamma_alpha for r in nominal)
    assert not any(r.reproduces for r in rep.readings if r.case.endswith("disturbed"))
    assert next(c for c in rep.claims if "faster than P-ILC" in c["claim"])["verdict"].startswith("tie")
    # the claims that this implementation reproduces; a change here is a regression to look at
    reproduced = {c["claim"] for c in rep.claims if c["reproduced"]}
    assert any("estimation error decreases" in c for c in reproduced)
    assert any("Injection moulding, nominal: the proposed method converges rapidly" in c for c in reproduced)
