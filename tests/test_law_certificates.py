"""Certificates of laws that are not gamma-laws, from trial-map records written by hand (CONTRACT-18).

Until the Q-filtered and model-inverse laws exist in ``smcilc.cosim.ilc``, their campaigns run here on the
lifted model in plain numpy (the filters built by explicit loops, the laws' formulas written out), and
every number the certificate states -- rho(M), ||M||_2, the transient growth, the converged error floor --
is recomputed here independently.  Each map check also gets a wrong design that must fail it.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from smcilc.optim import VerificationData, verify
from smcilc.optim import map_checks as map_checks_module
from smcilc.optim.certificate import recheck
from smcilc.optim.trial_map import parse_trial_map

N = 60
Y_D = np.sin(np.linspace(0.0, np.pi, N)) ** 2
Q5 = {"taps": [1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16], "center": 2}  # zero-phase binomial low-pass
Q_FILTERED = {"form": "filter", "Q": Q5, "L": {"taps": [0.2], "center": 2}}  # P-type with a lead of 2 samples
MODEL_INVERSE = {"form": "model_inverse", "learning_rate": 0.5, "regularisation": 1e-4,
                 "Q": {"taps": [1.0], "center": 0}}
NORM_OPTIMAL_S = {"form": "norm_optimal", "q_weight": 1.0, "r_weight": 0.01, "s_weight": 1e-3}
CHECKS = {
    "convergence": "convergence: rho(M) < 1 for the law's trial map (Schur form vs matrix powers)",
    "map_monotone": "monotone: ||M||_2 < 1 for the law's trial map",
    "frequency": "frequency domain: max_w |M(e^jw)| < 1 on the symbol of the N identified Markov parameters",
    "well_posed_map": "design well-posed: the law's update is determined",
}


def resonance_markov(n: int = N) -> np.ndarray:
    """A lightly damped resonance (1 Hz, damping ratio 0.05) sampled at 10 Hz: P-type is not monotone on it."""
    wn, zeta, h = 2 * np.pi, 0.05, 0.1
    Ac = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    block = scipy.linalg.expm(np.block([[Ac, np.array([[0.0], [wn**2]])], [np.zeros((1, 3))]]) * h)
    A, B, C = block[:2, :2], block[:2, 2], np.array([1.0, 0.0])
    out, x = [], B.copy()
    for _ in range(n):
        out.append(float(C @ x))
        x = A @ x
    return np.array(out)


def by_hand(taps, center, n):
    """(F x)(t) = sum_i c_i x(t + j - i), written as a matrix by loops."""
    F = np.zeros((n, n))
    for t in range(n):
        for i, c in enumerate(taps):
            s = t + center - i
            if 0 <= s < n:
                F[t, s] += c
    return F


H = by_hand(resonance_markov(), 0, N)  # lower-triangular Toeplitz of the Markov parameters


def law_by_hand(record, H=H):
    """``(U, K)`` of ``u_(k+1) = U u_k + K e_k`` from the contract's formulas, and the map ``M = U - K H``."""
    N = H.shape[0]
    eye = np.eye(N)
    if record["form"] == "filter":
        Q, L = (by_hand(record[k]["taps"], record[k]["center"], N) for k in ("Q", "L"))
        U, K = Q, Q @ L
    elif record["form"] == "model_inverse":
        Q = by_hand(record["Q"]["taps"], record["Q"]["center"], N)
        P = np.linalg.inv(H.T @ H + record["regularisation"] * eye) @ H.T
        U, K = Q, record["learning_rate"] * Q @ P
    else:
        q, r, s = record["q_weight"], record["r_weight"], record["s_weight"]
        inv = np.linalg.inv(q * H.T @ H + (r + s) * eye)
        U, K = inv @ (q * H.T @ H + r * eye), inv @ (q * H.T)
    return U, K, U - K @ H


def campaign(record, trials, ran=None, H_plant=H, y_d=Y_D):
    """The law (``ran``: another record, for a law that is not the certified one) on y = H u, e = y_d - y."""
    U, K, _ = law_by_hand(ran or record, H_plant)
    u, es, us = np.zeros(H_plant.shape[0]), [], []
    for _ in range(trials):
        e = y_d - H_plant @ u
        es.append(e)
        us.append(u)
        u = U @ u + K @ e
    return np.array(es), np.array(us)


