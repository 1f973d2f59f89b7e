"""CONTRACT-18 end to end: a Q-filtered and a model-inverse campaign on third-party FMUs, certified by `smcilc verify`.

The laws (i18-laws, ``smcilc.cosim.ilc``) record their ``trial_map``; `verify` runs the campaign on the FMU (in
a worker process, as a user runs it) and certifies the recorded map with ``smcilc.optim``'s own code.  This
file recomputes the converged error floor once more from the certificate's arrays and the record, by loops
and numpy only, and checks that the verdict is what the campaign did: both learn to their floor (exit 0), a
Q-filtered campaign stopped long before its floor did not learn (exit 1) although its map converges.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcilc.cosim.cli import main

PLANTS = {"VelocityAxis": ("velocity", "position", 0.001, "25 * (1 - cos(pi * t / 0.05)) / 2"),
          "Resonator": ("u", "x", 0.02, "0.914086 * (1 - cos(pi * t / 1)) / 2")}
UPDATES = "co-simulation: every trial's update is the law's (its trial map)"
LEARNS = "co-simulation: the campaign learned (tolerance reached, growth bound kept)"


def scenario(tmp_path, fmus, plant, trials, law):
    """A scenario as `smcilc init` writes it for ``plant`` (horizon 50), with ``law`` as the [law] table."""
    input, output, step, reference = PLANTS[plant]
    path = tmp_path / f"{plant}_{law['kind']}.toml"
    keys = "\n".join(f"{k} = {json.dumps(v)}" for k, v in law.items())
    path.write_text(f'name = "{path.stem}"\ntrials = {trials}\nhorizon = 50\n\n[plant]\nfmu = "{fmus[plant]}"\n'
                    f'input = "{input}"\noutput = "{output}"\nstep_size = {step}\n\n[reference]\n'
                    f'kind = "expression"\nexpression = "{reference}"\n\n[law]\n{keys}\n')
    return path


def verify(path, out, capsys):
    status = main(["verify", str(path), "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    return status, printed, json.loads((out / "certificate.json").read_text())


def by_loops(record, n):
    """The matrix of ``(F x)(t) = sum_i c_i x(t + j - i)`` (CONTRACT-18), zeros outside 0..N-1."""
    F = np.zeros((n, n))
    for t in range(n):
        for i, c in enumerate(record["taps"]):
            if 0 <= t + record["center"] - i < n:
                F[t, t + record["center"] - i] += c
    return F


def floor_by_hand(trial_map, H, r):
    """RMS of the error the law's fixed point leaves, ``r = e_k + H u_k`` (the contract's formulas)."""
    n = H.shape[0]
    Q = by_loops(trial_map["Q"], n)
    if trial_map["form"] == "filter":
        K = Q @ by_loops(trial_map["L"], n)
    else:
        K = trial_map["learning_rate"] * Q @ np.linalg.solve(H.T @ H + trial_map["regularisation"] * np.eye(n), H.T)
    u_inf = np.linalg.solve(np.eye(n) - (Q - K @ H), K @ r)
    return float(np.sqrt(np.mean((r - H @ u_inf) ** 2)))


@pytest.mark.parametrize("plant,law,form", [
    ("VelocityAxis", {"kind": "qfilter", "q_cutoff": 0.5}, "filter"),
    ("Resonator", {"kind": "model_inverse", "q_cutoff": 0.5}, "model_inverse"),
])
def test_q_filtered_and_model_inverse_campaigns_are_certified(hard_plant_fmus, tmp_path, capsys, plant, law, form):
    out = tmp_path / "verification"
    status, printed, cert = verify(scenario(tmp_path, hard_plant_fmus, plant, 4, law), out, capsys)
    assert status == 0 and f"({law['kind']}); required converges, learns, well_posed, cosim_consistent: PASS" \
        in " ".join(printed.split())  # the summary wraps at the terminal's width (COLUMNS)
    trial_map = cert["law"]["trial_map"]
    q = trial_map["Q"]
    assert trial_map["form"] == form and cert["law"]["name"] == law["kind"]
    assert len(q["taps"]) > 1 and np.allclose(q["taps"], q["taps"][::-1])  # a zero-phase Q != 1 ran
    answers = {k: v["answer"] for k, v in cert["answers"].items() if k != "transient_growth"}
    assert answers == {"optimal": "n/a", "converges": "yes", "monotone": "yes", "learns": "yes", "well_posed": "yes",
                       "cosim_consistent": "yes", "paper_conditions": "n/a"}
    checks = {c["name"]: c for c in cert["checks"]}
    assert checks[UPDATES]["status"] == "pass"  # every recorded u_(k+1) is the record's update: the law that ran
    # the floor Q != 1 leaves, recomputed from the certificate's own arrays and the record
    arrays = np.load(out / "arrays.npz")
    H, e, u = arrays["H"], arrays["e"], arrays["u"]
    floor = floor_by_hand(trial_map, H, e[0] + H @ u[0])
    rms0 = float(np.sqrt(np.mean(e[0] ** 2)))
    assert 1e-6 < floor / rms0 < 0.01 and cert["law"]["error_floor"]["rms"] == pytest.approx(floor, rel=1e-6)
    assert checks[LEARNS]["values"]["floor_rms"] == pytest.approx(floor, rel=1e-6)
    assert np.sqrt(np.mean(e[-1] ** 2)) <= floor + 1e-3 * rms0  # what `learns` says, on the recorded errors
    assert main(["verify", "--recheck", str(out / "certificate.json")]) == 0
    capsys.readouterr()


def test_a_q_filtered_campaign_stopped_before_its_floor_did_not_learn(hard_plant_fmus, tmp_path, capsys):
    """Its map converges and is monotone (rho(M) = 0.97), but 3 trials leave the RMS near the initial: exit 1."""
    path = scenario(tmp_path, hard_plant_fmus, "Resonator", 3, {"kind": "qfilter", "q_cutoff": 0.3})
    status, printed, cert = verify(path, tmp_path / "verification", capsys)
    assert status == 1 and "FAIL (learns: no)" in printed
    assert cert["answers"]["converges"]["answer"] == cert["answers"]["monotone"]["answer"] == "yes"
    e = np.load(tmp_path / "verification" / "arrays.npz")["e"]
    assert np.sqrt(np.mean(e[-1] ** 2)) > 0.5 * np.sqrt(np.mean(e[0] ** 2))  # it had not learned
