"""Issue 18: plants a scalar P-type gain cannot learn, as third-party FMUs, learn from `smcilc init`'s scenario.

The four plants (tests/fmu_sources, built by pythonfmu / pythonfmu3 in ``hard_plant_fmus``) are a double
integrator sampled fast, a resonance with damping ratio 0.02, a non-minimum-phase process and an axis
commanded in velocity units.  `init` writes ``law.kind = "auto"``; the campaign runs the scenario as written
(in this process: isolation is not under test) and must reach 1e-3 of its initial RMS.  The same scenario
with plain P-type ILC (``gamma = "auto"``) does not learn them, measured.  Every trial's update is rebuilt
from the manifest's ``trial_map`` record with this file's own code (CONTRACT-18).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import HARD_PLANTS

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.scenario import load_scenario

# the law `auto` is expected to choose (why: the table "What was tried" of docs/fmus.md)
CHOSEN = {"DoubleIntegrator": "norm_optimal", "Resonator": "norm_optimal", "NonMinimumPhase": "norm_optimal",
          "VelocityAxis": "qfilter"}


@pytest.fixture(scope="module")
def init_scenarios(hard_plant_fmus, tmp_path_factory):
    """`smcilc init` on each hard plant, as a new user runs it."""
    out = tmp_path_factory.mktemp("hard_init")
    paths = {}
    for name, (_, input, output) in HARD_PLANTS.items():
        paths[name] = out / f"{name}.toml"
        assert main(["init", hard_plant_fmus[name], "--input", input, "--output", output, "--out",
                     str(paths[name])]) == 0
    return paths


def _filter(record: dict, x: np.ndarray) -> np.ndarray:
    """``(F x)(t) = sum_i c_i x(t + j - i)`` with zeros outside 0..N-1, by the definition."""
    n, out = x.size, np.zeros(x.size)
    for t in range(n):
        for i, c in enumerate(record["taps"]):
            s = t + record["center"] - i
            if 0 <= s < n:
                out[t] += c * x[s]
    return out


def _next_input(trial_map: dict, H: np.ndarray, u: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``u_{k+1}`` from the record (CONTRACT-18), with numpy only."""
    n = u.size
    if trial_map["form"] == "filter":
        return _filter(trial_map["Q"], u + _filter(trial_map["L"], e))
    if trial_map["form"] == "model_inverse":
        step = np.linalg.solve(H.T @ H + trial_map["regularisation"] * np.eye(n), H.T @ e)
        return _filter(trial_map["Q"], u + trial_map["learning_rate"] * step)
    q, r, s = trial_map["q_weight"], trial_map["r_weight"], trial_map["s_weight"]
    return np.linalg.solve(q * H.T @ H + (r + s) * np.eye(n), q * H.T @ H @ u + r * u + q * H.T @ e)


@pytest.mark.parametrize("name", sorted(HARD_PLANTS))
def test_hard_plant_learns_from_init_and_follows_its_trial_map(init_scenarios, name):
    text = init_scenarios[name].read_text()
    assert 'kind = "auto"' in text and f'law.kind = "auto" chose {CHOSEN[name]}' in text
    scenario = load_scenario(init_scenarios[name])
    result = run_campaign(scenario, in_process=True)
    rms = result.metrics["rms"]
    assert result.summary["diverged_at"] is None and rms.size == scenario.trials
    assert rms[-1] <= 1e-3 * rms[0]
    assert np.all(np.diff(rms[rms > 1e-9 * rms[0]]) <= 1e-12 * rms[0])  # monotone to the rounding floor
    law = result.manifest["law"]
    assert law["law"] == CHOSEN[name] and law["auto"]["chosen"] == CHOSEN[name]
    assert "not P-type" in law["auto"]["reason"]
    assert _follows(law["trial_map"], result)


def _follows(trial_map: dict, result) -> bool:
    """Every trial's ``u_{k+1}`` equals the record's update of ``(u_k, e_k)`` on the identified H."""
    H = result.identification.H.toarray()
    u, e = result.signals["u"], result.signals["e"]
    scale = float(np.max(np.abs(u)))
    return all(np.allclose(u[k + 1], _next_input(trial_map, H, u[k], e[k]), rtol=0, atol=1e-7 * scale)
               for k in range(u.shape[0] - 1))


@pytest.mark.parametrize("law", [{"law.kind": "qfilter", "law.q_cutoff": 0.3},
                                 {"law.kind": "model_inverse", "law.q_cutoff": 0.5, "law.learning_rate": 0.7}])
def test_q_filtered_laws_on_an_fmu_follow_their_recorded_trial_map(init_scenarios, law):
    """A Q filter that is not 1 (Butterworth taps, zero phase) on the resonance FMU: each update is the record's,
    and a record with its Q taps changed by 1 % is not what ran."""
    scenario = load_scenario(init_scenarios["Resonator"], {"trials": 5, **law})
    result = run_campaign(scenario, in_process=True)
    trial_map = result.manifest["law"]["trial_map"]
    q = trial_map["Q"]
    assert len(q["taps"]) > 1 and q["center"] == (len(q["taps"]) - 1) // 2
    assert np.allclose(q["taps"], q["taps"][::-1], rtol=0, atol=1e-15)  # symmetric: zero phase
    rms = result.metrics["rms"]
    assert np.all(np.diff(rms) < 0)
    assert _follows(trial_map, result)
    wrong = {**trial_map, "Q": {**q, "taps": [1.01 * c for c in q["taps"]]}}
    assert not _follows(wrong, result)


def test_plain_p_type_with_gamma_auto_does_not_learn_them(init_scenarios):
    """Measured: P-type with its predicted-RMS gain, the same trials, does not reach 1e-3 on any of them."""
    reached, final = {}, {}
    for name in ("DoubleIntegrator", "Resonator", "VelocityAxis"):
        scenario = load_scenario(init_scenarios[name], {"law.kind": "p", "law.gamma": "auto"})
        rms = run_campaign(scenario, in_process=True, keep_signals=False).metrics["rms"]
        reached[name], final[name] = float(np.min(rms) / rms[0]), float(rms[-1] / rms[0])
    assert all(ratio > 1e-3 for ratio in reached.values()), reached
    assert final["DoubleIntegrator"] > 1.0 and final["Resonator"] > 1.0, final  # worse than doing nothing
    # on the non-minimum-phase plant its gain is not even safe: rho(I - gamma H) > 1, refused before trial 1
    scenario = load_scenario(init_scenarios["NonMinimumPhase"], {"law.kind": "p", "law.gamma": "auto"})
    with pytest.raises(InputError, match="rho\\(I - gamma H\\) = .* >= 1"):
        run_campaign(scenario, in_process=True, keep_signals=False)


def test_verify_certifies_the_law_auto_chose(init_scenarios, tmp_path, capsys):
    """`smcilc verify` on init's scenario as written: the law auto chose (norm-optimal) is certified from its trial
    map, the campaign learned, exit 0 (CONTRACT-18; tests/test_verify_laws.py has the Q-filtered and model-inverse
    laws)."""
    out = tmp_path / "verification"
    assert main(["verify", str(init_scenarios["DoubleIntegrator"]), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "(norm_optimal); required converges, learns, well_posed, cosim_consistent: PASS" in " ".join(printed.split())
    cert = json.loads((out / "certificate.json").read_text())
    assert cert["law"]["trial_map"]["form"] == "norm_optimal" and cert["answers"]["learns"]["answer"] == "yes"
