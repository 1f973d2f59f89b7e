"""``smcilc export`` (issue 24, items 1-2): the learned input as a Modelica table, a v4 ``.mat``, CSV and an FMU.

Round trips: the exported feedforward FMU and the plant FMU, co-simulated with plain fmpy (the output of one
set as the input of the other at every communication point), reproduce the campaign's last-trial output;
the text, ``.mat`` and CSV files read back with numpy / scipy.io / csv equal the learned input exactly.
Cases cover the three alignments: relative degree 1 (injection moulding), 0 (static gain, y read before
the doStep) and 2 (a delay: the trial runs one sample past the horizon).
"""

from __future__ import annotations

import csv
import json
import shutil
import zipfile

import numpy as np
import pytest
import scipy.io
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from smcilc.cosim.campaign import run_campaign, write_results
from smcilc.cosim.cli import main
from smcilc.cosim.export import export
from smcilc.cosim.result_set import ResultSet
from smcilc.cosim.scenario import bundled_scenarios, load_scenario
from smcilc.fmus.feedforward import FeedforwardTable, build_feedforward_fmu, validate_feedforward

ROUND_TRIP_ATOL = 1e-9  # issue 24: the round trip reproduces the last trial's output to 1e-9


class Slave:
    """A co-simulation FMU stepped with plain fmpy: fresh instance, default start values."""

    def __init__(self, path: str, t0: float) -> None:
        md = read_model_description(path)
        self.fmi3 = md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = cls(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                       instanceName="round-trip")
        self.fmu.instantiate()
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=t0)
        else:
            self.fmu.setupExperiment(startTime=t0)
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get(self, name: str) -> float:
        return (self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal)([self.vr[name]])[0]

    def set(self, name: str, value: float) -> None:
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)([self.vr[name]], [value])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def co_simulate(feedforward: str, plant: str, n: int, degree: int, h: float, t0: float = 0.0) -> np.ndarray:
    """Feedforward output -> plant input at each point t0 + i h; returns y(d..N-1+d) of the plant."""
    ff, fmu = Slave(feedforward, t0), Slave(plant, t0)
    lag, y = max(degree - 1, 0), []
    try:
        for i in range(n + lag):
            t = t0 + i * h
            fmu.set("u", ff.get("u"))
            if degree == 0:  # direct feedthrough: y(t) is read after u(t) is set
                y.append(fmu.get("y"))
            ff.fmu.doStep(t, h)
            fmu.fmu.doStep(t, h)
            if degree >= 1:
                y.append(fmu.get("y"))
    finally:
        ff.close()
        fmu.close()
    return np.asarray(y[lag:lag + n])


def _scenario(tmp_path, fmu: str, name: str) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'name = "{name}"\ntrials = 3\nhorizon = 40\n[plant]\nfmu = "{fmu}"\n'
                    '[reference]\nkind = "expression"\nexpression = "sin(2*pi*t)"\n[law]\nkind = "p"\n')
    return str(path)


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory, test_fmu_paths):
    """Short in-process campaigns written as result sets: (folder, relative degree, plant FMU) by case."""
    out = tmp_path_factory.mktemp("export")
    cases = {
        "injection-fmi2": load_scenario(bundled_scenarios()["injection_nominal_p"], {"trials": 4}),
        "delay_two-fmi3": load_scenario(_scenario(out, test_fmu_paths["delay_two", 3], "delay_two")),
        "static_gain-fmi2": load_scenario(_scenario(out, test_fmu_paths["static_gain", 2], "static_gain")),
    }
    folders = {}
    for case, scenario in cases.items():
        result = run_campaign(scenario, in_process=True)
        write_results(result, out / case)
        folders[case] = (out / case, result.identification.relative_degree, result.manifest["plant"]["path"])
    return folders


@pytest.fixture(scope="module")
def feedforward_fmus(campaigns):
    """The exported feedforward FMU of each campaign (FMI 3 for the delay plant, whose FMU is FMI 3)."""
    return {case: export(folder, "fmu").path for case, (folder, _, _) in campaigns.items()}


def _signals(folder):
    with np.load(folder / "signals.npz") as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("case", ["injection-fmi2", "delay_two-fmi3", "static_gain-fmi2"])
