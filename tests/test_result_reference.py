"""References from simulation results (issue 24, item 4): ``[reference] kind = "result"``.

The result files are written by the tests: ``.mat`` files in the DymolaResultFile layout (MATLAB v4, written
with scipy.io; ``binTrans`` as Dymola and OpenModelica write it, and ``binNormal``) and CSV files with a time
column.  Expected references are computed here from the functions the files were sampled from.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.identity import campaign_identity
from smcilc.cosim.io import sha256_file
from smcilc.cosim.result_file import Trajectory, read_trajectory, resample
from smcilc.cosim.scenario import load_scenario


def _chars(rows: list[str], by_column: bool) -> np.ndarray:
    width = max(len(r) for r in rows)
    matrix = np.array([list(r.ljust(width)) for r in rows], dtype="U1")
    return np.ascontiguousarray(matrix.T) if by_column else matrix


def dymola_mat(path, time, trajectories: dict, parameters: dict | None = None, transposed: bool = True,
               aliases: dict | None = None):
    """A DymolaResultFile: Time, ``trajectories`` in data_2, ``parameters`` in data_1, negated ``aliases``."""
    parameters, aliases = parameters or {}, aliases or {}
    names = ["Time", *trajectories, *parameters, *aliases]
    data_2 = np.column_stack([time, *trajectories.values()])
    data_1 = np.column_stack([[time[0], time[-1]], *([v, v] for v in parameters.values())])
    info = [[0, 1, 0, -1]] + [[2, 2 + j, 0, -1] for j in range(len(trajectories))]
    info += [[1, 2 + j, 0, -1] for j in range(len(parameters))]
    info += [[2, -(2 + list(trajectories).index(of)), 0, -1] for of in aliases.values()]
    info = np.array(info, dtype=np.int32)
    layout = "binTrans" if transposed else "binNormal"

    def orient(a):
        return np.ascontiguousarray(a.T) if transposed else a

    scipy.io.savemat(path, {"Aclass": _chars(["Atrajectory", "1.1", "", layout], False),
                            "name": _chars(names, transposed), "description": _chars(names, transposed),
                            "dataInfo": orient(info), "data_1": orient(data_1), "data_2": orient(data_2)}, format="4")
    return path


def f(t):
    """The signal the result files sample: a ramp with a bend, in bar."""
    return 200.0 + 3.0 * t - 0.05 * t**2


@pytest.mark.parametrize("transposed", [True, False])
def test_dymola_result_files_read_back(tmp_path, transposed):
    t = np.linspace(0.0, 10.0, 41)
    path = dymola_mat(tmp_path / "sim.mat", t, {"plant.y": f(t), "der(x)": np.cos(t)}, {"k": 2.5},
                      transposed=transposed, aliases={"plant.minus_y": "plant.y"})
    for name, expected in (("plant.y", f(t)), ("der(x)", np.cos(t)), ("plant.minus_y", -f(t)), ("Time", t)):
        trajectory = read_trajectory(path, name)
        np.testing.assert_array_equal(trajectory.time, t)
        np.testing.assert_array_equal(trajectory.values, expected)
    k = read_trajectory(path, "k")
    np.testing.assert_array_equal(k.values, [2.5, 2.5])


def test_resampling_hold_and_linear_take_the_value_after_an_event():
    event = Trajectory("r.mat", "y", np.array([0.0, 1.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 5.0, 7.0, 7.0]))
    q = np.array([0.0, 0.5, 1.0, 1.5, 2.0 - 1e-12, 3.0])
    np.testing.assert_array_equal(resample(event, q, "hold", 1e-9), [0.0, 0.0, 5.0, 5.0, 7.0, 7.0])
    np.testing.assert_allclose(resample(event, q, "linear", 1e-9), [0.0, 0.5, 5.0, 6.0, 7.0, 7.0],
                               rtol=0, atol=1e-11)


def scenario(tmp_path, reference: str, name: str = "ref", horizon: int = 30) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\ntrials = 2\nhorizon = {horizon}\n[plant]\nbundled = "injection_molding"\n'
                    f'[reference]\nkind = "result"\n{reference}\n[law]\nkind = "p"\n')
    return str(path)


def test_campaigns_track_a_reference_from_a_result_file(tmp_path):
    fine = np.arange(0.0, 40.25, 0.25)  # the injection plant samples every 1 s, y(1..30) at t = 1..30
    dymola_mat(tmp_path / "sim.mat", fine, {"plant.p": f(fine)})
    coarse = np.arange(0.0, 42.0, 2.0)
    (tmp_path / "sim.csv").write_text('"time","plant.p"\n' + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in
                                                                        zip(coarse, f(coarse), strict=True)))
    t = np.arange(1.0, 31.0)
    cases = {
        "linear": ('file = "sim.mat"\nvariable = "plant.p"\nresample = "linear"', f(t)),
        "window": ('file = "sim.mat"\nvariable = "plant.p"\nresample = "linear"\nwindow = [5.0, 40.0]', f(5.0 + t)),
        "hold": ('file = "sim.csv"\nvariable = "plant.p"\nresample = "hold"', f(2.0 * np.floor(t / 2.0))),
    }
    for name, (reference, expected) in cases.items():
        result = run_campaign(load_scenario(scenario(tmp_path, reference, name)), in_process=True)
        np.testing.assert_allclose(result.signals["y_d"], expected, rtol=1e-13, atol=0, err_msg=name)
        assert result.signals["e"][0] == pytest.approx(expected - result.signals["y"][0], abs=1e-12)
    assert not np.allclose(cases["hold"][1], f(t))  # hold and linear differ here: the choice is honoured
    fingerprint = campaign_identity(load_scenario(tmp_path / "hold.toml")).keys
    assert fingerprint["reference"]["file"] == {"file": "sim.csv", "sha256": sha256_file(tmp_path / "sim.csv")}


def test_bad_result_references_exit_2_with_one_line(tmp_path, capsys):
    t = np.arange(0.0, 20.5, 0.5)
    dymola_mat(tmp_path / "sim.mat", t, {"plant.p": f(t)})
    dymola_mat(tmp_path / "nan.mat", t, {"plant.p": np.where(t > 3, np.nan, f(t))})
    dymola_mat(tmp_path / "back.mat", t[::-1].copy(), {"plant.p": f(t)})
    (tmp_path / "truncated.mat").write_bytes((tmp_path / "sim.mat").read_bytes()[:700])
    scipy.io.savemat(tmp_path / "table.mat", {"u": np.column_stack([t, f(t)])}, format="4")  # a CombiTimeTable
    (tmp_path / "notime.csv").write_text("t,plant.p\n0,1\n1,2\n")
    ok = 'variable = "plant.p"\nresample = "linear"'
    cases = {
        "missing": ('file = "sim.mat"\nvariable = "plant.q"\nresample = "hold"',
                    "sim.mat: no variable 'plant.q' among its 2 variables; close matches: plant.p"),
        "truncated": (f'file = "truncated.mat"\n{ok}', "truncated.mat: not a readable MATLAB result file"),
        "table": (f'file = "table.mat"\n{ok}', "table.mat: no matrix 'Aclass'"),
        "nan": (f'file = "nan.mat"\n{ok}', "nan.mat: variable 'plant.p' is not finite at sample 8"),
        "back": (f'file = "back.mat"\n{ok}', "back.mat: time goes back at sample 2"),
        "notime": (f'file = "notime.csv"\n{ok}', "notime.csv: no time column"),
        "window": (f'file = "sim.mat"\n{ok}\nwindow = [10.0, 30.0]',
                   "the window [10, 30] is not covered: 'plant.p' runs from t = 0 to 20"),
        "order": (f'file = "sim.mat"\n{ok}\nwindow = [10.0, 5.0]', "reference.window': expected [start, end]"),
        "method": ('file = "sim.mat"\nvariable = "plant.p"', "key 'reference.resample': missing; expected one of hold"),
        "spline": ('file = "sim.mat"\nvariable = "plant.p"\nresample = "spline"', "expected one of hold, linear"),
        "beyond": (f'file = "sim.mat"\n{ok}', "the trial needs the reference at t = 1 .. 30 (30 samples every 1), "
                                              "outside 'plant.p', which runs from t = 0 to 20"),
        "beyond window": (f'file = "sim.mat"\n{ok}\nwindow = [5.0, 20.0]', "outside the window [5, 20]"),
        "suffix": ('file = "sim.toml"\nvariable = "y"\nresample = "hold"', "expected a .mat (Dymola/OpenModelica)"),
    }
    (tmp_path / "sim.toml").write_text("")
    for name, (reference, message) in cases.items():
        path = scenario(tmp_path, reference, name.replace(" ", "_"))
        assert main(["run", path, "--in-process", "--out", str(tmp_path / "out")]) == 2, name
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, (name, err)
    assert not (tmp_path / "out").exists()
    path = tmp_path / "kind.toml"
    path.write_text('trials = 1\nhorizon = 3\n[plant]\nbundled = "injection_molding"\n[reference]\n'
                    'kind = "paper_injection"\nvariable = "y"\n[law]\nkind = "p"\n')
    assert main(["run", str(path), "--in-process"]) == 2
    assert "key 'reference.variable': only for kind = \"result\"" in capsys.readouterr().err


def test_readme_worked_example_runs(tmp_path, monkeypatch, capsys):
    """The worked example of docs/modelica.md ("Back into the Modelica tool chain"), with the files it names."""
    from test_ssp import real, ssv

    text = (Path(__file__).resolve().parents[1] / "docs" / "modelica.md").read_text(encoding="utf-8")
    section = text.split("# Back into the Modelica tool chain", 1)[1].split("**Worked example.**", 1)[1]
    (tmp_path / "loop.toml").write_text(re.search(r"```toml\n(.*?)```", section, re.S).group(1))
    commands = [line.split("  #", 1)[0].split()[1:] for line in re.search(r"```sh\n(.*?)```", section, re.S)
                .group(1).splitlines() if line.startswith("smcilc")]
    fine = np.arange(0.0, 40.25, 0.25)
    dymola_mat(tmp_path / "sim.mat", fine, {"plant.p": f(fine)})
    (tmp_path / "start.ssv").write_text(ssv(real("x0[1]", 60.0)))
    monkeypatch.chdir(tmp_path)
    assert [c[0] for c in commands] == ["run", "export", "export"]
    assert main([*commands[0], "--in-process", "--quiet"]) == 0
    assert main(commands[1]) == 0 and "Modelica: Modelica.Blocks.Sources.CombiTimeTable" in capsys.readouterr().out
    assert (tmp_path / "results" / "loop" / "feedforward.txt").read_text().startswith("#1\n")
    with np.load(tmp_path / "results" / "loop" / "signals.npz") as sig:
        np.testing.assert_allclose(sig["y_d"], f(5.0 + np.arange(1.0, 31.0)), rtol=1e-13, atol=0)
        assert np.sqrt(np.mean(sig["e"][-1] ** 2)) == pytest.approx(4.46, abs=0.005)  # as docs/modelica.md says
