"""Campaign result loading (smcilc.reports.results) and campaign figures (smcilc.reports.campaign_figures)."""

from __future__ import annotations

import ast
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

import smcilc.reports.results
from smcilc.reports.campaign_figures import (
    LAW_COLORS,
    campaign_colors,
    observer_figure,
    output_figure,
    rms_figure,
    save_figure,
)
from smcilc.reports.results import METRIC_COLUMNS, CampaignData, ResultError, load_campaign

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
HEADER = ",".join(METRIC_COLUMNS)


def write_campaign(
    directory: Path,
    law: str = "smc",
    n_trials: int = 30,
    n_samples: int = 11,
    observer: bool = False,
    rate: float = 0.7,
) -> Path:
    """A synthetic campaign directory: e_k = rate**k e_0 on the gantry-like reference."""
    directory.mkdir(parents=True, exist_ok=True)
    t = 0.1 * np.arange(1, n_samples + 1)
    y_d = 0.06 * np.sin(2 * t - np.pi / 3)
    e0 = y_d.copy()
    decay = rate ** np.arange(n_trials)
    e = decay[:, None] * e0[None, :]
    y = y_d[None, :] - e
    u = np.cumsum(e, axis=0)
    if observer:
        theta = 0.01 * np.cos(0.02 * np.pi * np.arange(n_trials))[:, None] * np.ones(n_samples)
        theta_hat = theta * (1 - 0.8 ** np.arange(1, n_trials + 1))[:, None]
        observer_error = np.sqrt(np.mean((theta - theta_hat) ** 2, axis=1))
    else:
        theta = theta_hat = np.full((n_trials, n_samples), np.nan)
        observer_error = np.full(n_trials, np.nan)
    np.savez(directory / "signals.npz", u=u, y=y, e=e, theta_hat=theta_hat, theta=theta, y_d=y_d, t=t)

    rms = np.sqrt(np.mean(e**2, axis=1))
    if law == "smc":
        phases = ["reaching"] * (n_trials // 3) + ["sliding"] * (n_trials - n_trials // 3)
    else:
        phases = ["linear"] * n_trials
    lines = [HEADER]
    for k in range(n_trials):
        delta_v = "" if k == n_trials - 1 else f"{np.sum(e[k + 1] ** 2 - e[k] ** 2):.17g}"
        lines.append(f"{k},{rms[k]:.17g},{np.max(np.abs(e[k])):.17g},{phases[k]},{delta_v},{observer_error[k]:.17g}")
    (directory / "metrics.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")

    manifest = {
        "scenario": {"name": "gantry_nominal", "time_unit": "s"},
        "law": {"law": law, "alpha": 0.5},
        "gains": {"gamma": 511.78, "l": -1435.87 if observer else None},
        "summary": {"initial_rms": float(rms[0]), "final_rms": float(rms[-1]), "trials_to_10pct": 7,
                    "trials_to_1pct": None},
    }
    manifest["files"] = {name: {"bytes": (directory / name).stat().st_size,
                                "sha256": hashlib.sha256((directory / name).read_bytes()).hexdigest()}
                         for name in ("metrics.csv", "signals.npz")}
    (directory / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    return directory


@pytest.fixture
def campaign_dir(tmp_path: Path) -> Path:
    return write_campaign(tmp_path / "smc", observer=True)


@pytest.fixture
def campaigns(tmp_path: Path) -> list[CampaignData]:
    return [
        load_campaign(write_campaign(tmp_path / "smc", "smc", observer=True, rate=0.5)),
        load_campaign(write_campaign(tmp_path / "arm", "armstrong", rate=0.7)),
        load_campaign(write_campaign(tmp_path / "p", "p", rate=0.85)),
    ]


# --------------------------------------------------------------------------- loading


def test_load_campaign_reads_all_three_files(campaign_dir: Path) -> None:
    c = load_campaign(campaign_dir)
    assert c.name == "gantry_nominal"
    assert c.label == "Proposed SMC-ILC with DOB"
    assert c.law == "smc"
    assert (c.n_trials, c.n_samples) == (30, 11)
    np.testing.assert_array_equal(c.iterations, np.arange(30))
    assert c.metrics["phase"].dtype.kind == "U"
    assert c.metrics["phase"][0] == "reaching" and c.metrics["phase"][-1] == "sliding"
    assert np.isnan(c.metrics["delta_v"][-1])  # empty field reads as nan
    assert np.all(np.isfinite(c.metrics["delta_v"][:-1]))
    for name in ("u", "y", "e", "theta_hat", "theta"):
        assert c.signals[name].shape == (30, 11)
    np.testing.assert_allclose(c.rms[0], c.manifest["summary"]["initial_rms"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(c.signals["y"] + c.signals["e"], np.tile(c.signals["y_d"], (30, 1)), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c.phase_switches(), [10])
    assert c.has_observer
    assert not c.rms.flags.writeable
    assert c.with_label("x0 = 60").label == "x0 = 60"
    assert load_campaign(campaign_dir, label="mine").label == "mine"


def test_nan_columns_and_no_observer(tmp_path: Path) -> None:
    c = load_campaign(write_campaign(tmp_path / "p", "p"))
    assert c.label == "P-type ILC"
    assert np.all(np.isnan(c.metrics["observer_rms_error"]))
    assert not c.has_observer
    assert c.phase_switches().size == 0


def test_missing_column_names_file_and_column(campaign_dir: Path) -> None:
    path = campaign_dir / "metrics.csv"
    rows = [line.rsplit(",", 1)[0] for line in path.read_text().splitlines()]  # drop observer_rms_error
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ResultError, match=r"metrics\.csv.*'observer_rms_error'") as info:
        load_campaign(campaign_dir)
    assert isinstance(info.value, ValueError)
    assert info.value.path == path


def test_wrong_signal_shape_names_file_and_array(campaign_dir: Path) -> None:
    path = campaign_dir / "signals.npz"
    with np.load(path) as archive:
        arrays = dict(archive)
    arrays["y"] = arrays["y"][:, :-1]
    np.savez(path, **arrays)
    with pytest.raises(ResultError, match=r"signals\.npz.*'y'.*\(30, 11\).*\(30, 10\)"):
        load_campaign(campaign_dir)


def test_trial_count_must_match_metrics(campaign_dir: Path) -> None:
    path = campaign_dir / "metrics.csv"
    path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(ResultError, match=r"signals\.npz.*\(29, 11\)"):
        load_campaign(campaign_dir)


def test_iterations_must_be_0_to_k_minus_1(campaign_dir: Path) -> None:
    path = campaign_dir / "metrics.csv"
    lines = path.read_text().splitlines()
    lines[3] = "5" + lines[3][lines[3].index(","):]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ResultError, match=r"metrics\.csv.*'iteration'.*line 4 has 5, expected 2"):
        load_campaign(campaign_dir)


@pytest.mark.parametrize("name", ["metrics.csv", "signals.npz", "manifest.json"])
def test_missing_file(campaign_dir: Path, name: str) -> None:
    (campaign_dir / name).unlink()
    with pytest.raises(ResultError, match=re.escape(f"{name}: file is missing")):
        load_campaign(campaign_dir)


def test_bad_values_are_reported(campaign_dir: Path) -> None:
    path = campaign_dir / "metrics.csv"
    original = path.read_text()
    lines = original.splitlines()
    fields = lines[2].split(",")
    fields[1] = "fast"
    lines[2] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ResultError, match=r"metrics\.csv, line 3, column 2 \('rms'\): not a number$"):
        load_campaign(campaign_dir)
    path.write_text(original)

    manifest_path = campaign_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    del manifest["gains"]["l"]
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(ResultError, match=r"manifest\.json: missing key 'gains\.l'"):
        load_campaign(campaign_dir)
    manifest["gains"]["l"] = "big"
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(ResultError, match=r"manifest\.json: key 'gains\.l' must be a number or null"):
        load_campaign(campaign_dir)


def test_reports_modules_import_neither_fmpy_nor_casadi() -> None:
    package = Path(smcilc.reports.results.__file__).parent
    for module in ("results.py", "campaign_figures.py"):
        tree = ast.parse((package / module).read_text(encoding="utf-8"))
        imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        imported |= {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        roots = {name.split(".")[0] for name in imported}
        assert not roots & {"fmpy", "casadi", "cosim", "optim"}, module


# --------------------------------------------------------------------------- figures


def test_colors_follow_the_law(campaigns: list[CampaignData]) -> None:
    assert campaign_colors(campaigns) == [LAW_COLORS["smc"], LAW_COLORS["armstrong"], LAW_COLORS["p"]]
    again = campaign_colors([campaigns[0], campaigns[0].with_label("without DOB")])
    assert again[0] == LAW_COLORS["smc"] and again[1] not in LAW_COLORS.values()
    assert campaign_colors(campaigns, ["k", None, "m"]) == ["k", LAW_COLORS["armstrong"], "m"]
    with pytest.raises(ValueError, match="one entry per campaign"):
        campaign_colors(campaigns, ["k"])


def test_rms_figure(campaigns: list[CampaignData], tmp_path: Path) -> None:
    fig = rms_figure(campaigns, "RMS values of tracking errors")
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert len(ax.get_lines()) == 3
    assert [line.get_color() for line in ax.get_lines()] == campaign_colors(campaigns)
    assert ax.get_yscale() == "log"
    assert len(ax.collections) == 1  # the smc campaign's reaching -> sliding marker
    np.testing.assert_allclose(ax.collections[0].get_offsets(), [[10, campaigns[0].rms[10]]], rtol=1e-12, atol=0)
    legend = [text.get_text() for text in ax.get_legend().get_texts()]
    assert legend == [c.label for c in campaigns] + ["reaching \u2192 sliding"]
    assert ax.get_xlabel() == "Iteration k"

    short = rms_figure(campaigns, "first 5", log_y=False, max_iteration=5).axes[0]
    assert short.get_yscale() == "linear"
    assert all(len(line.get_xdata()) == 6 for line in short.get_lines())
    assert len(short.collections) == 0  # switch at k = 10 is outside

    path = save_figure(fig, tmp_path / "out" / "nested" / "fig1.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert not (tmp_path / "out" / "nested" / "fig1.tmp.png").exists()
    with pytest.raises(ValueError, match="max_iteration"):
        rms_figure(campaigns, "x", max_iteration=-1)
    with pytest.raises(ValueError, match="at least one campaign"):
        rms_figure([], "x")


def test_output_figure(campaigns: list[CampaignData], tmp_path: Path) -> None:
    fig = output_figure(campaigns, [2, 5, 10, 20], "The output trajectories without disturbance")
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 4
    for ax, k in zip(fig.axes, [2, 5, 10, 20], strict=True):
        lines = ax.get_lines()
        assert len(lines) == 1 + len(campaigns)
        assert lines[0].get_linestyle() == "--" and lines[0].get_color() == "black"
        np.testing.assert_allclose(lines[1].get_ydata(), campaigns[0].signals["y"][k], rtol=0, atol=0)
        assert ax.get_title() == f"k = {k}"
    assert fig.axes[2].get_xlabel() == "Time point t [s]" and fig.axes[0].get_xlabel() == ""
    assert fig.axes[0].get_ylabel() == "Output" and fig.axes[1].get_ylabel() == ""
    assert save_figure(fig, tmp_path / "fig2.png").read_bytes()[:8] == PNG_MAGIC

    assert len(output_figure(campaigns, [0, 1, 2], "three").axes) == 3
    assert len(output_figure(campaigns[:1], [29], "one").axes) == 1
    with pytest.raises(ValueError, match="beyond campaign"):
        output_figure(campaigns, [30], "x")
    with pytest.raises(ValueError, match="at least one iteration"):
        output_figure(campaigns, [], "x")


def test_observer_figure(campaigns: list[CampaignData], tmp_path: Path) -> None:
    fig = observer_figure(campaigns, "The RMS errors of the disturbance estimation", max_iteration=20)
    (ax,) = fig.axes
    (line,) = ax.get_lines()  # only the smc campaign has an observer
    assert len(line.get_xdata()) == 21
    np.testing.assert_allclose(line.get_ydata(), campaigns[0].metrics["observer_rms_error"][:21], rtol=0, atol=0)
    assert save_figure(fig, tmp_path / "fig3.png").read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ValueError, match="no campaign has observer data"):
        observer_figure(campaigns[1:], "x")
