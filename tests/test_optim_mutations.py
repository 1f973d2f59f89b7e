"""Mutation tests: for every check of the certificate, a sound design passes and a wrong one fails.

Each test feeds the certificate a wrong design or fabricated data (wrong sign of l, gamma outside
Theorem 1's interval, a non-optimal gamma, an ill-conditioned two-gain system, |1 - k_i| >= 1,
an observer sequence violating Lemma 1, an H that does not describe the plant, ...) and asserts
that the check concerned fails.  ``test_every_check_has_a_mutation`` keeps the list complete.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from lifted_campaign import data_kwargs, gantry_H, gantry_reference, simulate, toeplitz_lower

from smcilc.optim import VerificationData, gain_checks, verify
from smcilc.optim.certificate import Certificate
from smcilc.optim.problem import law_coefficient

NORMAL_H = toeplitz_lower([1.0, 0.2, 0.04, 0.008, 0.0016, 0.0, 0.0, 0.0])  # ||I - gamma H|| < 1 for small gamma
Y_D = np.sin(np.linspace(0.3, 2.5, 8))

CHECKS = {
    "optimum": "optimum: closed form (32) vs CasADi/ipopt",
    "used": "gains used are the predicted-RMS optimum",
    "well_posed": "design well-posed",
    "paper_l": "paper (32) as printed: l* = Pi2/Pi vs the law's optimum",
    "observer_gains": "observer gains |1 - k_i| < 1",
    "theorem1": "Theorem 1: rho(I - gamma H) < 1 (diagonal vs matrix powers)",
    "monotone": "monotone: ||I - gamma H||_2 < 1 (bound (19) finite)",
    "convention": "gains follow the design law's optimum (a convention, not an optimum of the law that runs)",
    "frequency": "frequency domain: max_w |M(e^jw)| < 1 on the symbol of the N identified Markov parameters",
    "theorem2": "Theorem 2 as printed: (17) and gamma < ||e0|| / ||m||",
    "prediction": "co-simulation: predicted e1_hat (34) vs co-simulated e1",
    "lifted_model": "co-simulation: every trial follows the lifted model (8)",
    "law_updates": "co-simulation: every trial's update is the law's (its trial map)",
    "recursion": "observer: Lemma 1 recursion on the co-simulated estimates",
    "trend": "co-simulation: RMS trend within the certified transient growth",
    "learns": "co-simulation: the campaign learned (tolerance reached, growth bound kept)",
}


def status(cert: Certificate, key: str) -> str:
    return cert.check(CHECKS[key]).status


def certify(H, sim, **extra) -> Certificate:
    return verify(VerificationData(**data_kwargs(sim, H, **extra)))


@pytest.fixture(scope="module")
def nominal():
    """P-ILC on a near-normal plant: every check that applies passes."""
    sim = simulate(NORMAL_H, Y_D, law="p", trials=40)
    cert = certify(NORMAL_H, sim, law="p", design_law="p")
    return sim, cert


@pytest.fixture(scope="module")
def observer_case():
    """SMC-ILC with an observer and a non-repetitive disturbance; l chosen by Theorem 3."""
    rng = np.random.default_rng(3)
    trials = 25
    omega = 0.05 * np.cumsum(rng.uniform(-1, 1, (trials + 1, 8)), axis=0)
    z0 = 0.2 * (Y_D - omega[0]) - 0.3 * rng.normal(size=8)  # theta_hat0 not parallel to the SMC direction
    sim = simulate(NORMAL_H, Y_D, trials=trials, K=0.2, z0=z0, l="auto", omega=omega)
    return sim, omega


def test_every_check_has_a_mutation(nominal, observer_case):
    _, cert = nominal
    names = {c.name for c in cert.checks}
    assert names == set(CHECKS.values())
    tests = {name for name in globals() if name.startswith("test_mutation_")}
    assert {f"test_mutation_{k}" for k in CHECKS} <= tests


def test_sound_designs_pass(nominal, observer_case):
    _, cert = nominal
    assert all(c.status in ("pass", "not_applicable") for c in cert.checks if c.answer is not None), \
        [c.detail for c in cert.checks if c.status == "fail"]
    assert cert.passed and cert.answers["monotone"]["answer"] == "yes"
    sim, _ = observer_case
    cert = certify(NORMAL_H, sim)
    for key in ("optimum", "used", "well_posed", "observer_gains", "prediction", "lifted_model", "recursion"):
        assert status(cert, key) == "pass", cert.check(CHECKS[key]).detail


def test_mutation_optimum(nominal, monkeypatch):
    sim, _ = nominal
    real = gain_checks.closed_form_gains

    def slipped(*args, **kwargs):  # an algebra slip in the closed form
        cf = real(*args, **kwargs)
        return dataclasses.replace(cf, gamma=cf.gamma * 1.001)

    monkeypatch.setattr(gain_checks, "closed_form_gains", slipped)
    cert = certify(NORMAL_H, sim, law="p", design_law="p")
    assert status(cert, "optimum") == "fail" and cert.answers["optimal"]["answer"] == "no"


def test_mutation_used(nominal, observer_case):
    sim, cert = nominal
    bad = certify(NORMAL_H, {**sim, "gamma": 1.01 * sim["gamma"]}, law="p", design_law="p", e=None, u=None)
    assert status(bad, "used") == "fail" and not bad.passed
    osim, _ = observer_case
    flipped = certify(NORMAL_H, osim, l=-osim["l"], e=None, u=None, theta=None, theta_hat=None)  # wrong sign of l
    assert status(flipped, "used") == "fail"


def test_mutation_well_posed(nominal):
    sim, _ = nominal
    # P-ILC with z0 = 0: theta_hat0 = K e0 is parallel to the direction e0, so a and b are collinear
    coll = certify(NORMAL_H, sim, law="p", design_law="p", K=np.full(8, 0.2), z0=np.zeros(8), l=0.0,
                   e=None, u=None, theta=None)
    assert status(coll, "well_posed") == "fail"
    assert coll.check(CHECKS["well_posed"]).values["cos2_ab"] > 0.999
    assert coll.answers["well_posed"]["answer"] == "no"
    # one gain: a = -H s vanishes
    zero_h = np.zeros((8, 8))
    flat = verify(VerificationData(H=zero_h, e0=sim["e"][0], law="p", gamma=1.0, design_law="p"))
    assert status(flat, "well_posed") == "fail"


def test_mutation_paper_l(observer_case):
    sim, _ = observer_case
    cert = certify(NORMAL_H, sim)
    assert status(cert, "paper_l") == "fail"  # the printed l* has the wrong sign: a finding, no answer
    np.testing.assert_allclose(cert.check(CHECKS["paper_l"]).values["ratio"], -1.0, rtol=1e-6)
    # where the law's optimum is l* = 0 the printed formula agrees: choose theta_hat0 = t v with Pi2(t) = 0
    e0 = sim["e"][0]
    a = -NORMAL_H @ law_coefficient(e0, "smc", 0.5)
    v = np.cos(np.arange(8.0))
    hv = NORMAL_H @ v
    t = -((a @ hv) * (a @ e0) - (a @ a) * (e0 @ hv)) / ((a @ hv) * (a @ v) - (a @ a) * (v @ hv))
    K = np.full(8, 0.2)
    zero_l = verify(VerificationData(H=NORMAL_H, e0=e0, law="smc", alpha=0.5, gamma=1.0, design_law="smc", K=K,
                                     z0=K * e0 - t * v, l=0.0))
    assert status(zero_l, "paper_l") == "pass"


def test_mutation_observer_gains(observer_case):
    sim, _ = observer_case
    cert = certify(NORMAL_H, sim, K=np.full(8, 2.5), z0=sim["z0"], e=None, u=None, theta=None, theta_hat=None)
    assert status(cert, "observer_gains") == "fail" and cert.answers["converges"]["answer"] == "no"


def test_mutation_theorem1(nominal):
    sim, _ = nominal
    h0 = NORMAL_H[0, 0]
    outside = certify(NORMAL_H, {**sim, "gamma": 2.5 / h0}, law="p", design_law=None, e=None, u=None)
    assert status(outside, "theorem1") == "fail" and outside.answers["converges"]["answer"] == "no"
    assert outside.answers["transient_growth"]["factor"] == np.inf and not outside.passed
    # an H that is not causal: the diagonal says rho = 0.5, the powers show rho > 1
    noncausal = NORMAL_H + np.diag(np.full(7, 0.4), 1)
    bad = verify(VerificationData(H=noncausal, e0=sim["e"][0], law="p", gamma=0.5 / h0, design_law=None))
    check = bad.check(CHECKS["theorem1"])
    assert check.values["rho_diagonal"] == pytest.approx(0.5, rel=1e-12)
    assert check.status == "fail" and check.values["relations_broken"]


def test_mutation_monotone(nominal):
    H = gantry_H()
    sim = simulate(H, gantry_reference(), trials=3)
    cert = certify(H, sim, e=None, u=None)
    assert status(cert, "theorem1") == "pass" and status(cert, "monotone") == "fail"
    assert cert.answers["monotone"]["answer"] == "no"


def test_mutation_frequency(nominal):
    sim, cert = nominal
    assert status(cert, "frequency") == "pass"
    big = certify(NORMAL_H, {**sim, "gamma": 1.9}, law="p", design_law=None, e=None, u=None)
    assert status(big, "frequency") == "fail"  # |1 - gamma G| > 1 at high frequency


def test_mutation_theorem2():
    H = gantry_H()
    sim = simulate(H, gantry_reference(), trials=2)
    cert = certify(H, sim, e=None, u=None)
    bound = cert.check(CHECKS["theorem2"]).values["bound_31"]
    assert status(cert, "theorem2") == "pass"
    above = certify(H, {**sim, "gamma": 1.2 * bound}, design_law=None, e=None, u=None)
    assert status(above, "theorem1") == "pass" and status(above, "theorem2") == "fail"
    assert above.answers["paper_conditions"]["answer"] == "no"


def wrong_model_campaign():
    """The campaign designed and ran its law with an H 10 % off the plant's."""
    H_wrong = 1.1 * NORMAL_H
    sim = simulate(NORMAL_H, Y_D, law="p", trials=15, H_model=H_wrong)
    return certify(H_wrong, sim, law="p", design_law="p")


