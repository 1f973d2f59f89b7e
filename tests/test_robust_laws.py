"""Issue 18, the laws: filters, the identified symbol, Q-filtered / model-inverse / norm-optimal laws, their
design rules, ``law.kind = "auto"`` and the ``[law]`` keys.  Arrays only (the FMU cases: test_hard_plants.py);
every expected value is computed here independently (numpy / scipy, by the definitions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.filter_design import (
    DesignError,
    QFilterSettings,
    design_qfilter,
    explicit_qfilter,
    trial_map_norm,
)
from smcilc.cosim.ilc.filtered_laws import ModelInverseIlc, QFilterIlc
from smcilc.cosim.ilc.fir import Fir, causal_inverse, zero_phase_lowpass
from smcilc.cosim.ilc.law_choice import REGULARISATIONS, monotone_p_gain, regularisation_rule
from smcilc.cosim.ilc.laws import NormOptimalIlc, PIlc, SmcIlc
from smcilc.cosim.ilc.lifted import DenseOperator, ToeplitzOperator, lifted_matrix, markov_parameters
from smcilc.cosim.ilc.symbol import plant_symbol
from smcilc.cosim.law_design import design
from smcilc.cosim.scenario import ScenarioError, load_scenario

INJECTION = ([[1.607, 1.0], [-0.6086, 0.0]], [1.239, -0.9282], [1.0, 0.0])  # fmus/specs/injection_molding.toml


def _by_definition(taps, center, x):
    """``(F x)(t) = sum_i c_i x(t + j - i)``, zeros outside the trial."""
    n = x.size
    return np.array([sum(c * x[t + center - i] for i, c in enumerate(taps) if 0 <= t + center - i < n)
                     for t in range(n)])


@pytest.mark.parametrize("fir", [Fir((0.5,), 0), Fir((1.0, -2.0, 0.5), 0), Fir((2.0,), 3), Fir((1.0, 0.3), -2),
                                 Fir(tuple(np.linspace(-1, 1, 40)), 17)])
def test_filter_applies_its_record_directly_and_by_fft(fir):
    rng = np.random.default_rng(1)
    for n in (9, 700):  # 700 > DIRECT_CONVOLUTION_MAX_N: FFT for the 40-tap filter
        x = rng.standard_normal(n)
        expected = _by_definition(fir.taps, fir.center, x)
        np.testing.assert_allclose(fir.operator(n).apply(x), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fir.matrix(n) @ x, expected, rtol=0, atol=1e-12)
    w = np.linspace(0.1, 3.0, 7)
    expected = [sum(c * np.exp(1j * wk * (fir.center - i)) for i, c in enumerate(fir.taps)) for wk in w]
    np.testing.assert_allclose(fir.symbol(w), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("order", "cutoff"), [(1, 0.3), (2, 0.2), (4, 0.05)])
def test_q_filter_is_the_forward_backward_butterworth(order, cutoff):
    """Taps = autocorrelation of scipy's Butterworth impulse response (what filtfilt convolves with)."""
    q = zero_phase_lowpass(order, cutoff, 2000)
    b, a = scipy.signal.butter(order, cutoff)
    impulse = np.zeros(2**15)
    impulse[0] = 1.0
    h = scipy.signal.lfilter(b, a, impulse)
    r = np.fft.irfft(np.abs(np.fft.rfft(h, 2 * h.size)) ** 2)[: q.center + 1]  # sum_i h_i h_(i+k)
    taps = np.asarray(q.taps)
    assert q.center == (taps.size - 1) // 2 and np.array_equal(taps, taps[::-1])
    np.testing.assert_allclose(taps[q.center:], r / (r[0] + 2 * r[1:].sum()), rtol=0, atol=1e-12)
    assert taps.sum() == pytest.approx(1.0, abs=1e-14)
    assert q.symbol([math.pi * cutoff])[0].real == pytest.approx(0.5, abs=1e-6)  # -6 dB at the cutoff
    assert zero_phase_lowpass(order, 1.0, 10).is_identity
    for bad in ((0, 0.2), (9, 0.2), (2, 0.0), (2, 1.5)):
        with pytest.raises(ValueError):
            zero_phase_lowpass(*bad, 10)