def test_feedforward_fmu_and_plant_reproduce_the_last_trial(campaigns, feedforward_fmus, case):
    folder, degree, plant = campaigns[case]
    sig = _signals(folder)
    h = json.loads((folder / "manifest.json").read_text())["plant"]["step_size"]
    y = co_simulate(str(feedforward_fmus[case]), plant, sig["y"].shape[1], degree, h)
    deviation = float(np.max(np.abs(y - sig["y"][-1])))
    assert deviation <= ROUND_TRIP_ATOL, f"{case}: max |y - y_K| = {deviation:.3g}"
    print(f"round trip {case}: max |y - y_K| = {deviation:.3g}")
    assert np.max(np.abs(y - sig["y"][0])) > 1e-6  # the comparison can fail: trial 0 had another output


def test_feedforward_fmu_declares_what_it_plays(feedforward_fmus, campaigns):
    md = read_model_description(str(feedforward_fmus["injection-fmi2"]))
    assert (md.fmiVersion, md.coSimulation is not None, md.modelExchange) == ("2.0", True, None)
    assert [(v.name, v.causality) for v in md.modelVariables] == [("u", "output")]
    assert md.defaultExperiment.stepSize == "1.0"
    folder = campaigns["delay_two-fmi3"][0]
    with zipfile.ZipFile(feedforward_fmus["delay_two-fmi3"]) as zf:
        table = zf.read("resources/feedforward.txt").decode()
        assert zf.read("modelDescription.xml").decode().count('fmiVersion="3.0"') == 1
    assert table == export(folder, "modelica", out=folder / "table.txt").path.read_text()  # --format modelica


