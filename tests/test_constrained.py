"""Issue 23: constrained ILC on a saturating actuator made by a third-party exporter (pythonfmu).

The plant (tests/fmu_sources/SaturatingActuator.py) clips its command to [-1, 1], declared as the input's
``min``/``max``, and drives a lag ``y(t+1) = 0.8 y(t) + 0.2 sat(u(t))``.  The reference ``1.3 sin(2 pi t / 1.5)``
cannot be reached inside the range.  The best feasible error is computed here independently of the tool:
the lifted matrix from the plant's own equation, ``scipy.optimize.lsq_linear`` for box bounds, a CasADi
qpOASES QP for box and rate bounds.  Campaigns run in this process (isolation is not under test).
"""

from __future__ import annotations

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign, write_results
from smcilc.cosim.cli import main
from smcilc.cosim.constrained_design import campaign_bounds
from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.constrained import ConstrainedNormOptimalIlc, InputBounds, ProjectedLaw
from smcilc.cosim.ilc.filtered_laws import QFilterIlc
from smcilc.cosim.ilc.fir import Fir, zero_phase_lowpass
from smcilc.cosim.ilc.laws import PIlc
from smcilc.cosim.scenario import ScenarioError, load_scenario
from smcilc.cosim.summary import run_summary
from smcilc.optim.constrained_checks import ConstrainedRecord, check_bounds_respected, constrained_checks
from smcilc.reports.results import load_campaign

N, POLE, U_MAX = 30, 0.8, 1.0  # the plant of conftest.saturating_fmu
REFERENCE = "1.3*sin(2*pi*t/1.5)"


def _scenario(tmp_path, fmu, law: str, name: str = "sat", trials: int = 5, horizon: int = N):
    path = tmp_path / f"{name}.toml"
    path.write_text(f"""name = "{name}"
trials = {trials}
horizon = {horizon}
[plant]
fmu = "{fmu}"
input = "u"
output = "y"
[reference]
kind = "expression"
expression = "{REFERENCE}"
[law]
{law}
""")
    return path


def _plant_matrix(n: int) -> np.ndarray:
    """The lifted matrix of y(t+1) = a y(t) + (1 - a) u(t) (inside the range), from the plant's equation."""
    markov = (1.0 - POLE) * POLE ** np.arange(n)
    return np.array([[markov[i - j] if i >= j else 0.0 for j in range(n)] for i in range(n)])


def _rms(e) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


NORM_OPTIMAL = 'kind = "norm_optimal"\nq_weight = 1.0\nr_weight = 1e-4'


