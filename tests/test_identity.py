"""A campaign's identity (smcilc.cosim.identity): what changes results changes it, nothing else does."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.checkpoint import scenario_key
from smcilc.cosim.errors import InputError
from smcilc.cosim.identity import EXCLUDED, campaign_identity
from smcilc.cosim.regress.suite import bundled_suites, load_suite
from smcilc.cosim.regress.sweep import sweep_points
from smcilc.cosim.scenario import bundled_scenarios, load_scenario

BASE = bundled_scenarios()["gantry_disturbed_smc"]
# a key of every section, each with a value that gives another campaign
RESULT_KEYS = {
    "trials": 7, "horizon": 9, "seed": 2, "plant.fmi": 3, "plant.identification_amplitude": 0.5,
    "plant.lifted_model": "dense", "plant.restart": "reset", "plant.start_values.x1": 0.1,
    "disturbance.seed": 5, "disturbance.kind": "none", "reference.kind": "expression",
    "law.alpha": 0.6, "law.gamma": 300.0, "law.allow_unsafe_gains": False, "observer.gains": 0.3, "observer.l": 1.0,
    "observer.z0": "k_e0", "verify.require": ["converges"],
}
NEUTRAL_KEYS = {"plant.trial_timeout": 5.0, "plant.memory_limit": 512.0, "name": "renamed",
                "description": "other words"}


def identity(overrides=None, path=BASE):
    overrides = dict(overrides or {})
    if overrides.get("reference.kind") == "expression":
        overrides["reference.expression"] = "0.05*sin(t)"
    return campaign_identity(load_scenario(path, overrides))


def test_every_result_key_changes_the_identity_and_limits_names_do_not():
    base = identity()
    assert base.digest == hashlib.sha256(json.dumps(base.keys, sort_keys=True).encode()).hexdigest()
    changed = {key: identity({key: value}).digest for key, value in RESULT_KEYS.items()}
    assert all(d != base.digest for d in changed.values()), [k for k, d in changed.items() if d == base.digest]
    assert len(set(changed.values())) == len(changed)  # and each differently
    for key, value in NEUTRAL_KEYS.items():
        assert identity({key: value}) == base, key
    assert identity(NEUTRAL_KEYS) == base
    assert {"path", "name", "description"}.isdisjoint(base.keys)
    assert {"trial_timeout", "memory_limit"}.isdisjoint(base.keys["plant"])
    assert set(EXCLUDED) == {"path", "name", "description", "plant.trial_timeout", "plant.memory_limit"}


def test_the_folder_does_not_matter_but_a_csv_files_content_does(tmp_path):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "ref.csv").write_text("y_d\n" + "".join(f"{0.01 * k}\n" for k in range(11)))
        text = BASE.read_text().replace('kind = "paper_gantry"', 'kind = "csv"\ncsv = "ref.csv"\ncolumn = "y_d"')
        (tmp_path / folder / "s.toml").write_text(text)
    a, b = (identity(path=tmp_path / f / "s.toml") for f in ("a", "b"))
    assert a == b and a.keys["reference"]["csv"]["file"] == "ref.csv"
    (tmp_path / "b" / "ref.csv").write_text("y_d\n" + "".join(f"{0.02 * k}\n" for k in range(11)))
    assert identity(path=tmp_path / "b" / "s.toml") != a


def test_campaigns_agree_with_their_identities():
    """Same identity, same numbers; a key the identity holds changes the numbers (run, not assumed)."""
    base = load_scenario(BASE, {"trials": 3})
    runs = {"base": (base, True), "renamed": (base.replace(name="other"), True),
            "limits": (load_scenario(BASE, {"trials": 3, "plant.trial_timeout": 7.0}), True),
            "metrics only": (base, False), "seed": (load_scenario(BASE, {"trials": 3, "seed": 4}), True),
            "gamma": (load_scenario(BASE, {"trials": 3, "law.gamma": 300.0}), True)}
    rms = {name: run_campaign(s, keep_signals=keep, in_process=True).metrics["rms"] for name, (s, keep) in runs.items()}
    digests = {name: campaign_identity(s).digest for name, (s, _) in runs.items()}
    for name in runs:
        same = digests[name] == digests["base"]
        assert same == np.array_equal(rms[name], rms["base"]), name
    assert [n for n in runs if digests[n] == digests["base"]] == ["base", "renamed", "limits", "metrics only"]


def test_checkpoint_key_is_the_identity_plus_the_metrics_only_choice():
    s = load_scenario(BASE)
    assert scenario_key(s, True) == scenario_key(load_scenario(BASE, NEUTRAL_KEYS), True)
    assert scenario_key(s, True) != scenario_key(s, False)
    assert scenario_key(s, True) != scenario_key(load_scenario(BASE, {"seed": 9}), True)


def test_bundled_baselines_were_made_from_the_identities_of_their_cases():
    for path in bundled_suites().values():
        suite = load_suite(path)
        for case in suite.cases:
            record = json.loads((suite.baseline / case.name / "record.json").read_text())
            assert record["scenario"]["hash"] == case.identity.digest, case.name
            assert record["scenario"]["resolved"] == case.identity.keys, case.name


def test_a_sweep_refuses_points_that_are_one_campaign(tmp_path):
    path = tmp_path / "s.toml"
    shutil.copy(BASE, path)
    keys, points = sweep_points(path, ["seed=1,2"])
    assert len({p.identity.digest for p in points}) == 2
    with pytest.raises(InputError, match=r"sweep points 0 \(plant.trial_timeout=10\) and 1 .* same campaign"):
        sweep_points(path, ["plant.trial_timeout=10,20"])
    with pytest.raises(InputError, match="same campaign"):
        sweep_points(path, ["law.gamma=300,300.0"])
