"""smcilc sweep: the value grammar, the points, sweep.csv checked against independent campaigns, figures."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.errors import InputError
from smcilc.cosim.regress.sweep import parse_set, sweep_points
from smcilc.cosim.scenario import bundled_scenarios, load_scenario


@pytest.mark.parametrize(("option", "key", "values"), [
    ("law.gamma=100:2000:20", "law.gamma", list(np.linspace(100, 2000, 20))),
    ("law.gamma=1:100:3:log", "law.gamma", [1.0, 10.0, 100.0]),
    ("seed=1..5", "seed", [1, 2, 3, 4, 5]),
    ("law.kind=p,smc", "law.kind", ["p", "smc"]),
    ("observer.l=auto", "observer.l", ["auto"]),
    ("law.gamma=0.5", "law.gamma", [0.5]),
    ('plant.start_values.x0[1]=-60,60', "plant.start_values.x0[1]", [-60, 60]),
    ("observer.gains=[0.1, 0.2]", "observer.gains", [[0.1, 0.2]]),
])
def test_set_grammar(option, key, values):
    assert parse_set(option) == (key, values)


@pytest.mark.parametrize(("option", "needle"), [
    ("law.gamma", "expected KEY=VALUES"),
    ("law.gamma=1:2:0", "integer >= 1"),
    ("law.gamma=1:2:2.5", "integer >= 1"),
    ("law.gamma=a:2:3", "expected a number"),
    ("law.gamma=0:2:3:log", "lo, hi > 0"),
    ("law.gamma=1:2:3:lin", "lo:hi:n:log"),
    ("seed=5..1", "a <= b"),
    ("seed=1.5..3", "integers"),
    ("law.gamma=", "empty value"),
])
def test_bad_set_values_fail(option, needle):
    with pytest.raises(InputError, match=needle):
        parse_set(option)


def test_points_are_validated_as_scenarios():
    path = bundled_scenarios()["injection_nominal_p"]
    keys, points = sweep_points(path, ["law.gamma=0.01,0.02", "seed=1..3"])
    assert keys == ["law.gamma", "seed"] and len(points) == 6
    assert [(p.scenario.law.gamma, p.scenario.seed) for p in points[:3]] == [(0.01, 1), (0.01, 2), (0.01, 3)]
    for bad, needle in ((["law.gama=1"], "unknown key 'gama'"), (["law.gamma=abc"], "law.gamma"),
                        (["seed=1", "seed=2"], "more than once"), (["trials=0..1"], "sweep point 0")):
        with pytest.raises(InputError, match=needle):
            sweep_points(path, bad)


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep_writes_rows_that_match_independent_campaigns(tmp_path, capsys):
    out = tmp_path / "sweep"
    status = main(["sweep", "gantry_disturbed_p", "--set", "law.gamma=200:600:2", "--set", "seed=1..2",
                   "--set", "trials=12", "--verify", "--out", str(out), "--quiet", "--in-process"])
    assert status == 0
    rows = read_rows(out / "sweep.csv")
    assert [(float(r["law.gamma"]), int(r["seed"])) for r in rows] == [(g, s) for g in (200.0, 600.0)
                                                                       for s in (1, 2)]
    base = load_scenario(bundled_scenarios()["gantry_disturbed_p"])
    for row in (rows[0], rows[3]):
        scenario = load_scenario(base.path, {"law.gamma": float(row["law.gamma"]), "seed": int(row["seed"]),
                                             "trials": 12})
        result = run_campaign(scenario, keep_signals=False, in_process=True)
        assert float(row["final_rms"]) == result.summary["final_rms"]
        assert float(row["gamma"]) == float(row["law.gamma"]) and row["certificate"] in ("pass", "fail")
    assert rows[0]["final_rms"] != rows[1]["final_rms"]  # seeds draw different disturbances
    curves = read_rows(out / "curves.csv")
    assert len(curves) == 4 * 12 and curves[13] == {"point": "1", "iteration": "1", "rms": curves[13]["rms"]}
    assert {p.name for p in out.glob("*.png")} == {"sweep_rms.png", "sweep_final_rms.png", "sweep_trials_to_1pct.png"}
    assert "4 points, 0 diverged, 0 error(s)" in capsys.readouterr().out


def test_sweep_bad_option_is_one_line_exit_2(tmp_path, capsys):
    assert main(["sweep", "injection_nominal_p", "--set", "law.gamma=0:1:0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--set law.gamma=0:1:0" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "sweep.csv").exists()