@pytest.fixture(scope="module")
def saturating_runs(saturating_fmu, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("saturating_runs")
    constrained = load_scenario(_scenario(tmp, saturating_fmu, NORM_OPTIMAL, "constrained"))
    free = load_scenario(_scenario(tmp, saturating_fmu, NORM_OPTIMAL + '\nu_min = "none"\nu_max = "none"', "free"))
    return run_campaign(constrained, in_process=True), run_campaign(free, in_process=True)


def test_unconstrained_ilc_leaves_the_range_and_stalls_constrained_reaches_the_best_feasible_error(saturating_runs,
                                                                                                    tmp_path):
    from scipy.optimize import lsq_linear

    constrained, free = saturating_runs
    y_d = constrained.signals["y_d"]
    H = _plant_matrix(N)
    best = lsq_linear(H, y_d, bounds=(-U_MAX, U_MAX), method="bvls", tol=1e-14)
    best_rms = _rms(y_d - H @ best.x)
    assert best_rms > 0.1 * _rms(y_d)  # the reference is unreachable inside the range
    # unconstrained: learns beyond the range (windup), the saturated plant stalls above the best feasible error
    u_free = free.signals["u"]
    assert np.max(np.abs(u_free[-1])) > 3 * U_MAX  # measured 4.1 after 5 trials, growing by 0.77 a trial
    assert np.all(free.metrics["bound_violation"][1:] > 0.5)
    assert free.metrics["rms"][-1] > 1.05 * best_rms
    # constrained: inside the range every trial, the best feasible error, monotone
    u = constrained.signals["u"]
    assert np.max(np.abs(u)) <= U_MAX * (1 + 1e-12)
    np.testing.assert_array_less(constrained.metrics["bound_violation"], 1e-12)
    np.testing.assert_allclose(constrained.metrics["rms"][-1], best_rms, rtol=1e-6)
    np.testing.assert_allclose(u[-1], best.x, rtol=0, atol=1e-4)
    assert np.all(np.diff(constrained.metrics["rms"]) <= 1e-12)
    active = int(np.count_nonzero(np.abs(best.x) >= U_MAX - 1e-9))
    assert constrained.metrics["active_constraints"][-1] == active > 0
    law = constrained.manifest["law"]
    assert law["law"] == "constrained_norm_optimal" and law["bounds"]["u_max"] == U_MAX
    assert [s["status"] for s in law["solves"]] == ["solved"] * constrained.scenario.trials
    text = run_summary(constrained)
    assert "u_min = -1 (declared min of input 'u')" in text and "constrained norm-optimal" in text
    assert "not enforced" in run_summary(free)
    data = load_campaign(write_results(constrained, tmp_path / "set"))  # the columns in metrics.csv, read back
    np.testing.assert_array_equal(data.metrics["active_constraints"], constrained.metrics["active_constraints"])
    header = (tmp_path / "set" / "metrics.csv").read_text().splitlines()[0]
    assert header.endswith(",observer_rms_error,bound_violation,active_constraints")
    from smcilc.reports.campaign_figures import input_figure

    ax = input_figure(data, [0, data.n_trials - 1], "learned input").axes[0]
    bound_lines = [line for line in ax.get_lines() if line.get_linestyle() == ":"]
    assert sorted(float(line.get_ydata()[0]) for line in bound_lines) == [-U_MAX, U_MAX]
    assert all("declared" in line.get_label() for line in bound_lines)
    np.testing.assert_array_equal(ax.get_lines()[1].get_ydata(), u[-1])
    no_bounds = load_campaign(write_results(constrained, tmp_path / "nb"))
    no_bounds.manifest["gains"].pop("constraints")
    assert not [line for line in input_figure(no_bounds, [0], "x").axes[0].get_lines() if line.get_linestyle() == ":"]


def test_rate_limit_is_respected_and_reaches_the_best_feasible_error(saturating_fmu, tmp_path):
    import casadi as ca

    rate = 0.12
    result = run_campaign(load_scenario(_scenario(tmp_path, saturating_fmu, NORM_OPTIMAL + f"\ndu_max = {rate}",
                                                  trials=6)), in_process=True)
    u = result.signals["u"]
    assert np.max(np.abs(np.diff(u, axis=1))) <= rate * (1 + 1e-7)
    assert np.max(np.abs(u)) <= U_MAX * (1 + 1e-7)
    y_d, H = result.signals["y_d"], _plant_matrix(N)
    D = np.diff(np.eye(N), axis=0)
    A = np.vstack([np.eye(N), D])
    qp = {"h": ca.DM(H.T @ H).sparsity(), "a": ca.DM(A).sparsity()}
    solver = ca.conic("best", "qpoases", qp, {"printLevel": "none"})
    lba = np.r_[np.full(N, -U_MAX), np.full(N - 1, -rate)]
    sol = solver(h=H.T @ H + 1e-12 * np.eye(N), g=-H.T @ y_d, a=A, lba=lba, uba=-lba)
    best_rms = _rms(y_d - H @ np.asarray(sol["x"]).ravel())
    assert result.metrics["rms"][-1] <= best_rms * (1 + 1e-4)
    assert result.metrics["rms"][-1] >= best_rms * (1 - 1e-6)  # no input inside the bounds does better
    assert np.all(np.diff(result.metrics["rms"]) <= 1e-9)
    assert result.metrics["active_constraints"][-1] > 0
    assert result.manifest["gains"]["constraints"]["sources"]["du_max"] == "given"


@pytest.mark.parametrize(("law", "name"), [('kind = "p"\ngamma = 2.0', "p"), ('kind = "qfilter"', "qfilter")])
def test_projected_laws_stay_in_range_and_do_not_beat_the_best_feasible_error(saturating_fmu, tmp_path, law, name):
    from scipy.optimize import lsq_linear

    result = run_campaign(load_scenario(_scenario(tmp_path, saturating_fmu, law + "\nproject = true", trials=6)),
                          in_process=True)
    u = result.signals["u"]
    assert np.max(np.abs(u)) == pytest.approx(U_MAX, abs=1e-15)  # clipped: exactly at the bound where it would leave
    assert np.all(result.metrics["bound_violation"] == 0.0)
    record = result.manifest["law"]
    assert record["law"] == name and record["projection"]["heuristic"] is True
    assert record["projection"]["max_projection"] > 0
    assert "projected onto them (a heuristic)" in run_summary(result)
    H, y_d = _plant_matrix(N), result.signals["y_d"]
    best_rms = _rms(y_d - H @ lsq_linear(H, y_d, bounds=(-U_MAX, U_MAX), method="bvls", tol=1e-14).x)
    assert result.metrics["rms"][-1] > 1.01 * best_rms  # the heuristic stalls above it (measured: 6 % for qfilter)


def test_output_bounds_no_input_can_meet_are_bad_input(saturating_fmu, tmp_path, capsys):
    # y(1) = 0.2 u(0) <= 0.2 inside the range: y_min = 0.5 leaves no input
    path = _scenario(tmp_path, saturating_fmu, NORM_OPTIMAL + "\ny_min = 0.5\ny_max = 2.0", trials=2)
    assert main(["run", str(path), "--quiet", "--in-process", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "law.y_min" in err[0] and "unreachable" in err[0], err
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_output_bounds_hold_on_the_plant(saturating_fmu, tmp_path):
    y_max = 0.6
    result = run_campaign(load_scenario(_scenario(tmp_path, saturating_fmu, NORM_OPTIMAL + f"\ny_max = {y_max}",
                                                  trials=4)), in_process=True)
    y = result.signals["y"]
    assert np.max(y[1:]) <= y_max + 1e-9  # the plant is linear inside the range: the prediction is exact
    assert np.max(y[1:]) == pytest.approx(y_max, abs=1e-9)


@pytest.mark.parametrize(("law", "key", "phrase"), [
    ("u_min = 2.0\nu_max = 1.0", "law.u_min", "above u_max"),
    ("du_max = 0.0", "law.du_max", "du_max > 0"),
    ("du_max = -1.0", "law.du_max", "du_max > 0"),
    ("y_min = 1.0\ny_max = 0.0", "law.y_min", "above y_max"),
    ('u_min = "lots"', "law.u_min", '"declared" or "none"'),
    ("u_max = true", "law.u_max", "finite number"),
    ("project = 1", "law.project", "true or false"),
    ("project = true", "law.project", "remove project"),
])
def test_bad_constraint_keys_name_the_key(tmp_path, law, key, phrase):
    path = _scenario(tmp_path, "x.fmu", NORM_OPTIMAL + "\n" + law)
    (tmp_path / "x.fmu").write_bytes(b"")
    with pytest.raises(ScenarioError, match=key) as info:
        load_scenario(path)
    assert phrase in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(("law", "key"), [
    ('kind = "p"\ngamma = 1.0\nu_max = 1.0', "law.u_max"),
    ('kind = "p"\ngamma = 1.0\nproject = true\ny_max = 1.0', "law.y_max"),
])
def test_bounds_on_a_law_that_takes_none(tmp_path, law, key):
    path = _scenario(tmp_path, "x.fmu", law)
    (tmp_path / "x.fmu").write_bytes(b"")
    with pytest.raises(ScenarioError, match=key):
        load_scenario(path)


def test_bounds_with_the_observer_are_refused_and_the_observer_keeps_norm_optimal_unconstrained(tmp_path):
    (tmp_path / "x.fmu").write_bytes(b"")
    observer = '\n[observer]\ngains = 0.2\nz0 = "zero"\nl = 0.0\n'
    bad = _scenario(tmp_path, "x.fmu", NORM_OPTIMAL + "\nu_max = 1.0" + observer, "bad")
    with pytest.raises(ScenarioError, match="law.u_max"):
        load_scenario(bad)
    ok = load_scenario(_scenario(tmp_path, "x.fmu", NORM_OPTIMAL + observer, "ok"))
    assert campaign_bounds(ok, {"name": "u", "min": -1.0, "max": 1.0}).enforced is False


def test_declared_range_resolution(tmp_path):
    (tmp_path / "x.fmu").write_bytes(b"")
    declared = {"name": "u", "min": -2.0, "max": 3.0}
    plain = load_scenario(_scenario(tmp_path, "x.fmu", NORM_OPTIMAL, "plain"))
    assert plain.law.constraints is None  # no key given: the identity of older scenarios stays
    b = campaign_bounds(plain, declared)
    assert (b.bounds.lower, b.bounds.upper, b.enforced) == (-2.0, 3.0, True)
    assert b.sources == {"u_min": "declared min of input 'u'", "u_max": "declared max of input 'u'"}
    assert campaign_bounds(plain, {"name": "u", "min": None, "max": None}).empty
    mixed = load_scenario(_scenario(tmp_path, "x.fmu", NORM_OPTIMAL + "\nu_max = 0.5", "mixed"))
    b = campaign_bounds(mixed, declared)
    assert (b.bounds.lower, b.bounds.upper) == (-2.0, 0.5) and b.sources["u_max"] == "given"
    clash = load_scenario(_scenario(tmp_path, "x.fmu", NORM_OPTIMAL + "\nu_min = 4.0", "clash"))
    with pytest.raises(InputError, match=r"law\.u_min.*declared max"):
        campaign_bounds(clash, declared)
    p_law = load_scenario(_scenario(tmp_path, "x.fmu", 'kind = "p"\ngamma = 1.0', "p"))
    watched = campaign_bounds(p_law, declared)
    assert watched.enforced is False and watched.bounds.upper == 3.0


def test_certificate_of_the_saturating_campaigns(saturating_runs):
    constrained, free = saturating_runs
    H = constrained.identification.H.toarray()
    checks = constrained_checks(H, constrained.signals["y_d"], constrained.signals["e"], constrained.signals["u"],
                                constrained.manifest["law"], uncertainty=constrained.identification.prediction_error)
    assert [c.status for c in checks] == ["pass"] * 4, [c.detail for c in checks]
    best = checks[3].values["best_feasible_rms"]  # the error that remains inside the range, on the identified H
    np.testing.assert_allclose(best, constrained.metrics["rms"][-1], rtol=1e-6)
    # the unconstrained campaign against the declared range its law ignored
    bounds = free.manifest["gains"]["constraints"]
    record = ConstrainedRecord(q=1.0, r=1e-4, s=0.0, u_min=bounds["u_min"], u_max=bounds["u_max"])
    check = check_bounds_respected(H, None, free.signals["e"], free.signals["u"], record)
    assert check.status == "fail" and check.values["max_violation"] > 3.0


def _resumes_bit_for_bit(make, updates=4):
    """The law rebuilt from its state after every cut gives the uninterrupted updates, byte for byte (the errors:
    the law run on the lifted model of the saturating actuator inside its range, e_k = y_d - H u_k)."""
    H = _plant_matrix(N)
    y_d = 1.3 * np.sin(2 * np.pi * np.arange(1, N + 1) / N)
    reference, u, errors, expected = make(), np.zeros(N), [], []
    for _ in range(updates):
        errors.append(y_d - H @ u)
        du = reference.update(errors[-1]).du
        expected.append(du.tobytes())
        u = u + du
    for cut in range(1, updates):
        law = make()
        for e in errors[:cut]:
            law.update(e)
        resumed = make()
        resumed.restore(law.state())
        assert [resumed.update(e).du.tobytes() for e in errors[cut:]] == expected[cut:], cut


def test_constrained_and_projected_laws_resume_bit_for_bit():
    H = _plant_matrix(N)
    y_d = 1.3 * np.sin(2 * np.pi * np.arange(1, N + 1) / N)
    _resumes_bit_for_bit(lambda: ConstrainedNormOptimalIlc(H, 1.0, 1e-3, bounds=InputBounds(-0.8, 0.8)))
    _resumes_bit_for_bit(lambda: ConstrainedNormOptimalIlc(H, 1.0, 1e-3, 0.01, y_d=y_d,
                                                           bounds=InputBounds(-0.8, 0.8, rate=0.2, y_upper=0.7)))
    _resumes_bit_for_bit(lambda: ProjectedLaw(PIlc(0.8), InputBounds(-0.8, 0.8, rate=0.3), N))
    q = zero_phase_lowpass(2, 0.4, N)
    _resumes_bit_for_bit(lambda: ProjectedLaw(QFilterIlc(N, q, Fir((0.3, 0.1), 1)), InputBounds(-0.8, 0.8), N))


def test_a_constrained_law_that_forgets_its_input_is_caught():
    class Forgetful(ConstrainedNormOptimalIlc):
        trial_state = ("solves",)

    with pytest.raises(AssertionError):
        _resumes_bit_for_bit(lambda: Forgetful(_plant_matrix(N), 1.0, 1e-3, bounds=InputBounds(-0.8, 0.8)), updates=3)


def test_verify_certifies_the_constrained_campaign_and_fails_the_unconstrained_one(saturating_fmu, tmp_path, capsys):
    constrained = _scenario(tmp_path, saturating_fmu, NORM_OPTIMAL, "vc", trials=4)
    assert main(["verify", str(constrained), "--out", str(tmp_path / "vc"), "--quiet"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the summary wraps at the terminal's width
    assert "constrained ILC: reaches the best error" in out  # a table cell wraps: the rest is on its next row
    cert = __import__("json").loads((tmp_path / "vc" / "certificate.json").read_text())
    statuses = {c["name"]: c["status"] for c in cert["checks"]}
    best = next(c for c in cert["checks"] if c["name"].startswith("constrained ILC: reaches the best error"))
    assert "RMS 0.2933" in best["detail"]  # a passed check's detail: in the certificate and the report
    assert [s for n, s in statuses.items() if n.startswith("constrained ILC")] == ["pass"] * 4
    assert cert["law"]["error_floor"]["rms"] == pytest.approx(0.2933, abs=1e-4)  # learns uses the best feasible
    assert main(["verify", "--recheck", str(tmp_path / "vc" / "certificate.json")]) == 0
    free = _scenario(tmp_path, saturating_fmu, NORM_OPTIMAL + '\nu_min = "none"\nu_max = "none"', "vf", trials=4)
    assert main(["verify", str(free), "--out", str(tmp_path / "vf"), "--quiet"]) == 1  # stalls on the saturated plant
    out = " ".join(capsys.readouterr().out.split())
    verdict = out[out.index("vf (norm_optimal)"):].split(" answer ")[0]  # the verdict comes first, then the answers
    assert "FAIL" in verdict and "learns: no" in verdict, verdict


def test_the_regression_baseline_compares_the_active_set(saturating_runs):
    from smcilc.cosim.regress.baseline import CaseData
    from smcilc.cosim.regress.compare import Tolerances, compare_case

    constrained, free = saturating_runs
    bounds = constrained.manifest["gains"]["constraints"]
    u = constrained.signals["u"][-1]

    def case(u_last, record_bounds=bounds):
        record = {"summary": constrained.summary, "gains": {"gamma": None, "l": None}, "certificate": None,
                  **({"bounds": record_bounds} if record_bounds is not None else {})}
        return CaseData("c", record, constrained.metrics["rms"], np.asarray(u_last), {})

    def active(current, baseline):
        return [c for c in compare_case(current, baseline, Tolerances()) if c.name == "active set"]

    same = active(case(u), case(u.copy()))
    assert len(same) == 1 and same[0].passed and "samples at a bound" in same[0].detail
    moved = u.copy()
    moved[np.argmax(np.abs(u) < 0.9)] = 1.0  # one more sample at the upper bound
    changed = active(case(moved), case(u))
    assert len(changed) == 1 and not changed[0].passed and "entered" in changed[0].detail
    assert not active(case(u), case(u, {**bounds, "u_max": 0.9}))[0].passed  # other bounds
    assert active(case(u, None), case(u, None)) == []  # no bounds: no comparison (older baselines unchanged)


def test_init_writes_the_declared_range(saturating_fmu, tmp_path):
    out = tmp_path / "init.toml"
    assert main(["init", saturating_fmu, "--input", "u", "--output", "y", "--out", str(out)]) == 0
    text = out.read_text()
    assert "# the input 'u' declares its range (u_min = -1.0, u_max = 1.0)" in text
    assert "\n# u_min = -1.0\n# u_max = 1.0\n" in text
    assert load_scenario(out).law.kind == "auto"  # the written scenario loads as it is
    edited = tmp_path / "edited.toml"  # the bound lines uncommented under a projected P-type law
    edited.write_text(text.replace('kind = "auto"  ', 'kind = "p"\nproject = true  ', 1)
                      .replace("\n# u_min = -1.0\n# u_max = 1.0\n", "\nu_min = -1.0\nu_max = 1.0\n"))
    cfg = load_scenario(edited).law.constraints
    assert (cfg.u_min, cfg.u_max, cfg.project) == (-1.0, 1.0, True)


def test_bounds_on_a_plant_with_several_channels_are_refused(tmp_path):
    (tmp_path / "x.fmu").write_bytes(b"")
    path = tmp_path / "mimo.toml"
    path.write_text('trials = 2\nhorizon = 12\n[plant]\nfmu = "x.fmu"\ninput = ["u[1]", "u[2]"]\n'
                    'output = ["y[1]", "y[2]"]\ndisturbance = ""\n[reference]\nkind = "expression"\n'
                    'expression = ["sin(t)", "1 - cos(t)"]\n[law]\nkind = "norm_optimal"\nr_weight = 1e-3\n'
                    "u_max = 1.0\n")
    with pytest.raises(ScenarioError, match=r"law\.u_max.*one input and one output"):
        load_scenario(path)
    path.write_text(path.read_text().replace("u_max = 1.0\n", ""))
    assert load_scenario(path).law.constraints is None  # the same scenario without the bound loads
