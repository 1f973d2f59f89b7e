"""Smoke test of the benchmark: every section and row is produced (no timing assertions)."""

from __future__ import annotations

import io
import re

import pytest

from smcilc.cosim.bench import LAWS, VARIANTS, BenchConfig, run_bench
from smcilc.cosim.io import dumps

TINY = BenchConfig(sizes=(11, 40), rounds=2, min_block_s=0.0, simulate_max_n=11, simulate_rounds=1, lifted_max_n=40,
                   campaign_n=12, campaign_trials=4, scaling_n=(11, 200, 300), scaling_n_trials=2,
                   scaling_trials=(2, 3), scaling_trials_n=12, update_sizes=(11, 200, 300),
                   update_sizes_quadratic=(11, 200, 300), memory_n=12, memory_trials=3,
                   isolation_sizes=(11, 40), isolation_rounds=2)


@pytest.fixture(scope="module")
def bench_run():
    out = io.StringIO()
    report = run_bench(config=TINY, out=out)
    return report, out.getvalue()


def test_bench_prints_every_table_and_the_final_ratio_line(bench_run):
    report, text = bench_run
    for title in ("Trial cost", "Ratios measured side by side", "Whole campaigns", "Campaign cost scaling",
                  "ILC update cost", "Campaign memory", "Isolation", "Targets"):
        assert title in text
    for variant in VARIANTS:
        assert variant in text
    assert set(report["trial"]) == {"11", "40"}
    assert set(report["trial"]["11"]["median_s"]) == set(VARIANTS)
    assert "simulate_fmu" not in report["trial"]["40"]["median_s"]  # above simulate_max_n
    assert [c["law"] for c in report["campaigns"]] == list(LAWS)
    assert all(c[p]["trials_run"] == TINY.campaign_trials for c in report["campaigns"]
               for p in ("runner", "raw", "lifted"))
    for law in LAWS:
        assert re.search(rf"^\s*{law}\s", text, re.MULTILINE)
        assert set(report["updates"]["seconds"][law]) == {11, 200, 300}
    assert "fitted log-log slope" in text
    assert report["memory"]["peak_bytes_keep_signals"] > 0
    last = text.rstrip("\n").splitlines()[-1]
    assert re.fullmatch(r"ratio runner/raw per step at N=40: \d+\.\d\d", last)
    assert set(report["isolation"]["sizes"]) == {11, 40} and len(report["isolation"]["worker_start_s"]) == 3
    assert re.search(r"^isolation overhead per trial <= 10 % at N=40: -?\d+\.\d %", text, re.MULTILINE)
    dumps(report)  # --json output is plain JSON


def test_raw_loops_and_simulate_fmu_agree_with_the_runner(bench_run):
    report, _ = bench_run
    diffs = report["trial"]["11"]["max_rel_diff_vs_runner"]
    assert diffs["raw"] == diffs["raw_simple"] == diffs["raw_argtypes"] == 0.0
    assert diffs["simulate_fmu"] < 1e-12
    assert diffs["lifted"] < 1e-9