def test_causal_inverse_is_the_first_column_of_h_inverse():
    h = markov_parameters(*INJECTION, 30)
    g = causal_inverse(h, 30)
    np.testing.assert_allclose(np.asarray(g.taps), np.linalg.inv(lifted_matrix(h))[:, 0], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="non-zero first Markov parameter"):
        causal_inverse(np.r_[0.0, h], 3)


def test_symbol_extends_the_markov_parameters_to_the_plant():
    """The injection plant at N = 200 (pole 0.996): the N-term symbol misses the tail, the extension does not."""
    A, B, C = (np.asarray(m, dtype=float) for m in INJECTION)
    h = markov_parameters(A, B, C, 200)
    sym, trunc = plant_symbol(h, 4096), plant_symbol(h, 4096, extend=False)
    z = np.exp(1j * sym.w)
    plant = np.array([zk * C @ np.linalg.solve(zk * np.eye(2) - A, B) for zk in z])  # sum_i h_i z^-i
    assert sym.extended and "order-2 recurrence" in sym.how
    np.testing.assert_allclose(sym.values, plant, rtol=1e-8)
    assert np.max(np.abs(trunc.values - plant) / np.abs(plant)) > 0.4  # 44 % at w -> 0
    # an integrator (root on the unit circle): h / (1 - e^{-jw}); a growing sequence: no tail
    axis = plant_symbol(np.full(50, 2.0), 1024)
    np.testing.assert_allclose(axis.values, 2.0 / (1 - np.exp(-1j * axis.w)), rtol=1e-10)
    growing = plant_symbol(1.05 ** np.arange(60), 1024)
    assert not growing.extended and "modulus 1.05" in growing.how


def test_trial_map_records_of_the_laws():
    H = lifted_matrix(0.5 ** np.arange(5))
    assert PIlc(0.3).trial_map() == {"form": "filter", "Q": {"taps": [1.0], "center": 0},
                                     "L": {"taps": [0.3], "center": 0}}
    assert SmcIlc(0.3, 0.5, switching="lyapunov").trial_map()["nonlinear"] is True
    assert NormOptimalIlc(H, 2.0, 0.1).trial_map() == {"form": "norm_optimal", "q_weight": 2.0, "r_weight": 0.1,
                                                       "s_weight": 0.0}
    q = zero_phase_lowpass(2, 0.4, 5)
    assert ModelInverseIlc(H, 0.7, 1e-3, q).trial_map() == {"form": "model_inverse", "learning_rate": 0.7,
                                                            "regularisation": 1e-3, "Q": q.to_dict()}
    assert QFilterIlc(5, q, Fir((0.4,), 1)).parameters()["trial_map"]["L"] == {"taps": [0.4], "center": 1}


def test_laws_update_by_their_formulas():
    """u_{k+1} of each new law against its formula (CONTRACT-18), over a few updates."""
    n = 12
    h = markov_parameters(*INJECTION, n)
    H = lifted_matrix(h)
    rng = np.random.default_rng(3)
    q = zero_phase_lowpass(2, 0.3, n)
    Q, L = q.matrix(n), Fir((0.2, 0.1), 1).matrix(n)
    laws = {"qfilter": (QFilterIlc(n, q, Fir((0.2, 0.1), 1)), lambda u, e: Q @ (u + L @ e)),
            "model_inverse": (ModelInverseIlc(H, 0.8, 1e-2, q), lambda u, e: Q @ (
                u + 0.8 * np.linalg.solve(H.T @ H + 1e-2 * np.eye(n), H.T @ e))),
            "norm_optimal": (NormOptimalIlc(H, 2.0, 0.1, 0.05), lambda u, e: np.linalg.solve(
                2.0 * H.T @ H + 0.15 * np.eye(n), 2.0 * H.T @ H @ u + 0.1 * u + 2.0 * H.T @ e))}
    for law, formula in laws.values():
        u = np.zeros(n)
        for _ in range(4):
            e = rng.standard_normal(n)
            new = u + law.update(e).du
            np.testing.assert_allclose(new, formula(u, e), rtol=1e-10, atol=1e-12)
            u = new


