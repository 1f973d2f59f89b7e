"""Plants with several inputs and outputs: the bundled two-axis stage and a pythonfmu3 FMU with array channels.

The block-lifted H identified from the FMUs against the operators computed here from each plant's own equations,
structured (block-Toeplitz) against dense, MIMO learning against independent per-channel learners (measured),
the scenario written by ``init``, the result files per channel, resume, and the one-line refusals.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.instance import FmuInstance
from smcilc.cosim.fmi.plant import FmuPlant
from smcilc.cosim.ilc.amplitude import InputRange
from smcilc.cosim.ilc.channel_identify import identify_channels
from smcilc.cosim.ilc.lifted import BlockToeplitzOperator, DenseOperator
from smcilc.cosim.scenario import ScenarioError, bundled_scenarios, load_scenario

FMU_SOURCES = Path(__file__).parent / "fmu_sources"
SCENARIOS = bundled_scenarios()


@pytest.fixture(scope="session")
def coupled3(tmp_path_factory):
    """The pythonfmu3 plant of tests/fmu_sources/Coupled3.py (array input u[2], array output y[2]) and its
    matrices."""
    from pythonfmu3.builder import FmuBuilder

    out = tmp_path_factory.mktemp("coupled3")
    path = FmuBuilder.build_FMU(FMU_SOURCES / "Coupled3.py", dest=out)
    spec = importlib.util.spec_from_file_location("coupled3_source", FMU_SOURCES / "Coupled3.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return str(path), {k: np.array(v) for k, v in module.MATRICES.items()}


def stage_model(specs):
    """The two-axis stage, stated here from its equations (spec ``source``) and discretised exactly (zero-order
    hold, matrix exponential): ``x+ = Ad x + Bd [u1, u2, tau]``, ``x = [y1, y2, q_f, v1, v2, v_f]``."""
    spec = specs["two_axis_stage"]
    p = {q.name: q.value for q in spec.parameters}
    m1, m2, mf, b1, b2, kf, cf = (p[k] for k in ("m1", "m2", "m_frame", "b1", "b2", "k_frame", "c_frame"))
    frame_x = np.array([0.0, 0.0, -kf, b1, b2, -cf]) / mf  # q_f'' from the state ...
    frame_u = np.array([-1.0, -1.0, 0.0]) / mf  # ... and from u1, u2, tau
    a, b = np.zeros((6, 6)), np.zeros((6, 3))
    a[0, 3] = a[1, 4] = a[2, 5] = 1.0
    a[5], b[5] = frame_x, frame_u
    a[3], b[3] = -frame_x, -frame_u  # y_i'' = (force_i - b_i v_i) / m_i - q_f''
    a[4], b[4] = -frame_x, -frame_u
    a[3, 3] -= b1 / m1
    a[4, 4] -= b2 / m2
    b[3, 0] += 1.0 / m1
    b[3, 2] += 1.0 / m1
    b[4, 1] += 1.0 / m2
    m = scipy.linalg.expm(np.block([[a, b], [np.zeros((3, 9))]]) * spec.sample_time)
    return m[:6, :6], m[:6, 6:], np.asarray(spec.C, dtype=float)


def markov_blocks(a, b, c, n):
    """``G_k = C A^k B`` (k = 0..n-1), shape (n, p, m): y(t+1) = C x(t+1) answers u(t) with ``C B``."""
    out, x = np.empty((n, c.shape[0], b.shape[1])), b.copy()
    for k in range(n):
        out[k] = c @ x
        x = a @ x
    return out


def block_toeplitz_dense(g):
    """The (N p) x (N m) lower block-triangular Toeplitz matrix of Markov blocks ``g`` (N, p, m), time-major."""
    n, p, m = g.shape
    dense = np.zeros((n * p, n * m))
    for t in range(n):
        for s in range(t + 1):
            dense[t * p:(t + 1) * p, s * m:(s + 1) * m] = g[t - s]
    return dense


@pytest.mark.parametrize("version", [2, 3])
def test_two_axis_stage_matches_its_exact_discretisation(fmu_paths, specs, version):
    ad, bd, c = stage_model(specs)
    rng = np.random.default_rng(2)
    n = 100
    u, tau = rng.normal(size=(n, 2)), rng.normal(size=n)
    x, ref = np.zeros(6), np.empty((n, 4))
    for t in range(n):
        x = ad @ x + bd @ np.array([u[t, 0], u[t, 1], tau[t]])
        ref[t] = c @ x
    with FmuPlant(fmu_paths["two_axis_stage", version], input=["u1", "u2"], output=["y1", "y2", "v1", "v2"],
                  disturbance="tau") as plant:
        y = plant.trial(u, tau)
    assert y.shape == (n, 4)
    # RK4 with 10 sub-steps of 0.5 ms against the exact hold: measured 3.3e-9 of each output's range at most
    # (velocities); a wrong sign, mass or coupling term is off by orders of magnitude
    assert np.all(np.max(np.abs(y - ref), axis=0) <= 1e-7 * np.max(np.abs(ref), axis=0))
    # the coupling is strong where ILC acts first: in G_1 each force moves the other carriage by a quarter to a
    # third of what it moves its own (measured 0.25 and 0.34)
    g1 = markov_blocks(ad, bd[:, :2], c[:2], 1)[0]
    assert g1[0, 1] / g1[0, 0] > 0.2 and g1[1, 0] / g1[1, 1] > 0.3


@pytest.mark.parametrize("plant", ["two_axis_stage", "coupled3"])
def test_block_toeplitz_H_equals_the_dense_H_and_the_plants_own(plant, fmu_paths, specs, coupled3):
    """One impulse per input (block-Toeplitz H) against one per input and sample (dense H) against C A^k B."""
    if plant == "two_axis_stage":
        path, inputs, outputs, n = fmu_paths["two_axis_stage", 3], ["u1", "u2"], ["y1", "y2"], 30
        ad, bd, c = stage_model(specs)
        expected = markov_blocks(ad, bd[:, :2], c[:2], n)
    else:
        (path, mats), inputs, outputs, n = coupled3, ["u[1]", "u[2]"], ["y[1]", "y[2]"], 12
        expected = markov_blocks(mats["A"], mats["B"], mats["C"], n)
    ranges = tuple(InputRange(name=i) for i in inputs)
    with FmuPlant(path, input=inputs, output=outputs, disturbance=None) as fmu:
        block = identify_channels(fmu, n, ranges, 1.0, structure="auto", output_names=tuple(outputs))
        dense = identify_channels(fmu, n, ranges, 1.0, structure="dense", output_names=tuple(outputs))
    assert isinstance(block.H, BlockToeplitzOperator) and isinstance(dense.H, DenseOperator)
    assert block.linear and block.time_invariant and block.relative_degree == 1
    H, D, E = np.asarray(block.H.toarray()), np.asarray(dense.H.toarray()), block_toeplitz_dense(expected)
    assert H.shape == D.shape == (2 * n, 2 * n)
    scale = np.max(np.abs(E))
    assert np.max(np.abs(H - D)) <= 1e-10 * scale
    # the exact hold against RK4 (the stage) or exact arithmetic (coupled3): 1e-8, and a dropped coupling block fails
    assert np.max(np.abs(H - E)) <= 1e-8 * scale
    uncoupled = E.copy()
    uncoupled[0::2, 1::2] = 0.0
    assert np.max(np.abs(H - uncoupled)) > 1e-2 * scale


def test_block_toeplitz_products_by_fft_equal_the_dense_matrix():
    rng = np.random.default_rng(4)
    for n in (7, 600):  # direct convolution, and FFT above DIRECT_CONVOLUTION_MAX_N = 512
        g = rng.normal(size=(n, 3, 2)) * np.exp(-0.01 * np.arange(n))[:, None, None]
        op, dense = BlockToeplitzOperator(g), block_toeplitz_dense(g)
        v, w = rng.normal(size=n * 2), rng.normal(size=n * 3)
        np.testing.assert_allclose(op @ v, dense @ v, rtol=0, atol=1e-11 * np.max(np.abs(dense @ v)))
        np.testing.assert_allclose(op.rmatvec(w), dense.T @ w, rtol=0, atol=1e-11 * np.max(np.abs(dense.T @ w)))
        assert op.nbytes <= 4 * g.nbytes  # O(N m p) (the blocks and their transforms), not (N p) x (N m)


def _trials_to(rms: np.ndarray, fraction: float) -> int | None:
    hits = np.flatnonzero(rms <= fraction * rms[0])
    return int(hits[0]) if hits.size else None


def test_the_coupled_plant_learns_with_mimo_ilc_and_not_with_independent_learners():
    """Norm-optimal ILC on the whole H against one learner per axis on its own H_ii (coupling = "diagonal")."""
    full = load_scenario(SCENARIOS["two_axis_norm_optimal"]).replace(trials=60)
    diagonal = load_scenario(SCENARIOS["two_axis_norm_optimal_diagonal"]).replace(trials=60)
    assert diagonal.law.coupling == "diagonal" and full.law.coupling == "full"
    a, b = (run_campaign(s, keep_signals=False, in_process=True).metrics for s in (full, diagonal))
    # measured (RMS / initial RMS): full 3.9e-4 at trial 1, then down monotonically to 1.9e-5 at trial 59;
    # the independent learners 9.0e-4 at trial 1, least 2.2e-4 at trial 4, then the coupling they leave out
    # makes them diverge, about 10x per 20 trials: 0.11 at trial 59 (8.8 at trial 99)
    assert _trials_to(a["rms"], 1e-3) == 1 and np.all(np.diff(a["rms"]) < 0)
    assert a["rms"][-1] <= 3e-5 * a["rms"][0]
    assert int(np.argmin(b["rms"])) <= 10 and b["rms"][-1] >= 100 * np.min(b["rms"])
    assert b["rms"][-1] >= 1e3 * a["rms"][-1]
    for i in (1, 2):  # each output on its own, too
        assert a[f"rms_{i}"][-1] <= 1e-4 * a[f"rms_{i}"][0] and b[f"rms_{i}"][-1] >= 1e3 * a[f"rms_{i}"][-1]


def test_init_with_several_inputs_and_outputs_writes_a_mimo_scenario_that_learns(tmp_path, fmu_paths, capsys):
    scenario = tmp_path / "stage.toml"
    fmu = fmu_paths["two_axis_stage", 3]
    assert main(["init", fmu, "--input", "u1", "--input", "u2", "--output", "y1", "--output", "y2",
                 "--out", str(scenario)]) == 0
    text = scenario.read_text()
    assert 'input = ["u1", "u2"]' in text and 'output = ["y1", "y2"]' in text and 'kind = "norm_optimal"' in text
    loaded = load_scenario(scenario)
    assert loaded.plant.inputs == ("u1", "u2") and len(loaded.reference.expression) == 2
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet", "--in-process"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    rms = np.array([float(r["rms"]) for r in rows])
    assert len(rows) == loaded.trials and _trials_to(rms, 1e-3) is not None  # measured: trial 1 of 17
    assert rms[-1] <= 1e-6 * rms[0]  # init predicted the trials to 1e-6 on the identified H (measured 2.8e-7)
    capsys.readouterr()
    assert main(["init", fmu, "--input", "u1", "--input", "u1", "--output", "y1", "--out",
                 str(tmp_path / "twice.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "plant.input" in err and "'u1' is given twice" in err and len(err.splitlines()) == 1


def test_result_files_have_a_column_per_output_and_a_channel_axis(tmp_path, coupled3):
    path, mats = coupled3
    scenario = tmp_path / "c3.toml"
    scenario.write_text(f'name = "c3"\ntrials = 6\nhorizon = 12\n[plant]\nfmu = "{path}"\ninput = ["u[1]", "u[2]"]\n'
                        'output = ["y[1]", "y[2]"]\ndisturbance = ""\n[reference]\nkind = "expression"\n'
                        'expression = ["sin(t)", "1 - cos(t)"]\n[law]\nkind = "p"\ngamma = "auto"\n')
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet", "--in-process"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert list(rows[0])[-2:] == ["rms_1", "rms_2"] and len(rows) == 6
    with np.load(out / "signals.npz") as z:
        u, y, e, y_d, t = z["u"], z["y"], z["e"], z["y_d"], z["t"]
    assert u.shape == (6, 12, 2) and y.shape == e.shape == (6, 12, 2) and y_d.shape == (12, 2)
    np.testing.assert_allclose(y_d, np.column_stack([np.sin(t), 1 - np.cos(t)]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(e, y_d - y, rtol=0, atol=0)
    for k, row in enumerate(rows):
        assert float(row["rms"]) == pytest.approx(np.sqrt(np.mean(e[k] ** 2)), rel=1e-14)
        for i in (0, 1):
            assert float(row[f"rms_{i + 1}"]) == pytest.approx(np.sqrt(np.mean(e[k, :, i] ** 2)), rel=1e-14)
    # each trial's output is the plant's own: y = H u with H from C A^k B (zero initial state)
    H = block_toeplitz_dense(markov_blocks(mats["A"], mats["B"], mats["C"], 12))
    np.testing.assert_allclose(y[3].reshape(-1), H @ u[3].reshape(-1), rtol=0, atol=1e-12 * np.max(np.abs(y[3])))
    manifest = json.loads((out / "manifest.json").read_text())
    gamma = np.array(manifest["gains"]["gamma"])
    assert gamma.shape == (2, 2)  # beta pinv(G_1): G_1 Gamma = beta I
    np.testing.assert_allclose(mats["C"] @ mats["B"] @ gamma, manifest["gains"]["design"]["beta"] * np.eye(2),
                               atol=1e-9)
    from smcilc.reports.campaign_figures import channel_figure
    from smcilc.reports.results import ResultError, load_campaign

    campaign = load_campaign(out)
    assert campaign.outputs == ("y[1]", "y[2]") and campaign.inputs == ("u[1]", "u[2]")
    np.testing.assert_array_equal(campaign.channel_rms[:, 1], [float(r["rms_2"]) for r in rows])
    left, right = channel_figure(campaign, "c3").axes
    assert [line.get_label() for line in left.lines] == ["y[1]", "y[2]", "all outputs"]
    np.testing.assert_array_equal(right.lines[1].get_ydata(), u[-1, :, 1])
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("signals.npz", "manifest.json"):
        (broken / name).write_bytes((out / name).read_bytes())
    (broken / "metrics.csv").write_text("\n".join(",".join(r.split(",")[:-1]) for r in
                                                  (out / "metrics.csv").read_text().splitlines()) + "\n")
    with pytest.raises(ResultError, match=r"metrics.csv.*rms_1 .. rms_2.*missing rms_2"):
        load_campaign(broken)
    assert main(["export", str(out), "--format", "csv", "--out", str(tmp_path / "u.csv")]) == 0
    exported = list(csv.reader((tmp_path / "u.csv").open()))
    assert exported[0] == ["time", "u[1]", "u[2]"]
    assert [float(x) for x in exported[1][1:]] == u[-1, 0].tolist()


def test_a_mimo_campaign_resumed_after_ctrl_c_writes_the_uninterrupted_files(tmp_path, monkeypatch, coupled3):
    path, _ = coupled3
    scenario = tmp_path / "c3.toml"
    scenario.write_text(f'name = "c3"\ntrials = 8\nhorizon = 10\n[plant]\nfmu = "{path}"\ninput = ["u[1]", "u[2]"]\n'
                        'output = ["y[1]", "y[2]"]\ndisturbance = ""\n[reference]\nkind = "expression"\n'
                        'expression = ["sin(t)", "t"]\n[law]\nkind = "norm_optimal"\nr_weight = [1e-3, 2e-3]\n')
    args = ["--quiet", "--in-process", "--checkpoint-every", "1e-9"]
    assert main(["run", str(scenario), "--out", str(tmp_path / "a"), *args]) == 0
    calls, original = [], FmuInstance.trial

    def interrupted(self, u, *rest, **kwargs):
        calls.append(1)
        if len(calls) == 24:  # identification (16 trials and the self-check), then a few campaign trials
            raise KeyboardInterrupt
        return original(self, u, *rest, **kwargs)

    monkeypatch.setattr(FmuInstance, "trial", interrupted)
    assert main(["run", str(scenario), "--out", str(tmp_path / "b"), *args]) == 130
    state = json.loads((tmp_path / "b" / "checkpoint" / "state.json").read_text())
    assert 0 < state["k"] < 8
    monkeypatch.undo()
    assert main(["run", str(scenario), "--out", str(tmp_path / "b"), *args, "--resume"]) == 0
    for name in ("metrics.csv", "signals.npz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


BASE = """name = "m"
trials = 3
horizon = 10
[plant]
bundled = "two_axis_stage"
input = ["u1", "u2"]
output = ["y1", "y2"]
[reference]
kind = "expression"
expression = ["t", "2 * t"]
[law]
kind = "norm_optimal"
r_weight = 1e-6
"""

BAD = [
    ('input = ["u1", "u2"]', 'input = ["u1", "u1"]', "plant.input", "'u1' is listed twice"),
    ('input = ["u1", "u2"]', "input = []", "plant.input", "non-empty list"),
    ('expression = ["t", "2 * t"]', 'expression = ["t", "2 * t", "3 * t"]', "reference.expression",
     "expected 2 (one per output"),
    ('expression = ["t", "2 * t"]', 'expression = "t"', "reference.expression", "expected 2 (one per output"),
    ('kind = "expression"\nexpression = ["t", "2 * t"]', 'kind = "paper_gantry"', "reference.kind",
     "give one reference per output"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "smc"\nalpha = 0.5', "law.kind",
     "SMC-ILC law is defined by the paper for single-input single-output plants"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "armstrong"\nalpha = 0.5', "law.kind",
     "single-input single-output plants"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "p"\ngamma = [[1.0, 2.0]]', "law.gamma", "2 x 2 gain matrix"),
    ('r_weight = 1e-6', "r_weight = [[1.0, 2.0], [2.0, 1.0]]", "law.r_weight", "symmetric positive definite"),
    ('r_weight = 1e-6', "r_weight = [1.0, -1.0]", "law.r_weight", "a list of 2 numbers > 0"),
    ('output = ["y1", "y2"]\n[reference]\nkind = "expression"\nexpression = ["t", "2 * t"]',
     'output = ["y1", "y2", "v1"]\n[reference]\nkind = "expression"\nexpression = ["t", "2 * t", "0"]\n'
     '[disturbance]\nkind = "none"', "law.coupling", "as many inputs as outputs"),
    ('r_weight = 1e-6', 'r_weight = 1e-6\n[observer]\ngains = 0.5', "observer", "single-input single-output"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "qfilter"\ncoupling = "diagonal"', "law.coupling",
     "learns on the whole H"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "qfilter"\nlearning_gain = [[1.0]]', "law.learning_gain",
     "2 x 2 gain matrix"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "qfilter"\nlead = 10', "law.lead", "0 <= lead <= 9"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "model_inverse"\nlearning_rate = 2.5', "law.learning_rate",
     "2"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "model_inverse"\ngamma = 1.0', "law.gamma",
     "not used by law kind 'model_inverse'"),
    ('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "auto"', "law.kind", "not yet for several channels"),
]


@pytest.mark.parametrize(("old", "new", "key", "needle"), BAD)
def test_wrong_mimo_syntax_gets_one_line_naming_the_key(tmp_path, old, new, key, needle):
    text = BASE.replace(old, new, 1)
    if key == "law.coupling" and "coupling" not in new:  # three outputs: diagonal pairs need m = p
        text += 'coupling = "diagonal"\n'
    assert text != BASE
    good, path = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(BASE)
    path.write_text(text)
    assert load_scenario(good).plant.mimo  # the base is fine
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    message = str(exc.value)
    assert f"key '{key}'" in message and needle in message and "\n" not in message


def test_cli_refusals_of_a_mimo_scenario_are_exit_2_one_line(tmp_path, capsys):
    smc = tmp_path / "smc.toml"
    smc.write_text(BASE.replace('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "smc"\nalpha = 0.5'))
    p = tmp_path / "p.toml"
    p.write_text(BASE.replace('kind = "norm_optimal"\nr_weight = 1e-6', 'kind = "p"'))
    for args, needle in ((["run", str(smc)], "law.kind"), (["verify", str(p), "--out", str(tmp_path / "v")],
                                                           "plant.input")):
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "v").exists()  # refused before anything ran or was written
    assert re.search(r"verify certifies single-input single-output campaigns", err)


def test_a_coupled_h_pair_is_refused_as_the_same_element(coupled3):
    """Two names of one value (an array and its element) are refused naming the key."""
    from smcilc.cosim.fmi.variables import VariableError

    path, _ = coupled3
    with pytest.raises(VariableError, match=r"key 'plant.output': 'y\[1\]' is the output itself"):
        FmuPlant(path, input=["u[1]", "u[2]"], output=["y[1]", "y[1]"], disturbance=None)
    with pytest.raises(VariableError, match=r"key 'plant.disturbance'"):
        FmuPlant(path, input=["u[1]"], output=["y[1]", "y[2]"], disturbance="u[1]")


def test_a_regression_case_records_each_output_and_input(tmp_path):
    from smcilc.cosim.regress.baseline import read_case, write_case
    from smcilc.cosim.regress.case import run_scenario
    from smcilc.cosim.regress.compare import Expectations, Tolerances, judge

    scenario = load_scenario(SCENARIOS["two_axis_p"]).replace(trials=4, horizon=30)
    data = run_scenario("c", scenario, False, {"source": "two_axis_p", "hash": "h", "resolved": {}}, in_process=True)
    assert data.ok and data.record["channels"] == {"inputs": ["u1", "u2"], "outputs": ["v1", "v2"]}
    result = run_campaign(scenario, keep_signals=True, in_process=True)
    e = result.signals["e"]
    np.testing.assert_allclose(data.channel_rms, np.sqrt(np.mean(e ** 2, axis=1)), rtol=1e-14)
    assert np.array_equal(data.u, result.signals["u"][-1]) and data.u.shape == (30, 2)
    back = read_case(write_case(tmp_path / "c", data))
    assert judge(back, data, Tolerances(), Expectations()).verdict == "pass"
    # the plant fingerprint: the identified Markov blocks h_t[output, input], flat; a changed block fails
    fingerprint = data.record["plant"]
    assert fingerprint["structure"] == "block_toeplitz" and fingerprint["channels"] == [2, 2]
    blocks = data.plant.reshape(-1, 2, 2)
    np.testing.assert_array_equal(back.plant, data.plant)
    t, i, j = np.unravel_index(int(np.argmax(np.abs(blocks))), blocks.shape)
    moved = blocks.copy()
    moved[t, i, j] *= 1 + 1e-4
    changed = dataclasses.replace(data, plant=moved.ravel())
    verdict = judge(changed, back, Tolerances(), Expectations())
    plant = next(c for c in verdict.comparisons if c.name == "plant response")
    assert verdict.verdict == "fail" and not plant.passed and f"h[{t}][{i},{j}]" in plant.detail


def _random_blocks(n, p, m, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, p, m)) * 0.7 ** np.arange(n)[:, None, None] + np.eye(p, m)[None] * (np.arange(n) == 0)[
        :, None, None]


def test_mimo_qfilter_and_model_inverse_laws_follow_their_formulas():
    from smcilc.cosim.ilc.fir import Fir, zero_phase_lowpass
    from smcilc.cosim.ilc.mimo_laws import GainMatrixIlc, ModelInverseMimoIlc, QFilterMimoIlc
    from smcilc.cosim.mimo_design import block_symbol, filter_bound

    n, p, m = 16, 2, 3
    g = _random_blocks(n, p, m, 1)
    H, dense = BlockToeplitzOperator(g), block_toeplitz_dense(g)
    rng = np.random.default_rng(2)
    gamma, e, e2 = rng.normal(size=(m, p)), rng.normal(size=n * p), rng.normal(size=n * p)
    np.testing.assert_array_equal(QFilterMimoIlc(n, gamma, 0, Fir.identity()).update(e).du,
                                  GainMatrixIlc(gamma, n).update(e).du)
    # Q and a lead of 2, against the lifted matrices built here: u+ = Qb (u + Lb e)
    q = zero_phase_lowpass(2, 0.4, n)
    law = QFilterMimoIlc(n, gamma, 2, q)
    qb = np.kron(q.matrix(n), np.eye(m))
    lb = np.kron(np.eye(n, k=2), gamma)  # (L e)(t) = Gamma e(t + 2), zero past the end
    u1 = qb @ (lb @ e)
    np.testing.assert_allclose(law.update(e).du, u1, rtol=0, atol=1e-13)
    np.testing.assert_allclose(law.update(e2).du, qb @ (u1 + lb @ e2) - u1, rtol=0, atol=1e-13)
    # model-inverse: beta (H'H + eps I)^-1 H' e, by Cholesky and by CG
    expected = 0.7 * np.linalg.solve(dense.T @ dense + 1e-3 * np.eye(n * m), dense.T @ e)
    for solver in ("cholesky", "cg"):
        du = ModelInverseMimoIlc(H, 0.7, 1e-3, solver=solver).update(e).du
        np.testing.assert_allclose(du, expected, rtol=0, atol=1e-9 * np.max(np.abs(expected)))
    # the frequency-domain bound, against the symbol summed here at each grid frequency
    bound, at = filter_bound(block_symbol(BlockToeplitzOperator(g[:, :, :p])), gamma[:p], 1, q)
    symbol = sum(g[k, :, :p] * np.exp(-1j * at * k) for k in range(n))
    direct = np.linalg.norm(q.symbol(np.array([at]))[0].real * (np.eye(p) - gamma[:p] * np.exp(1j * at) @ symbol), 2)
    assert bound == pytest.approx(direct, rel=1e-12)
    with pytest.raises(ValueError, match="lead must be"):
        QFilterMimoIlc(n, gamma, n, q)
    with pytest.raises(ValueError, match="learning_rate"):
        ModelInverseMimoIlc(H, 2.0, 1e-3)


def test_qfilter_and_model_inverse_campaigns_on_the_coupled_stage(tmp_path):
    qf = load_scenario(SCENARIOS["two_axis_qfilter"]).replace(trials=30)
    result = run_campaign(qf, keep_signals=False, in_process=True)
    gains, rms = result.manifest["gains"], result.metrics["rms"]
    # measured: Q cut at 0.107 of Nyquist, bound 0.9987; the RMS falls to 1.9 % of the initial (Q's floor)
    assert gains["filter_bound"]["max_sigma"] <= 0.999 and 0 < gains["q_cutoff"] < 1
    assert result.manifest["law"]["trial_map"]["Q"]["per_input"] is True
    assert rms[-1] <= 0.05 * rms[0] and np.all(np.diff(rms) < 0)
    text = SCENARIOS["two_axis_norm_optimal"].read_text()
    (tmp_path / "mi.toml").write_text(text[:text.index("[law]")] + '[law]\nkind = "model_inverse"\n')
    mi = load_scenario(tmp_path / "mi.toml").replace(trials=5, horizon=60)
    assert mi.law.kind == "model_inverse"
    result = run_campaign(mi, keep_signals=False, in_process=True)
    rms = result.metrics["rms"]
    # measured: the rule picks eps = 1e-8 ||H||_2^2, and trial 1 is at 5.3e-6 of the initial RMS
    assert result.manifest["gains"]["regularisation_relative"] == 1e-8 and rms[1] <= 1e-5 * rms[0]


class StateSpacePlant:
    """A discrete plant stated here, x(t+1) = A x(t) + B(t) u(t) (+ 0.3 u_1(t)^2 on x_1 when ``square``), y = C x:
    the identification's checks per channel pair fed a plant whose every property is known."""

    A = np.array([[0.6, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 1.0, 0.0]])  # x_3 is x_2 one sample later
    B = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    C = np.array([[1.0, 0.0, 0.3], [0.2, 0.0, 1.0]])

    def __init__(self, varying: bool = False, square: bool = False) -> None:
        self.varying, self.square = varying, square

    def trial(self, u, tau=None, k=0, sample="end"):
        u = np.asarray(u, dtype=float)
        x, out = np.zeros(3), []
        for t in range(u.shape[0]):
            start = self.C @ x
            b = self.B.copy()
            if self.varying:  # input 1 reaches x_1 (so y_1, y_2) more strongly as the trial goes on
                b[0, 0] *= 1.0 + 0.5 * t / u.shape[0]
            x = self.A @ x + b @ u[t] + (np.array([0.3 * u[t, 0] ** 2, 0.0, 0.0]) if self.square else 0.0)
            out.append(start if sample == "start" else self.C @ x)
        return np.array(out)