def _expected(folder, trial=-1):
    sig = _signals(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    h, t0 = manifest["plant"]["step_size"], manifest["plant"]["start_time"]
    return np.column_stack([t0 + h * np.arange(sig["u"].shape[1]), sig["u"][trial]])


def test_text_mat_and_csv_read_back_exactly(campaigns, tmp_path, capsys):
    folder = campaigns["injection-fmi2"][0]
    expected = _expected(folder)
    assert main(["export", str(folder), "--format", "modelica"]) == 0
    out = capsys.readouterr().out
    assert "Modelica: Modelica.Blocks.Sources.CombiTimeTable feedforward(tableOnFile = true" in out
    assert f'fileName = "{(folder / "feedforward.txt").as_posix()}"' in out and "ConstantSegments" in out
    text = (folder / "feedforward.txt").read_text()
    assert text.splitlines()[0] == "#1" and "\ndouble u(200, 2)\n" in text
    np.testing.assert_array_equal(np.loadtxt(folder / "feedforward.txt", comments=("#", "double")), expected)

    assert main(["export", str(folder), "--format", "mat", "--out", str(tmp_path / "u.mat")]) == 0
    mat = scipy.io.loadmat(tmp_path / "u.mat")
    assert [k for k in mat if not k.startswith("__")] == ["u"]
    assert mat["u"].dtype == np.float64
    np.testing.assert_array_equal(mat["u"], expected)
    assert (tmp_path / "u.mat").read_bytes()[:4] == b"\x00\x00\x00\x00"  # MATLAB v4: type 0000 (double, full)

    assert main(["export", str(folder), "--format", "csv", "--trial", "1", "--out", str(tmp_path / "u.csv")]) == 0
    with open(tmp_path / "u.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time", "u"]
    np.testing.assert_array_equal(np.array(rows[1:], dtype=float), _expected(folder, trial=1))
    assert not np.array_equal(_expected(folder, trial=1), expected)


def test_validation_refuses_an_fmu_that_does_not_play_its_table(feedforward_fmus, campaigns, tmp_path):
    folder = campaigns["injection-fmi2"][0]
    table = _expected(folder)
    good = FeedforwardTable("u", table[:, 0], table[:, 1], ("u",), 1.0)
    assert validate_feedforward(feedforward_fmus["injection-fmi2"], good) == []
    shifted = FeedforwardTable("u", table[:, 0], np.roll(table[:, 1], 1), ("u",), 1.0)
    assert validate_feedforward(feedforward_fmus["injection-fmi2"], shifted)[0].startswith("sample 0 plays")
    # a table file that does not match what the binary was built for: instantiation fails, naming the file
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(feedforward_fmus["injection-fmi2"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, data[: len(data) // 2] if item.filename.endswith("feedforward.txt") else data)
    problems = validate_feedforward(broken, good)
    assert len(problems) == 1 and "simulation failed" in problems[0]


def test_a_table_of_two_inputs_is_an_fmu_of_two_outputs(tmp_path):
    """The layout a multi-input export will use: one column per input, one FMU output per column."""
    time = 0.5 + 0.1 * np.arange(7)
    values = np.column_stack([np.sin(np.arange(7.0)), -np.arange(7.0) / 3])
    table = FeedforwardTable("u", time, values, ("u_1_", "u_2_"), 0.1)
    path = build_feedforward_fmu(table, 3, tmp_path / "two.fmu")  # validated: both outputs play bit for bit
    md = read_model_description(str(path))
    assert [v.name for v in md.modelVariables if v.causality == "output"] == ["u_1_", "u_2_"]
    assert "double u(7, 3)" in zipfile.ZipFile(path).read("resources/feedforward.txt").decode()
    assert validate_feedforward(path, FeedforwardTable("u", time, values[:, ::-1], ("u_1_", "u_2_"), 0.1))


def test_bad_export_requests_exit_2_with_one_line(campaigns, tmp_path, capsys):
    folder = campaigns["static_gain-fmi2"][0]
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    metrics_only = tmp_path / "metrics-only"
    metrics_only.mkdir()
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"].pop("signals.npz")
    (metrics_only / "manifest.json").write_text(json.dumps(manifest))
    cases = {
        "missing folder": ([str(tmp_path / "nope"), "--format", "csv"], "result folder not found"),
        "no manifest": ([str(tmp_path), "--format", "csv"], "no manifest.json"),
        "metrics only": ([str(metrics_only), "--format", "csv"], "--metrics-only"),
        "trial": ([str(folder), "--format", "csv", "--trial", "3"], "--trial 3: the campaign in"),
        "format": ([str(folder), "--format", "xlsx"], "invalid choice: 'xlsx'"),
        "out is a folder": ([str(folder), "--format", "csv", "--out", str(tmp_path)], "is a folder"),
        "out is a file of the set": ([str(folder), "--format", "csv", "--out", str(folder / "metrics.csv")],
                                     "is a file of the result set the input comes from"),
    }
    np.savez(copy / "signals.npz", u=np.zeros((1, 3)))
    cases["changed signals"] = ([str(copy), "--format", "modelica"], "changed since the campaign wrote it")
    for name, (argv, message) in cases.items():
        assert main(["export", *argv]) == 2, name
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, (name, err)
    assert not (copy / "feedforward.txt").exists()


def test_a_new_set_removes_the_exports_recorded_in_the_manifest_only(campaigns, tmp_path):
    folder = tmp_path / "set"
    shutil.copytree(campaigns["injection-fmi2"][0], folder)
    assert main(["export", str(folder), "--format", "csv"]) == 0
    recorded = json.loads((folder / "manifest.json").read_text())["exports"]
    assert recorded["feedforward.csv"]["trial"] == 3 and recorded["feedforward.csv"]["format"] == "csv"
    (folder / "feedforward.txt").write_text("#1\nmine, not an export\n")  # a look-alike no manifest lists
    (folder / "mine.txt").write_text("kept")
    result = run_campaign(load_scenario(bundled_scenarios()["injection_nominal_p"], {"trials": 2}), in_process=True)
    write_results(result, folder)
    assert sorted(p.name for p in folder.iterdir()) == ["feedforward.txt", "manifest.json", "metrics.csv", "mine.txt",
                                                        "signals.npz"]
    assert (folder / "feedforward.txt").read_text() == "#1\nmine, not an export\n"
    assert "exports" not in json.loads((folder / "manifest.json").read_text())
    with ResultSet(folder):  # a folder of one set only: locked, nothing of it touched before a commit
        assert (folder / "metrics.csv").exists()