def _lag_resonance(n: int) -> ToeplitzOperator:
    """A lag with a lightly damped mode, sampled at 0.01: P-type diverges through the resonance."""
    a = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -400.0, -2.0]])
    m = scipy.linalg.expm(np.block([[a * 0.01, np.array([[1.0], [0.0], [400.0]]) * 0.01], [np.zeros((1, 4))]]))
    return ToeplitzOperator(markov_parameters(m[:3, :3], m[:3, 3], [1.0, 0.0, 0.01], n))


def test_q_filter_design_record_is_what_it_claims():
    H = _lag_resonance(120)
    n = H.n
    t = np.arange(1, n + 1) / n
    e0 = 0.5 * (1 - np.cos(np.pi * t))
    d = design_qfilter(H, e0, QFilterSettings(), 100, 1e-3)
    Hd, Q, L = H.toarray(), d.q_filter.matrix(n), d.l_filter.matrix(n)
    M = Q @ (np.eye(n) - L @ Hd)
    assert d.trial_map_norm == pytest.approx(np.linalg.norm(M, 2), rel=1e-12) and d.trial_map_norm < 1.0
    u_star = np.linalg.solve(np.eye(n) - M, Q @ L @ e0)
    floor = np.sqrt(np.mean((e0 - Hd @ u_star) ** 2) / np.mean(e0**2))
    assert d.floor == pytest.approx(floor, rel=1e-9, abs=1e-15)
    w = d.q_filter.symbol(np.linspace(1e-3, np.pi, 5000)).real
    assert np.all(w <= 1 + 1e-9) and d.symbol_sup <= 1 - 1e-3
    # the same shape with four times the gain, run as given: its record says it is not monotone
    shape = {"lead": int(d.shape.split()[1])} if d.shape.startswith("lead") else {
        "inverse_taps": int(d.shape.split()[1])}
    wrong = explicit_qfilter(H, e0, QFilterSettings(learning_filter=d.shape.split()[0], learning_gain=4 * d.gain,
                                                    q_cutoff=d.q_cutoff, **shape), 10, 1e-3)
    assert wrong.trial_map_norm > 1.0 and "NOT monotone" in wrong.monotone_check


def test_trial_map_norm_above_the_dense_limit_is_a_power_iteration_estimate():
    H = _lag_resonance(450)
    q, lf = zero_phase_lowpass(2, 0.3, 450), Fir((0.5,), 2)
    estimate, how = trial_map_norm(H, q, lf)
    exact = np.linalg.norm(q.matrix(450) @ (np.eye(450) - lf.matrix(450) @ H.toarray()), 2)
    assert "power iterations" in how and exact * (1 - 1e-2) <= estimate <= exact * (1 + 1e-12)  # from below


def _scenario(folder, law: str, horizon: int):
    path = folder / "s.toml"
    path.write_text(f'trials = 2\nhorizon = {horizon}\n[plant]\nbundled = "gantry_x"\n[reference]\n'
                    f'kind = "paper_gantry"\n[law]\n{law}\n')
    return load_scenario(path)