def data(record, trials=60, law="lifted_law", ran=None, **extra) -> VerificationData:
    e, u = campaign(record, trials, ran)
    kw = dict(H=H, e0=e[0], law=law, gamma=None, trial_map=record, e=e, u=u, theta=np.zeros_like(e), linear_from=0,
              identification={"superposition_rel_error": 1e-15, "prediction_rel_error": 1e-15,
                              "repeatability_max_abs": 0.0, "amplitude": 1.0}, scenario="hand-written record")
    kw.update(extra)
    return VerificationData(**kw)


def answers(cert):
    return {k: v["answer"] for k, v in cert.answers.items() if k != "transient_growth"}


@pytest.fixture(scope="module")
def q_filtered():
    d = data(Q_FILTERED)
    return d, verify(d)


def test_q_filtered_law_is_certified_from_its_record(q_filtered, tmp_path):
    d, cert = q_filtered
    _, K, M = law_by_hand(Q_FILTERED)
    rho, nrm = max(abs(np.linalg.eigvals(M))), np.linalg.norm(M, 2)
    assert nrm < 1.0 and np.linalg.norm(np.eye(N) - 0.2 * H, 2) > 1.5  # Q makes it monotone, P-type is not
    conv, mono = cert.check(CHECKS["convergence"]), cert.check(CHECKS["map_monotone"])
    np.testing.assert_allclose(conv.values["rho"], rho, rtol=1e-8)
    np.testing.assert_allclose(mono.values["norm2"], nrm, rtol=1e-10)
    assert conv.values["triangular"] is False  # the zero-phase Q reads future samples: the Schur form decides
    # the converged error floor Q != 1 leaves, from the fixed point by hand
    u_inf = np.linalg.solve(np.eye(N) - M, K @ Y_D)
    floor = np.sqrt(np.mean((Y_D - H @ u_inf) ** 2))
    np.testing.assert_allclose(cert.law["error_floor"]["rms"], floor, rtol=1e-8)
    assert floor > 1e-3 * np.sqrt(np.mean(Y_D**2))  # a floor above the default tolerance
    # ||M^k|| <= ||M|| < 1: the growth peaks at k = 1, exactly
    g = cert.answers["transient_growth"]
    assert g["exact"] and g["trial"] == 1 and g["factor"] == pytest.approx(nrm, rel=1e-10)
    assert answers(cert) == {"optimal": "n/a", "converges": "yes", "monotone": "yes", "learns": "yes",
                             "well_posed": "yes", "cosim_consistent": "yes", "paper_conditions": "n/a"}
    assert cert.required == ("converges", "learns", "well_posed", "cosim_consistent") and cert.passed
    learned = cert.check("co-simulation: the campaign learned (tolerance reached, growth bound kept)")
    assert learned.values["floor_rms"] == pytest.approx(floor, rel=1e-8)  # learns to the floor, not to 1e-3
    assert cert.check("co-simulation: RMS trend within the certified transient growth").status == "not_applicable"
    cert.save(tmp_path, d)
    assert recheck(tmp_path / "certificate.json").ok


def test_model_inverse_law_is_certified_from_its_record():
    cert = verify(data(MODEL_INVERSE, trials=40))
    _, _, M = law_by_hand(MODEL_INVERSE)
    np.testing.assert_allclose(cert.check(CHECKS["map_monotone"]).values["norm2"], np.linalg.norm(M, 2), rtol=1e-9)
    np.testing.assert_allclose(cert.check(CHECKS["convergence"]).values["rho"], max(abs(np.linalg.eigvals(M))),
                               rtol=1e-8)
    assert answers(cert)["converges"] == answers(cert)["monotone"] == answers(cert)["learns"] == "yes"
    assert cert.law["error_floor"]["rms"] == 0.0 and cert.passed  # Q = 1: no floor
    # Q = 1: the error has its own symmetric map with the same powers, so the trend is tested
    assert cert.check("co-simulation: RMS trend within the certified transient growth").status == "pass"
    assert cert.check(CHECKS["frequency"]).status == "not_applicable"  # not a filter: tested by its norm


