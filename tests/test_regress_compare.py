"""Each comparison of a case with its baseline, fed right and wrong inputs; verdicts and exit codes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smcilc.cosim.regress.baseline import BaselineError, CaseData, read_case, write_case
from smcilc.cosim.regress.compare import (
    Expectations,
    Tolerances,
    check_expectations,
    compare_certificate,
    compare_gains,
    compare_input,
    compare_plant,
    compare_rms,
    compare_scenario,
    compare_trials,
    judge,
)
from smcilc.cosim.regress.run import exit_status

TOL = Tolerances()
CURVE = 0.5 * 0.6 ** np.arange(60)  # converges to 1e-14 of the initial RMS: far below the floor at the end
MARKOV = 0.03 * 0.8 ** np.arange(20) * np.cos(0.7 * np.arange(20))  # a lightly damped impulse response


def fingerprint(values=MARKOV, structure="toeplitz", noise=1e-16, **extra) -> dict:
    return {"structure": structure, "relative_degree": 1, "N": len(values), "noise": noise,
            "values": "markov" if structure == "toeplitz" else "column_norms", "sha256": str(hash(tuple(values))),
            **extra}


def data(rms=CURVE, u=None, gains=None, summary=None, certificate=None, plant=MARKOV, plant_record=None) -> CaseData:
    rms = np.asarray(rms, dtype=float)
    u = np.sin(np.linspace(0, 3, 20)) if u is None else np.asarray(u, dtype=float)
    base = {"initial_rms": float(rms[0]), "final_rms": float(rms[-1]), "trials_to_10pct": 5, "trials_to_1pct": 10,
            "trials_run": rms.size, "diverged_at": None}
    scenario = {"hash": "h", "resolved": {"trials": 60, "law": {"kind": "p"}}}
    record = {"status": "ok", "scenario": scenario, "summary": {**base, **(summary or {})},
              "plant": plant_record or fingerprint(plant), "gains": gains or {"gamma": 2.5, "l": None},
              "certificate": certificate}
    return CaseData("c", record, rms, u, {"fmu": {"sha256": "s"}}, np.asarray(plant, dtype=float))


def test_rms_tube_ignores_round_off_and_values_below_the_floor():
    rng = np.random.default_rng(0)
    noisy = CURVE * (1 + 1e-13 * rng.standard_normal(CURVE.size))
    assert compare_rms(noisy, CURVE, TOL).passed
    tail = CURVE.copy()
    tail[-5:] = [1e-16, 3e-16, 2e-17, 5e-16, 1e-16]  # round-off level vs ~1e-12 .. 1e-14 in the baseline
    assert compare_rms(tail, CURVE, TOL).passed


def test_rms_tube_fails_a_shifted_convergence_and_a_small_factor():
    shifted = np.r_[CURVE[0], CURVE[:-1]]  # converging one trial later
    result = compare_rms(shifted, CURVE, TOL)
    assert not result.passed and result.direction == "worse" and "factor 1.667" in result.detail
    assert compare_rms(np.r_[CURVE[1:], CURVE[-1] * 0.6], CURVE, TOL).direction == "better"
    assert not compare_rms(CURVE * 1.03, CURVE, TOL).passed
    assert compare_rms(CURVE * 1.019, CURVE, TOL).passed
    assert compare_rms(CURVE * 1.03, CURVE, dataclasses.replace(TOL, rms_rtol=0.05)).passed


def test_rms_tube_floor_is_relative_and_absolute():
    wrong_tail = CURVE.copy()
    wrong_tail[-10:] *= 10  # 4e-11 and below: still under the floor 1e-9 x initial RMS = 5e-10
    assert compare_rms(wrong_tail, CURVE, TOL).passed
    assert not compare_rms(wrong_tail, CURVE, dataclasses.replace(TOL, rms_floor=1e-16)).passed
    assert compare_rms(CURVE * 3, CURVE, dataclasses.replace(TOL, rms_atol=10.0)).passed


def test_rms_tube_fails_on_length_nan_and_divergence():
    assert not compare_rms(CURVE[:40], CURVE, TOL).passed
    assert compare_rms(CURVE[:40], CURVE, TOL).direction == "worse"
    bad = CURVE.copy()
    bad[3] = np.nan
    assert not compare_rms(bad, CURVE, TOL).passed


def test_learned_input_relative_to_its_range():
    base = np.sin(np.linspace(0, 3, 20))  # range 1.0 (0 at t = 0, 1 near pi / 2)
    assert compare_input(base + 0.005, base, TOL).passed
    result = compare_input(base + 0.02, base, TOL)
    assert not result.passed and "0.02 of the baseline's range" in result.detail
    assert not compare_input(base[:-1], base, TOL).passed
    assert not compare_input(np.full(20, 1e-9), np.zeros(20), TOL).passed


def test_gains_within_rtol_and_none_only_equals_none():
    assert compare_gains({"gamma": 2.5001, "l": None}, {"gamma": 2.5, "l": None}, TOL).passed
    assert not compare_gains({"gamma": 2.51, "l": None}, {"gamma": 2.5, "l": None}, TOL).passed
    assert not compare_gains({"gamma": 2.5, "l": 0.1}, {"gamma": 2.5, "l": None}, TOL).passed
    assert not compare_gains({"gamma": 2.5, "l": -0.1}, {"gamma": 2.5, "l": 0.1}, TOL).passed


def test_trials_to_within_a_count():
    base = {"trials_to_1pct": 10}
    assert compare_trials({"trials_to_1pct": 11}, base, TOL, "trials_to_1pct", "1 %").passed
    slower = compare_trials({"trials_to_1pct": 12}, base, TOL, "trials_to_1pct", "1 %")
    assert not slower.passed and slower.direction == "worse"
    never = compare_trials({"trials_to_1pct": None}, base, TOL, "trials_to_1pct", "1 %")
    assert not never.passed and never.direction == "worse"
    assert compare_trials({"trials_to_1pct": None}, {"trials_to_1pct": None}, TOL, "trials_to_1pct", "1 %").passed


def test_certificate_statuses_must_be_equal():
    base = {"passed": False, "checks": {"a": "pass", "b": "fail"}}
    assert compare_certificate(base, base).passed
    better = compare_certificate({"passed": True, "checks": {"a": "pass", "b": "pass"}}, base)
    assert not better.passed and better.direction == "better" and "b: fail -> pass" in better.detail
    worse = compare_certificate({"passed": False, "checks": {"a": "fail", "b": "fail"}}, base)
    assert not worse.passed and worse.direction == "worse"
    assert not compare_certificate({"passed": False, "checks": {"a": "pass"}}, base).passed
    assert not compare_certificate({"passed": False, "checks": {"a": "pass", "b": "not_applicable"}}, base).passed
    assert not compare_certificate(None, base).passed


def test_expectations():
    case = data(certificate={"passed": False, "checks": {"a": "fail"}})
    assert check_expectations(case, Expectations(converge_to=1e-3))[0].passed
    assert not check_expectations(data(rms=np.full(10, 0.5)), Expectations(converge_to=0.5 - 1e-9))[0].passed
    diverged = data(summary={"diverged_at": 59})
    assert not check_expectations(diverged, Expectations(converge_to=1e-3))[0].passed
    assert not check_expectations(case, Expectations(certificate="pass"))[0].passed
    assert check_expectations(case, Expectations(certificate="fail"))[0].passed
    assert not check_expectations(data(certificate=None), Expectations(certificate="fail"))[0].passed
    assert check_expectations(case, Expectations(max_final_rms=1e-12))[0].passed
    assert not check_expectations(data(rms=CURVE[:10]), Expectations(max_final_rms=1e-3))[0].passed


def test_judge_verdicts_and_improvements():
    base = data()
    assert judge(data(), base, TOL, Expectations()).verdict == "pass"
    assert judge(data(), None, TOL, Expectations()).verdict == "new"
    other = data()
    other.record["scenario"]["resolved"] = {"trials": 61, "law": {"kind": "p"}}
    stale = judge(other, base, TOL, Expectations())
    assert stale.verdict == "stale" and "trials: 60 -> 61" in stale.comparisons[0].detail
    assert judge(data(), None, TOL, Expectations(max_final_rms=0.0)).verdict == "fail"
    faster = data(rms=np.r_[CURVE[1:], CURVE[-1] * 0.6], summary={"trials_to_1pct": 8})
    verdict = judge(faster, base, TOL, Expectations())
    assert verdict.verdict == "fail" and verdict.improved
    slower = data(rms=np.r_[CURVE[0], CURVE[:-1]])
    assert not judge(slower, base, TOL, Expectations()).improved
    assert not judge(faster, base, TOL, Expectations(max_final_rms=0.0)).improved


@pytest.mark.parametrize("change", ["plant", "gains", "input", "certificate"])
def test_improved_needs_every_comparison_but_the_rms_ones_to_pass(change):
    """A plant change that learning turns into a faster convergence is not an improvement (issue 21)."""
    certificate = {"passed": False, "checks": {"monotone": "fail"}}
    base = data(certificate=certificate)
    kwargs = {"rms": np.r_[CURVE[1:], CURVE[-1] * 0.6], "summary": {"trials_to_1pct": 8}, "certificate": certificate}
    assert judge(data(**kwargs), base, TOL, Expectations()).improved  # the RMS alone, for the better
    kwargs.update({"plant": {"plant": MARKOV * 1.01}, "gains": {"gains": {"gamma": 2.6, "l": None}},
                   "input": {"u": np.sin(np.linspace(0, 3, 20)) * 1.05},
                   "certificate": {"certificate": {"passed": True, "checks": {"monotone": "pass"}}}}[change])
    verdict = judge(data(**kwargs), base, TOL, Expectations())
    assert verdict.verdict == "fail" and not verdict.improved
    assert {"plant": "plant response", "gains": "gains", "input": "learned input",
            "certificate": "certificate"}[change] in {c.name for c in verdict.failures}


def test_plant_fingerprint_tube():
    base = data()
    same = compare_plant(data(), base, TOL)
    assert same.passed and same.share == 0.0 and "bit-identical" in same.detail
    round_off = compare_plant(data(plant=MARKOV * (1 + 1e-12)), base, TOL)
    assert round_off.passed and round_off.share < 1e-5
    scale = float(np.max(np.abs(MARKOV)))
    changed = MARKOV.copy()
    changed[4] += 3e-6 * scale  # 3x the default plant_rtol of 1e-6
    result = compare_plant(data(plant=changed), base, TOL)
    assert not result.passed and result.share == pytest.approx(3.0, rel=1e-6)
    assert result.detail.startswith("plant response changed by 3e-06 of max |h| (allowed 1e-06): h[4]")
    assert compare_plant(data(plant=changed), base, dataclasses.replace(TOL, plant_rtol=1e-5)).passed
    noisy = compare_plant(data(plant=changed, plant_record=fingerprint(changed, noise=1e-5 * scale)), base, TOL)
    assert noisy.passed and noisy.share == pytest.approx(0.3, rel=1e-6)  # the noise threshold widens the tube
    other_degree = data(plant_record={**fingerprint(), "relative_degree": 2})
    assert "relative_degree 1 -> 2" in compare_plant(other_degree, base, TOL).detail
    old = data()
    old.record["plant"] = None
    missing = compare_plant(data(), old, TOL)
    assert not missing.passed and "--update-baseline" in missing.detail


def test_dense_fingerprint_compares_column_and_matrix_norms():
    cols = np.linspace(1.0, 0.1, 20)
    norms = {"fro": 2.0, "two": 1.5, "one": 3.0, "inf": 2.5}
    base = data(plant=cols, plant_record=fingerprint(cols, "dense", norms=norms))
    assert compare_plant(data(plant=cols, plant_record=fingerprint(cols, "dense", norms=norms)), base, TOL).passed
    moved = fingerprint(cols, "dense", norms={**norms, "two": 1.5 * (1 + 1e-4)})
    result = compare_plant(data(plant=cols, plant_record=moved), base, TOL)
    assert not result.passed and "||H||_two" in result.detail
    assert not compare_plant(data(plant=cols, plant_record=fingerprint(cols)), base, TOL).passed  # dense -> toeplitz


def test_plant_fingerprint_on_real_identifications():
    """The fingerprint of an identified H (Toeplitz and dense) fails for a 0.1 % change of a model parameter."""
    from smcilc.cosim.ilc.identify import identify
    from smcilc.cosim.ilc.lifted import lifted_matrix, markov_parameters
    from smcilc.cosim.regress.compare import compare_plant as compare
    from smcilc.cosim.regress.fingerprint import plant_fingerprint

    A, B, C = np.array([[1.607, 1.0], [-0.6086, 0.0]]), np.array([1.239, -0.9282]), np.array([1.0, 0.0])

    class Lifted:  # a plant that is its own lifted model (the identification of an FMU runs the same code)
        def __init__(self, gain, bend=0.0):
            self.H, self.bend = gain * lifted_matrix(markov_parameters(A, B, C, 30)), bend

        def trial(self, u, tau=None, k=0, sample="end"):
            y = self.H @ u[:30] + self.bend * np.tanh(self.H @ u[:30])
            return np.r_[0.0, y[:-1]] if sample == "start" else y

    def case(plant, structure):
        record, values = plant_fingerprint(identify(plant, 30, structure=structure))
        return data(plant=values, plant_record=record)

    for structure in ("toeplitz", "dense"):
        base = case(Lifted(1.0, 0.1 if structure == "dense" else 0.0), structure)
        assert base.record["plant"]["structure"] == structure
        assert compare(case(Lifted(1.0, 0.1 if structure == "dense" else 0.0), structure), base, TOL).passed
        changed = compare(case(Lifted(1.001, 0.1 if structure == "dense" else 0.0), structure), base, TOL)
        assert not changed.passed and changed.share > 100


def test_exit_status_order():
    assert exit_status(["pass", "new"]) == 0
    assert exit_status(["pass", "fail"]) == 1
    assert exit_status(["pass", "stale"]) == 1  # a stale baseline needs review, like a failure
    assert exit_status(["fail", "stale", "error"]) == 3


def test_scenario_comparison_names_changed_keys_and_tolerates_new_ones():
    base = {"trials": 10, "plant": {"fmi": 2}, "law": {"gamma": "auto"}}
    assert compare_scenario(base, base).passed
    added = compare_scenario({**base, "plant": {"fmi": 2, "lifted_model": "auto"}}, base)
    assert added.passed and "plant.lifted_model = 'auto'" in added.detail
    changed = compare_scenario({**base, "plant": {"fmi": 3}}, base)
    assert not changed.passed and "plant.fmi: 2 -> 3" in changed.detail
    gone = compare_scenario({"trials": 10, "plant": {"fmi": 2}}, base)
    assert not gone.passed and "law.gamma" in gone.detail


def test_case_folder_round_trip_is_exact(tmp_path):
    case = data(rms=CURVE * np.pi, certificate={"passed": True, "checks": {"x": "pass"}})
    write_case(tmp_path / "c", case)
    (tmp_path / "c" / "leftover.npz").write_bytes(b"x")
    write_case(tmp_path / "c", case)
    assert not (tmp_path / "c" / "leftover.npz").exists()
    back = read_case(tmp_path / "c")
    assert np.array_equal(back.rms, case.rms) and np.array_equal(back.u, case.u)
    assert np.array_equal(back.plant, case.plant) and (tmp_path / "c" / "plant.csv").read_text().startswith(
        "index,markov\n0,0.03\n")
    assert back.record == case.record and back.sidecar == case.sidecar


def test_format_1_case_folder_reads_without_a_fingerprint(tmp_path):
    case = data()
    case.record["plant"] = None
    write_case(tmp_path / "c", case)
    record = tmp_path / "c" / "record.json"
    record.write_text(record.read_text().replace('"format_version": 2', '"format_version": 1'))
    back = read_case(tmp_path / "c")
    assert back.plant.size == 0 and not (tmp_path / "c" / "plant.csv").exists()
    assert not compare_plant(data(), back, TOL).passed


@pytest.mark.parametrize(("file", "text", "needle"), [
    ("record.json", "{", "not readable JSON"),
    ("record.json", '{"format_version": 9, "case": "c", "status": "ok", "scenario": {}}', "format_version"),
    ("rms.csv", "iteration,rms\n0,1.0\n2,0.5\n", "must count"),
    ("input.csv", "t,u\n0,1\n", "expected the header sample,u"),
    ("plant.csv", "sample,h\n0,1\n", "expected the header index,markov"),
    ("plant.csv", None, "file is missing"),
    ("sidecar.json", None, "file is missing"),
])
def test_malformed_case_folder_names_the_file(tmp_path, file, text, needle):
    write_case(tmp_path / "c", data())
    if text is None:
        (tmp_path / "c" / file).unlink()
    else:
        (tmp_path / "c" / file).write_text(text)
    with pytest.raises(BaselineError, match=needle) as exc:
        read_case(tmp_path / "c")
    assert file in str(exc.value)


def mimo_data(per_output, u, gamma) -> CaseData:
    """A case of a plant with two inputs and two outputs: RMS per output (K, 2), u (N, 2), a gain matrix."""
    per_output = np.asarray(per_output, dtype=float)
    case = data(rms=np.sqrt(np.mean(per_output ** 2, axis=1)), gains={"gamma": gamma, "l": None})
    case.record["channels"] = {"inputs": ["u1", "u2"], "outputs": ["y1", "y2"]}
    return dataclasses.replace(case, u=np.asarray(u, dtype=float), channel_rms=per_output)


def test_mimo_case_compares_each_output_and_each_input(tmp_path):
    per_output = np.column_stack([CURVE, 0.3 * 0.7 ** np.arange(60)])
    u = np.column_stack([np.sin(np.linspace(0, 3, 20)), 0.01 * np.cos(np.linspace(0, 3, 20))])
    base = mimo_data(per_output, u, [[1.0, 0.2], [0.1, 2.0]])
    write_case(tmp_path / "c", base)
    assert (tmp_path / "c" / "rms.csv").read_text().splitlines()[0] == "iteration,rms,rms_1,rms_2"
    assert (tmp_path / "c" / "input.csv").read_text().splitlines()[0] == "sample,u_1,u_2"
    back = read_case(tmp_path / "c")
    assert np.array_equal(back.channel_rms, per_output) and np.array_equal(back.u, u)
    assert np.array_equal(back.rms, base.rms)
    assert judge(back, base, TOL, Expectations()).verdict == "pass"
    # output 2 converges a trial later: its own tube fails and names it, though the total barely moves
    late = per_output.copy()
    late[:, 1] = np.r_[late[0, 1], late[:-1, 1]]
    verdict = judge(mimo_data(late, u, [[1.0, 0.2], [0.1, 2.0]]), base, TOL, Expectations())
    failed = {c.name for c in verdict.comparisons if not c.passed}
    assert verdict.verdict == "fail" and "rms tube y2" in failed and "rms tube y1" not in failed
    # the second input is 1/100 of the first: 2 % of its own range fails, though it is 0.02 % of the first's
    moved = u.copy()
    moved[:, 1] += 0.02 * np.ptp(u[:, 1])
    result = compare_input(moved, u, TOL, ("u1", "u2"))
    assert not result.passed and "of u2" in result.detail
    assert compare_input(u + 1e-6 * np.ptp(u[:, 1]), u, TOL, ("u1", "u2")).passed
    # a gain matrix: the largest element difference relative to the largest element
    assert compare_gains({"gamma": [[1.0, 0.2], [0.1, 2.0 * (1 + 5e-4)]], "l": None}, base.record["gains"], TOL).passed
    wrong = compare_gains({"gamma": [[1.0, 0.2], [0.1, 2.01]], "l": None}, base.record["gains"], TOL)
    assert not wrong.passed and "matrix" in wrong.detail
    assert not compare_gains({"gamma": [[1.0, 0.2]], "l": None}, base.record["gains"], TOL).passed
    assert not compare_gains({"gamma": 1.0, "l": None}, base.record["gains"], TOL).passed


@pytest.mark.parametrize(("file", "text", "needle"), [
    ("rms.csv", "iteration,rms,rms_2\n0,1.0,1.0\n", "expected the header iteration,rms"),
    ("input.csv", "sample,u_1\n0,1\n", "expected the header sample,u"),
    ("input.csv", "sample,u,u_2\n0,1,2\n", "expected the header sample,u"),
])
def test_malformed_mimo_case_folder_names_the_file(tmp_path, file, text, needle):
    write_case(tmp_path / "c", data())
    (tmp_path / "c" / file).write_text(text)
    with pytest.raises(BaselineError, match=needle) as exc:
        read_case(tmp_path / "c")
    assert file in str(exc.value) and "\n" not in str(exc.value)