def test_mutation_prediction(nominal):
    cert = wrong_model_campaign()
    assert status(cert, "prediction") == "fail" and cert.answers["cosim_consistent"]["answer"] == "no"
    sim, _ = nominal
    other_gain = certify(NORMAL_H, {**sim, "gamma": 0.9 * sim["gamma"]}, law="p", design_law=None)
    assert status(other_gain, "prediction") == "fail"  # the certificate is about a gain that did not run


def test_mutation_lifted_model():
    assert status(wrong_model_campaign(), "lifted_model") == "fail"


def test_mutation_recursion(observer_case):
    sim, _ = observer_case
    fabricated = sim["theta_hat"].copy()
    fabricated[5:] *= 0.9  # an estimate sequence that does not follow (9)
    cert = certify(NORMAL_H, sim, theta_hat=fabricated)
    assert status(cert, "recursion") == "fail"
    other_k = certify(NORMAL_H, sim, K=np.full(8, 0.3))  # the recorded estimates came from K = 0.2
    assert status(other_k, "recursion") == "fail"


def test_mutation_trend(nominal):
    sim, cert = nominal
    assert status(cert, "trend") == "pass"
    grown = sim["e"].copy()
    grown[-1] = 163.0 * grown[0]  # the co-simulated RMS grew 163 x although the map's powers stay below 1
    bad = verify(VerificationData(**data_kwargs(sim, NORMAL_H, law="p", design_law="p", e=grown)))
    assert status(bad, "theorem1") == "pass" and status(bad, "trend") == "fail"
    assert bad.answers["cosim_consistent"]["answer"] == "no"
    # a campaign that stopped at the divergence limit inside the certified transient is consistent (see
    # test_certificate_defects.py for the huge transient); stopping is not what this check fails on
    stopped = certify(NORMAL_H, sim, law="p", design_law="p", diverged_at=20)
    assert status(stopped, "trend") == "pass"