def test_no_q_filtered_design_on_a_plant_without_dc_gain_is_bad_input(tmp_path):
    """A differencing plant (G(1) = 0): no Q cutoff and no L make |Q(1 - LG)| < 1 near w = 0."""
    h = np.r_[1.0, -1.0, np.zeros(28)]
    with pytest.raises(DesignError, match="no Q-filtered design is monotone"):
        design_qfilter(ToeplitzOperator(h), np.ones(30), QFilterSettings(), 20, 1e-3)
    scenario = _scenario(tmp_path, 'kind = "qfilter"', 30)
    with pytest.raises(InputError, match="key 'law.kind': no Q-filtered design"):
        design(scenario, ToeplitzOperator(h), np.ones(30), None)


def test_monotone_p_gain_exists_iff_h_plus_ht_is_definite():
    lag = ToeplitzOperator(0.3 * 0.7 ** np.arange(20))
    gamma, norm, _ = monotone_p_gain(lag)
    assert norm == pytest.approx(np.linalg.norm(np.eye(20) - gamma * lag.toarray(), 2), rel=1e-12) and norm < 1
    for g in (0.9 * gamma, 1.1 * gamma):  # a minimum
        assert np.linalg.norm(np.eye(20) - g * lag.toarray(), 2) >= norm - 1e-9
    double_integrator = ToeplitzOperator(0.5e-4 * (2 * np.arange(20) + 1))
    assert "indefinite" in monotone_p_gain(double_integrator)


def test_regularisation_rule_takes_the_most_regularised_fast_eps():
    H = _lag_resonance(60)
    e0 = np.sin(np.linspace(0, 3, 60))
    reg = regularisation_rule(H, e0)
    s = np.linalg.svd(H.toarray(), compute_uv=False)
    assert reg.h_norm == pytest.approx(s[0], rel=1e-12) and reg.trials is not None

    def trials(rel: float) -> int | None:  # the norm-optimal law itself on the lifted model
        law, u, e = NormOptimalIlc(H, 1.0, rel * s[0] ** 2), np.zeros(60), e0.copy()
        for k in range(21):
            if np.linalg.norm(e) <= 1e-6 * np.linalg.norm(e0):
                return k
            u = u + law.update(e).du
            e = e0 - H @ u
        return None

    assert trials(reg.relative) is not None and trials(reg.relative) <= 20
    i = REGULARISATIONS.index(reg.relative)
    assert i == 0 or trials(REGULARISATIONS[i - 1]) is None


BAD_LAW_KEYS = [
    ('kind = "qfilter"\nq_cutoff = 0.0', "law.q_cutoff", "0.0 < q_cutoff <= 1.0"),
    ('kind = "qfilter"\nq_cutoff = 1.5', "law.q_cutoff", "q_cutoff <= 1.0"),
    ('kind = "qfilter"\nq_order = 9', "law.q_order", "1 <= q_order <= 8"),
    ('kind = "qfilter"\nlead = 2', "law.lead", 'only with learning_filter = "lead"'),
    ('kind = "qfilter"\nlearning_filter = "lead"\nlead = 11', "law.lead", "0 <= lead <= 10"),
    ('kind = "qfilter"\nlearning_filter = "inverse"\ninverse_taps = 0', "law.inverse_taps", "1 <= inverse_taps"),
    ('kind = "qfilter"\nlearning_gain = 0', "law.learning_gain", "non-zero"),
    ('kind = "qfilter"\nlearning_filter = "phase"', "law.learning_filter", "auto, lead, inverse"),
    ('kind = "model_inverse"\nlearning_rate = 2.0', "law.learning_rate", "0.0 < learning_rate < 2.0"),
    ('kind = "model_inverse"\nregularisation = -1e-6', "law.regularisation", "0.0 < regularisation"),
    ('kind = "norm_optimal"\nr_weight = 1e-6\ns_weight = -1.0', "law.s_weight", "0.0 <= s_weight"),
    ('kind = "norm_optimal"\nr_weight = "large"', "law.r_weight", 'a finite number or "auto"'),
    ('kind = "norm_optimal"\nr_weight = 1e-6\nlead = 1', "law.lead", "not used by law kind 'norm_optimal'"),
    ('kind = "auto"\ngamma = 1.0', "law.gamma", "not used by law kind 'auto'"),
    ('kind = "auto"\n[observer]\ngains = 0.5', "law.kind", "without the disturbance observer"),
]