def test_a_causal_filter_l_commutes_with_a_toeplitz_h_so_the_error_trend_is_tested():
    """Q = 1, L a causal filter: e_(k+1) = (I - H L) e_k and H L = L H (both lower-triangular Toeplitz), so the
    error norms are bounded by the powers of M = I - L H; a campaign whose error grows beyond them fails."""
    h = 0.3 * 0.5 ** np.arange(N)  # first-order plant; L = half its exact inverse: M = I / 2
    record = {"form": "filter", "Q": {"taps": [1.0], "center": 0}, "L": {"taps": [0.5 / 0.3, -0.25 / 0.3],
                                                                          "center": 0}}
    Hh = by_hand(h, 0, N)
    np.testing.assert_allclose(law_by_hand(record, Hh)[2], 0.5 * np.eye(N), atol=1e-12)
    e, u = campaign(record, 12, H_plant=Hh)  # 2^-11 < 1e-3: it learns

    def trend(e):
        cert = verify(VerificationData(H=Hh, e0=e[0], law="lifted_law", gamma=None, trial_map=record, e=e, u=u,
                                       theta=np.zeros_like(e), linear_from=0))
        return cert.check("co-simulation: RMS trend within the certified transient growth"), cert

    check, cert = trend(e)
    assert check.status == "pass" and cert.passed
    assert not cert.check(CHECKS["map_monotone"]).values["input_map_only"]  # the error's norm decreases too
    grown = e.copy()
    grown[-1] = 3.0 * e[0]  # the error grew 3 x although every power of M has norm 1 / 2^k
    check, cert = trend(grown)
    assert check.status == "fail" and answers(cert)["cosim_consistent"] == "no"
    # a non-causal L (a lead) does not commute with H: the trend is not tested on the input's map
    lead = {**record, "L": {"taps": [0.5 / 0.3], "center": 1}}
    cert = verify(VerificationData(H=Hh, e0=e[0], law="lifted_law", gamma=None, trial_map=lead))
    assert cert.check(CHECKS["map_monotone"]).values["input_map_only"]


def test_norm_optimal_with_an_input_weight_keeps_a_floor():
    cert = verify(data(NORM_OPTIMAL_S, trials=60, law="norm_optimal"))
    U, K, M = law_by_hand(NORM_OPTIMAL_S)
    u_inf = np.linalg.solve(np.eye(N) - M, K @ Y_D)
    np.testing.assert_allclose(cert.law["error_floor"]["rms"], np.sqrt(np.mean((Y_D - H @ u_inf) ** 2)), rtol=1e-7)
    assert cert.law["error_floor"]["rms"] > 0.0 and answers(cert)["monotone"] == "yes"
    # s = 0 is the existing law: U = I, no floor
    assert verify(data({**NORM_OPTIMAL_S, "s_weight": 0.0}, trials=10, law="norm_optimal")).law["error_floor"][
        "rms"] == 0.0


def test_mutation_convergence(monkeypatch):
    diverging = {**MODEL_INVERSE, "learning_rate": 2.5}  # |1 - beta sigma^2/(sigma^2 + eps)| -> 1.5
    cert = verify(data(diverging, trials=5))
    assert cert.check(CHECKS["convergence"]).status == "fail" and answers(cert)["converges"] == "no"
    assert cert.answers["transient_growth"]["diverges"]
    real = scipy.linalg.schur

    def shifted(M, output="complex"):  # a Schur form whose spectrum is not M's
        T, Z = real(M, output=output)
        return T + 0.3 * np.eye(T.shape[0]), Z

    monkeypatch.setattr(map_checks_module.scipy.linalg, "schur", shifted)
    bad = verify(data(Q_FILTERED, trials=5)).check(CHECKS["convergence"])
    assert bad.status == "fail" and bad.values["relations_broken"]


def test_mutation_map_monotone_and_frequency(q_filtered):
    _, cert = q_filtered
    assert cert.check(CHECKS["frequency"]).status == "pass"
    no_lead = {**Q_FILTERED, "L": {"taps": [0.2], "center": 0}}  # the same Q without the lead: not monotone
    bad = verify(data(no_lead, trials=5))
    assert bad.check(CHECKS["map_monotone"]).status == "fail" and answers(bad)["monotone"] == "no"
    assert answers(bad)["converges"] == "yes"
    assert bad.check(CHECKS["frequency"]).status == "fail"
    p, _ = map_checks_module.map_symbol(parse_trial_map(no_lead), H[:, 0]), None
    w = np.linspace(0, 2 * np.pi, 4001)
    by_hand_symbol = np.abs(np.exp(-1j * np.outer(w, np.arange(p.size))) @ p)
    assert bad.check(CHECKS["frequency"]).values["sup_abs_symbol"] == pytest.approx(by_hand_symbol.max(), rel=1e-3)


