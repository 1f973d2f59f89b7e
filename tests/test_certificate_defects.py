"""The certificate defects issue 18 lists, found by an independent recomputation of 47 designs; one test each.

Every expected number is recomputed here from the plant's matrices with plain numpy (own Markov
parameters, own matrix powers, own symbols), never read back from the certificate's own helpers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from lifted_campaign import data_kwargs, simulate, toeplitz_lower

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.cosim.verification import verification_data
from smcilc.optim import VerificationData, recheck, verify
from smcilc.optim.growth import format_log10
from smcilc.optim.map_checks import check_frequency_map
from smcilc.optim.powers import MatrixPowers
from smcilc.optim.theorem_checks import THEOREM1, check_theorem1
from smcilc.optim.trial_map import gamma_map

# the paper's Example 2, injection moulding nozzle pressure (poles 0.996 and 0.611)
INJ_A = np.array([[1.607, 1.0], [-0.6086, 0.0]])
INJ_B = np.array([1.239, -0.9282])
INJ_C = np.array([1.0, 0.0])
TREND = "co-simulation: RMS trend within the certified transient growth"
LEARNS = "co-simulation: the campaign learned (tolerance reached, growth bound kept)"


def markov(A, B, C, n):
    out, x = [], np.asarray(B, dtype=float).copy()
    for _ in range(n):
        out.append(float(C @ x))
        x = A @ x
    return np.array(out)


def answers(cert):
    return {k: v["answer"] for k, v in cert.answers.items() if k != "transient_growth"}


@pytest.fixture(scope="module")
def dead_beat_injection():
    """P-ILC with the dead-beat gain 1/h_0 on the injection plant at N = 200, stopped at the 1e6 x limit."""
    n = 200
    H = toeplitz_lower(markov(INJ_A, INJ_B, INJ_C, n))
    y_d = 300.0 * np.minimum(np.arange(1, n + 1) / 50.0, 1.0)
    sim = simulate(H, y_d, law="p", gamma=1.0 / H[0, 0], trials=8)
    rms = np.sqrt(np.mean(sim["e"] ** 2, axis=1))
    stop = int(np.argmax(rms > 1e6 * rms[0]))  # the campaign's divergence stop (smcilc.cosim.campaign.DIVERGED)
    assert stop > 0
    cut = {k: (v[: stop + 1] if k in ("e", "u", "theta") else v) for k, v in sim.items()}
    cert = verify(VerificationData(**data_kwargs(cut, H, law="p", design_law=None, diverged_at=stop)))
    return H, cert, stop


def test_consistent_campaign_stopped_after_a_huge_correct_transient(dead_beat_injection):
    # before: cosim_consistent = no ("DIVERGED although Theorem 1 holds") on a campaign the model describes exactly
    _, cert, stop = dead_beat_injection
    assert cert.check(THEOREM1).status == "pass" and cert.check(TREND).status == "pass"
    assert f"stopped at the divergence limit at trial {stop}" in cert.check(TREND).detail
    assert answers(cert)["cosim_consistent"] == "yes"
    assert answers(cert)["learns"] == "no" and not cert.passed  # consistent, and it did not learn
    assert "beyond the growth bound 10 x" in cert.check(LEARNS).detail


def test_transient_growth_peaks_between_powers_of_two(dead_beat_injection):
    # before: 7.07e44 at trial 64 "exact"; the true peak is ||M^94||_2 = 3.09e48
    H, cert, _ = dead_beat_injection
    g = cert.answers["transient_growth"]
    A = np.eye(H.shape[0]) - H / H[0, 0]  # nilpotent: every power from 200 on vanishes
    P, s, fro, stored = np.eye(A.shape[0]), 0.0, [], {}
    for k in range(1, 201):  # every integer power, scaled; ||A^k||_2 <= ||A^k||_F
        P = P @ A
        f = np.linalg.norm(P)
        if f == 0.0:
            fro.append(-math.inf)
            continue
        P, s = P / f, s + math.log(f)
        fro.append(s)
        stored[k] = (P.copy(), s)
    ks = [k for k in stored if fro[k - 1] >= g["log10_factor"] * math.log(10.0) - 1e-9]
    exact = {k: stored[k][1] + math.log(np.linalg.norm(stored[k][0], 2)) for k in ks}  # SVD where it can matter
    k_peak = max(exact, key=exact.get)
    assert k_peak == 94 and g["trial"] == 94 and g["exact"]
    assert exact[k_peak] / math.log(10.0) == pytest.approx(g["log10_factor"], abs=1e-9)
    assert format_log10(g["log10_factor"], 3) == "3.09e+48"


def test_growth_beyond_the_float_range_is_written_in_log_space(tmp_path):
    # before: math.exp overflowed, exit 4 and no certificate. A first Markov parameter 1e4 times smaller than
    # the rest (relative degree 2 sampled fast) with the dead-beat gain: the peak is near 1e595
    n = 120
    h = np.r_[1e-5, np.ones(n - 1)]
    H = toeplitz_lower(h)
    e0 = np.sin(np.linspace(0.0, 3.0, n))
    data = VerificationData(H=H, e0=e0, law="p", gamma=1e5, design_law=None)
    cert = verify(data)
    g = cert.answers["transient_growth"]
    A = np.eye(n) + np.tril(-1e5 * np.ones((n, n)), -1)  # I - H / h_0, by hand
    v = np.linalg.matrix_power(A / 1e5, 60) @ np.ones(n)  # a lower bound at k = 60, scaled by 1e5^-60
    lower = math.log10(np.linalg.norm(v) / math.sqrt(n)) + 60 * 5.0
    assert lower > 308 and g["exact"] and g["log10_factor"] >= lower - 1e-9
    assert g["factor"] == math.inf and not g["diverges"]
    cert.save(tmp_path, data)
    text = (tmp_path / "certificate.json").read_text()
    assert json.loads(text)["answers"]["transient_growth"]["log10_factor"] == pytest.approx(g["log10_factor"])
    assert recheck(tmp_path / "certificate.json").ok


def test_growth_beyond_the_float_range_on_the_structured_path():
    n = 5000  # above the dense limit: H by its Markov parameters, the powers by convolution
    h = np.r_[1e-3, np.ones(n - 1)]
    cert = verify(VerificationData(H=h, e0=np.sin(np.linspace(0.0, 30.0, n)), law="p", gamma=1e3, design_law=None))
    g = cert.answers["transient_growth"]
    assert g["log10_factor"] > 308 and g["factor"] == math.inf and g["lower_bound"]
    assert answers(cert)["converges"] in ("yes", "undecided")


def test_converges_is_decided_where_the_squares_lose_the_diagonal():
    # before: undecided at rho = 0.5 exactly (feedthrough plant, N = 400): the search stopped at K = 512 while the
    # tool's own bound needs K = 4096; the same at N = 300 (the squares lose the diagonal at 1024, the bound needs 2048)
    n = 300
    h = np.r_[1.0, 0.5 * 0.5 ** np.arange(n - 1)]  # y = 0.5 x + u, x(t+1) = 0.5 x + u
    H = toeplitz_lower(h)
    gamma = 1.5  # rho(I - gamma H) = |1 - 1.5| = 0.5
    check = check_theorem1(H, gamma, 0.0, MatrixPowers(np.eye(n) - gamma * H))
    assert check.values["rho_diagonal"] == 0.5 and check.values["powers_lost_precision"]
    assert check.status == "pass" and check.decided and check.values["proved_by_triangular_bound"]
    k_bound = check.values["contracting_power_required_by"]
    # independently: A = -0.5 I + L with L = -1.5 (H - I) strictly lower, ||A^k|| <= sum_j C(k, j) 0.5^(k-j) ||L||^j
    nl = np.linalg.norm(-gamma * (H - np.eye(n)), 2)
    terms = [math.lgamma(k_bound + 1) - math.lgamma(j + 1) - math.lgamma(k_bound - j + 1)
             + (k_bound - j) * math.log(0.5) + j * math.log(nl) for j in range(n)]
    top = max(terms)
    assert top + math.log(sum(math.exp(t - top) for t in terms)) < 0.0  # ||A^k_bound|| < 1: it converges


def certify_bundled(name: str, trials: int):
    """A bundled scenario's campaign (in this process, on its FMU) and its certificate, as ``smcilc verify`` does."""
    scenario = load_scenario(bundled_scenarios()[name]).replace(trials=trials)
    result = run_campaign(scenario, in_process=True)
    kwargs, _ = verification_data(result, Path(scenario.path))
    data = VerificationData(**kwargs)
    return data, verify(data, scenario.verify.require)