def test_mutation_convention():
    # P-ILC run with the proposed SMC law's gamma* (the paper's convention): reported, never optimal
    H = gantry_H()
    sim = simulate(H, gantry_reference(), trials=3)  # an SMC campaign's gamma* ...
    p_sim = simulate(H, gantry_reference(), law="p", gamma=sim["gamma"], trials=3)  # ... run by P-ILC
    cert = certify(H, p_sim, law="p", design_law="smc", e=None, u=None)
    assert status(cert, "convention") == "pass" and status(cert, "used") == "fail"
    assert cert.answers["optimal"]["answer"] == "no"
    off = certify(H, {**p_sim, "gamma": 1.01 * sim["gamma"]}, law="p", design_law="smc", e=None, u=None)
    assert status(off, "convention") == "fail"


def test_mutation_law_updates(nominal, observer_case):
    sim, cert = nominal
    assert status(cert, "law_updates") == "pass"
    u = sim["u"].copy()
    u[7] *= 1.0 + 1e-6  # one trial's input is not the law's update
    bad = certify(NORMAL_H, sim, law="p", design_law="p", u=u)
    assert status(bad, "law_updates") == "fail" and bad.answers["cosim_consistent"]["answer"] == "no"
    osim, _ = observer_case
    assert status(certify(NORMAL_H, osim), "law_updates") == "pass"
    assert status(certify(NORMAL_H, osim, l=0.9 * osim["l"], e=osim["e"]), "law_updates") == "fail"