def test_identification_checks_each_channel_pair():
    ranges, names = (InputRange(name="u1"), InputRange(name="u2")), ("y1", "y2")
    n = 12
    lti = identify_channels(StateSpacePlant(), n, ranges, 1.0, output_names=names)
    ch = lti.channels
    assert lti.structure == "block_toeplitz" and lti.linear and lti.time_invariant
    assert ch["relative_degrees"] == [[1, 2], [1, 2]] and lti.relative_degree == 1  # u2 reaches both via x_3 only
    expected = markov_blocks(StateSpacePlant.A, StateSpacePlant.B, StateSpacePlant.C, n)
    np.testing.assert_allclose(lti.H.markov, expected, rtol=0, atol=1e-12)
    assert all(pair["time_invariant"] for pair in ch["pairs"]) and len(ch["pairs"]) == 4
    varying = identify_channels(StateSpacePlant(varying=True), n, ranges, 1.0, output_names=names)
    assert varying.structure == "dense" and not varying.time_invariant and varying.linear
    failed = {f"{q['input']} -> {q['output']}" for q in varying.channels["pairs"] if not q["time_invariant"]}
    assert failed == {"u1 -> y1", "u1 -> y2"} and "time-invariance test failed on u1 -> y1" in varying.structure_reason
    square = identify_channels(StateSpacePlant(square=True), n, ranges, 1.0, output_names=names)
    assert square.structure == "dense" and not square.linear
    assert {o["output"] for o in square.channels["per_output"] if not o["linear"]} == {"y1", "y2"}
    assert square.structure_reason.startswith("linearity test failed on y1, y2")