@pytest.mark.parametrize(("law", "key", "expected"), BAD_LAW_KEYS)
def test_law_keys_are_validated_on_load(tmp_path, law, key, expected):
    path = tmp_path / "bad.toml"
    path.write_text(f'trials = 2\nhorizon = 11\n[plant]\nbundled = "gantry_x"\n[reference]\nkind = "paper_gantry"\n'
                    f'[law]\n{law}\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    text = str(err.value)
    assert f"key '{key}'" in text and expected in text and "\n" not in text


def test_a_bad_law_key_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('trials = 2\nhorizon = 11\n[plant]\nbundled = "gantry_x"\n[reference]\nkind = "paper_gantry"\n'
                    '[law]\nkind = "qfilter"\nq_order = 0\n')
    assert main(["run", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "key 'law.q_order'" in err[0]


def test_designed_laws_rebuild_from_their_record(tmp_path):
    """The design record (the checkpoint's gains) rebuilds the same law: same trial map."""
    from smcilc.cosim.law_design import build_law

    H = DenseOperator(_lag_resonance(40).toarray())
    e0 = np.sin(np.linspace(0, 2, 40))
    for law in ('kind = "auto"', 'kind = "model_inverse"\nq_cutoff = 0.5', 'kind = "norm_optimal"\nr_weight = "auto"',
                'kind = "qfilter"'):
        scenario = _scenario(tmp_path, law, 40)
        gains = design(scenario, H, e0, None)
        a, b = build_law(scenario, H, gains, None), build_law(scenario, H, gains, None)
        assert a.trial_map() == b.trial_map() and a.name == gains.get("law", scenario.law.kind)


def test_run_summary_law_lines(tmp_path):
    """`smcilc run`'s lines for a designed law: auto's reason, the filters, a floor that was not computed."""
    from smcilc.cosim.summary import law_lines

    H = _lag_resonance(40)
    e0 = np.sin(np.linspace(0, 2, 40))
    gains = design(_scenario(tmp_path, 'kind = "auto"', 40), H, e0, None)
    law = {"law": gains["law"], "auto": gains["auto"]}
    lines = law_lines({"law": law, "gains": gains})
    assert lines[0] == f"law: auto chose {gains['law']}: {gains['auto']['reason']}"
    wrong = explicit_qfilter(H, e0, QFilterSettings("lead", 0, None, 50.0, 2, 0.5), 5, 1e-3).to_dict()
    text = law_lines({"law": {"law": "qfilter"}, "gains": {"law_design": {**wrong, "floor_relative": None}}})[0]
    assert "NOT monotone, run as given" in text and text.endswith("converged error floor - of the initial RMS")


def test_cg_products_drop_only_a_negligible_tail():
    """A decaying H: CG multiplies with the effective Markov parameters only, to rounding; an integrator: all."""
    from smcilc.cosim.ilc.normal_equations import NormalEquations

    n = 15000
    H = ToeplitzOperator(markov_parameters(*INJECTION, n))
    eq = NormalEquations(H, 2.0, 0.3, solver="cg")
    assert 9000 < eq.effective_length < 11000  # pole 0.9959: 60 ln 2 / -ln 0.9959 = 10^4 samples
    b = H.rmatvec(np.random.default_rng(2).standard_normal(n))
    x, _ = eq.solve(b)
    residual = 2.0 * H.rmatvec(H.matvec(x)) + 0.3 * x - b  # with every Markov parameter
    assert np.linalg.norm(residual) <= 1e-11 * np.linalg.norm(b)
    assert NormalEquations(ToeplitzOperator(np.ones(600)), 1.0, 0.1, solver="cg").effective_length == 600