def test_mutation_learns(nominal):
    sim, cert = nominal
    assert status(cert, "learns") == "pass" and cert.passed
    short = certify(NORMAL_H, {k: (v[:4] if k in ("e", "u", "theta") else v) for k, v in sim.items()},
                    law="p", design_law="p")
    assert status(short, "learns") == "fail" and not short.passed  # 4 trials do not reach 1e-3
    assert "never reached" in short.check(CHECKS["learns"]).detail
    rms = np.sqrt(np.mean(sim["e"][:4] ** 2, axis=1))
    loose = 1.01 * float(rms[3] / rms[0])  # the tolerance decides: 4 trials reach this one
    assert status(certify(NORMAL_H, {k: (v[:4] if k in ("e", "u", "theta") else v) for k, v in sim.items()},
                          law="p", design_law="p", tolerance=loose), "learns") == "pass"
    grown = sim["e"].copy()
    grown[3] = 11.0 * grown[0]  # above the default growth bound of 10 x the initial RMS
    over = certify(NORMAL_H, sim, law="p", design_law="p", e=grown)
    assert status(over, "learns") == "fail"
    assert status(certify(NORMAL_H, sim, law="p", design_law="p", e=grown, growth_bound=12.0), "learns") == "pass"
    worse = sim["e"].copy()
    worse[-1] = 2.0 * worse[0]  # ends above its initial RMS: never a pass, whatever is required
    cert = verify(VerificationData(**data_kwargs(sim, NORMAL_H, law="p", design_law="p", e=worse)), ["converges"])
    assert cert.answers["converges"]["answer"] == "yes" and not cert.passed
    assert cert.failures() == ["campaign: final RMS 2 x the initial"]


def test_mutation_stepping(nominal):
    """The stepping self-check's warning (identification's trial differs from plain fmpy stepping of a fresh
    instance) fails cosim_consistent; without it the check is not listed and the sound campaign stays yes."""
    from smcilc.optim.cosim_checks import STEPPING, check_stepping

    sim, cert = nominal
    assert STEPPING not in {c.name for c in cert.checks} and cert.answers["cosim_consistent"]["answer"] == "yes"
    kwargs = data_kwargs(sim, NORMAL_H, law="p", design_law="p")
    kwargs["identification"] = {**kwargs["identification"], "stepping_mismatch": 3.0}
    warned = verify(VerificationData(**kwargs))
    assert warned.check(STEPPING).status == "fail" and not warned.passed
    assert warned.answers["cosim_consistent"]["answer"] == "no"
    assert check_stepping(1.0).status == "pass" and check_stepping(1.0 + 1e-9).status == "fail"