def test_mutation_well_posed_map():
    zero = {**Q_FILTERED, "L": {"taps": [0.0], "center": 2}}  # learns nothing
    assert verify(data(zero, trials=3)).check(CHECKS["well_posed_map"]).status == "fail"
    H_singular = H.copy()
    H_singular[:, -1] = 0.0  # the last input reaches no output: H'H is singular
    cert = verify(VerificationData(H=H_singular, e0=Y_D, law="lifted_law", gamma=None,
                                   trial_map={**MODEL_INVERSE, "regularisation": 0.0}))
    check = cert.check(CHECKS["well_posed_map"])
    assert check.status == "fail" and float(check.values["normal_condition_number"]) > 1e12
    assert answers(cert)["well_posed"] == "no"


def test_law_updates_catch_a_record_that_did_not_run(q_filtered):
    other = {**Q_FILTERED, "L": {"taps": [0.21], "center": 2}}
    cert = verify(data(Q_FILTERED, trials=10, ran=other))  # the campaign ran gamma = 0.21, the record says 0.2
    assert cert.check("co-simulation: every trial's update is the law's (its trial map)").status == "fail"
    assert answers(cert)["cosim_consistent"] == "no"


def test_every_map_check_has_a_mutation(q_filtered):
    _, cert = q_filtered
    assert set(CHECKS.values()) <= {c.name for c in cert.checks}
    tests = {name for name in globals() if name.startswith("test_mutation_")}
    assert {"test_mutation_convergence", "test_mutation_map_monotone_and_frequency",
            "test_mutation_well_posed_map"} <= tests


@pytest.mark.parametrize("record,message", [
    ({"form": "filter", "Q": Q5}, "key 'L' is missing"),
    ({"form": "filter", "Q": Q5, "L": {"taps": [1.0], "center": 0.5}}, "L.center: expected an integer"),
    ({"form": "filter", "Q": Q5, "L": {"taps": [], "center": 0}}, "L.taps: expected 1..100000 finite numbers"),
    ({**MODEL_INVERSE, "regularisation": -1.0}, "key 'regularisation': expected a number >= 0"),
    ({**NORM_OPTIMAL_S, "gamma": 1.0}, "unknown key(s) gamma"),
    ({"form": "q_filter"}, "key 'form': expected one of filter, model_inverse, norm_optimal"),
])
def test_records_are_validated(record, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_trial_map(record)
    with pytest.raises(ValueError, match="needs its trial_map"):
        VerificationData(H=H, e0=Y_D, law="q_filtered", gamma=None)


@pytest.mark.parametrize("record", [MODEL_INVERSE, NORM_OPTIMAL_S, Q_FILTERED], ids=lambda r: r["form"])
def test_above_the_dense_limit_the_map_is_bracketed_as_an_operator(record):
    n = 600  # H by its Markov parameters: M as an operator (convolutions, conjugate gradients), never formed
    h = resonance_markov(n)
    Hn = by_hand(h, 0, n)
    U, K, M = law_by_hand(record, Hn)
    y_d = np.sin(np.linspace(0.0, np.pi, n)) ** 2
    e, u = campaign(record, 12, H_plant=Hn, y_d=y_d)
    cert = verify(VerificationData(H=h, e0=e[0], law="lifted_law", gamma=None, trial_map=record, e=e, u=u,
                                   theta=np.zeros_like(e), linear_from=0))
    mono = cert.check(CHECKS["map_monotone"])
    nrm = np.linalg.norm(M, 2)  # by hand, dense
    assert nrm < 1.0 and mono.status == "pass" and mono.values["structured"]
    assert mono.values["norm2_lower"] <= nrm * (1 + 1e-9) and nrm <= mono.values["norm2_upper"] * (1 + 1e-12)
    assert answers(cert)["converges"] == "yes" and answers(cert)["cosim_consistent"] == "yes"
    assert cert.check("co-simulation: every trial's update is the law's (its trial map)").status == "pass"
    g = cert.answers["transient_growth"]
    assert g["upper_bound"] and g["factor"] >= nrm * (1 - 1e-9)
