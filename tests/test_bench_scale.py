"""Smoke test of ``smcilc bench --scale`` with tiny sizes (no timing assertions)."""

from __future__ import annotations

import dataclasses
import io
import re

import numpy as np
import pytest

from smcilc.cosim.bench_scale import STEP_VARIANTS, ScaleConfig, run_scale
from smcilc.cosim.cli import main
from smcilc.cosim.io import dumps

TINY = ScaleConfig(sizes=(60, 240), trials=2, target_n=240, target_trials=3, step_n=300, rounds=2,
                   min_block_s=0.0, robust_laws=(), mimo_n=0)


def test_scale_bench_prints_its_tables_and_the_three_closing_lines():
    out = io.StringIO()
    report = run_scale(out=out, config=TINY)
    text = out.getvalue()
    for title in ("Per-step cost at N = 300", "Whole campaigns, 2 trials each", "Target campaign: 3 trials",
                  "fitted exponent vs N, whole campaign", "trial loop alone", "Targets"):
        assert title in text
    assert set(report["steps"]["median_s"]) == set(STEP_VARIANTS)
    rows = report["campaigns"]
    assert [(r["law"], r["N"]) for r in rows] == [(law, n) for law in TINY.laws for n in TINY.sizes]
    for r in [*rows, report["target"], report["target_single_thread_blas"]]:
        assert r["structure"] == "toeplitz" and r["identification_trials"] == 13 and r["trial_loop"] == "native"
        assert r["peak_rss_mb"] >= r["rss_before_mb"] > 0 and r["trials_run"] == r["trials"]
    assert report["target"]["trials_run"] == 3 and report["target_single_thread_blas"]["single_thread_blas"]
    last = text.rstrip("\n").splitlines()[-3:]
    assert re.fullmatch(r"scale exponent time: -?\d+\.\d\d", last[0])
    assert re.fullmatch(r"peak memory at N=240: \d+ MB", last[1])
    assert re.fullmatch(r"ratio runner/native per step at N=300: \d+\.\d\d", last[2])
    assert float(last[2].rsplit(" ", 1)[1]) == round(report["ratio_runner_native_per_step"], 2)
    dumps(report)


@pytest.mark.nightly
def test_scale_bench_times_the_laws_for_real_plants_beside_the_p_law():
    """The Q-filtered and model-inverse rows: in the size table, and side by side with P at target_n."""
    config = dataclasses.replace(TINY, robust_laws=("qfilter", "model_inverse"), robust_rounds=2)
    out = io.StringIO()
    report = run_scale(out=out, config=config)
    text = out.getvalue()
    assert "Laws for real plants beside the P law: 3 trials at N = 240, 2 alternating rounds" in text
    assert "fitted exponent vs N, trial loop without the design of the laws for real plants: qfilter" in text
    assert [(r["law"], r["N"]) for r in report["campaigns"]][-4:] == [
        ("qfilter", 60), ("qfilter", 240), ("model_inverse", 60), ("model_inverse", 240)]
    robust = report["robust_laws"]
    assert set(robust) == {"p", "qfilter", "model_inverse"} and robust["p"]["wall_ratio_to_p"] == 1.0
    for law in config.robust_laws:  # the ratio is of the medians measured in this run
        runs = robust[law]["runs"]
        assert len(runs) == 2 and all(r["trials_run"] == 3 for r in runs)
        assert robust[law]["wall_s"] == float(np.median([r["wall_s"] for r in runs]))
        assert robust[law]["wall_ratio_to_p"] == robust[law]["wall_s"] / robust["p"]["wall_s"]
        assert f"{law}: 3 trials at N=240: " in text


def test_scale_and_quick_exclude_each_other(capsys):
    assert main(["bench", "--scale", "--quick"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


@pytest.mark.nightly
def test_scale_bench_times_a_mimo_campaign_beside_the_siso_one():
    config = dataclasses.replace(TINY, mimo_n=300, mimo_trials=3)
    out = io.StringIO()
    report = run_scale(out=out, config=config)
    text = out.getvalue()
    assert "Several channels: norm-optimal ILC, 3 trials at N = 300" in text
    mimo, siso = report["channels"]["mimo"], report["channels"]["siso"]
    assert mimo["structure"] == "block_toeplitz" and siso["structure"] == "toeplitz"
    assert mimo["trials_run"] == siso["trials_run"] == 3 and mimo["N"] == siso["N"] == 300
    assert report["channels"]["wall_ratio"] == mimo["wall_s"] / siso["wall_s"]
    assert "2 x 2 norm-optimal: 3 trials at N=300: " in text