def test_optimal_means_optimal_for_the_law_that_runs():
    # before: optimal = yes for P-ILC run with gamma = "proposed" (the SMC law's gamma*, 39 % off P's own optimum)
    data, cert = certify_bundled("injection_nominal_p", 3)
    convention = cert.check("gains follow the design law's optimum (a convention, not an optimum of the law that runs)")
    assert convention.status == "pass" and convention.answer is None  # reported, decides nothing
    assert convention.values["relative_distance_to_that_optimum"] == pytest.approx(0.389, abs=0.002)
    assert cert.check("gains used are the predicted-RMS optimum").status == "fail"
    assert answers(cert)["optimal"] == "no" and not cert.passed
    # P's own optimum, by hand: gamma* = e0' H e0 / ||H e0||^2 for the one-gain P law (Theorem 3)
    H, e0 = np.asarray(data.H), data.e0
    He0 = H @ e0
    assert cert.check("optimum: closed form (32) vs CasADi/ipopt").values["gamma_ipopt"] == pytest.approx(
        (e0 @ He0) / (He0 @ He0), rel=1e-6)


def test_frequency_domain_check_describes_the_trial_not_the_plant():
    # the symbol of the 200 identified Markov parameters says 1.1388 at gamma = 0.01; the plant's own symbol
    # (its whole impulse response) stays below 1: the truncation, not the plant
    n, gamma = 200, 0.01
    h = markov(INJ_A, INJ_B, INJ_C, n)
    check = check_frequency_map(gamma_map(gamma), h, n, 0.0)
    m = 2**17
    truncated = np.abs(1.0 - gamma * np.fft.fft(h, m))
    z = np.exp(-2j * np.pi * np.arange(0, m // 2, 16) / m)
    rhs = np.broadcast_to(INJ_B.astype(complex), (z.size, 2))[..., None]
    plant = np.abs(1.0 - gamma * np.linalg.solve(np.eye(2)[None] - INJ_A[None] * z[:, None, None], rhs)[:, 0, 0])
    assert check.values["sup_abs_symbol"] == pytest.approx(truncated.max(), rel=1e-4)
    assert check.values["sup_abs_symbol"] == pytest.approx(1.1388, abs=5e-5) and plant.max() < 1.0
    assert "it describes the trial, not the plant beyond N samples" in check.detail
    assert check.values["trial_length"] == n and check.values["bounds_the_trial_norm"]
    # what it does claim holds: it bounds the norm of every trial of up to N samples
    assert np.linalg.norm(np.eye(n) - gamma * toeplitz_lower(h), 2) <= check.values["sup_abs_symbol"] + 1e-12


def test_nonlinear_stage_is_certified_on_its_linearisation():
    # before: monotone = undecided (||I - gamma H||_2 = 1.69 on its linearisation), exit 0, the RMS ending 38 x worse
    data, cert = certify_bundled("stage_smc", 30)
    mono = cert.check("monotone: ||I - gamma H||_2 < 1 (bound (19) finite)")
    assert mono.status == "fail" and mono.decided and mono.values["norm2"] == pytest.approx(1.69, abs=0.01)
    assert answers(cert)["monotone"] == "no" and answers(cert)["learns"] == "no" and not cert.passed
    assert not data.linear_plant and "theorems hold for that linearisation only" in cert.law["scope"]
