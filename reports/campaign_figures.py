"""Figures of ILC campaigns (paper section 4, Figs. 1-10).

Every function takes :class:`~smcilc.reports.results.CampaignData` objects and returns a
:class:`matplotlib.figure.Figure` with an Agg canvas attached. No pyplot state is used,
so the functions are safe in worker processes and headless CI; nothing is shown.

=======================  ============================================  ==================
function                 content                                       paper figures
=======================  ============================================  ==================
:func:`rms_figure`       RMS(e_k) vs iteration, phase switches marked  1, 4, 6, 7, 10
:func:`output_figure`    y_k(t) vs reference y_d, one panel per k      2, 5, 8, 9
:func:`observer_figure`  observer RMS estimation error vs k            3
:func:`channel_figure`   several channels: RMS per output vs k, the    --
                         learned input of each input (last trial)
=======================  ============================================  ==================

Colours follow the paper: the proposed SMC-ILC red, the Armstrong-type law blue and
P-type ILC green (chosen by ``manifest["law"]["law"]``); other laws, and further
campaigns of a law already drawn, take the next colour of a cycle without those three.
Callers may pass their own colours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from smcilc.cosim.io import atomic_path
from smcilc.reports.results import CampaignData

__all__ = [
    "LAW_COLORS",
    "campaign_colors",
    "channel_figure",
    "observer_figure",
    "output_figure",
    "rms_figure",
    "save_figure",
]

#: Line colour per ILC law, as in the paper's figures.
LAW_COLORS: dict[str, str] = {
    "smc": "#d62728",  # red: proposed method
    "armstrong": "#1f77b4",  # blue: Armstrong-type (reconstruction)
    "p": "#2ca02c",  # green: P-type ILC
}
#: Colours for other laws and repeated laws (tab10 without red, blue and green).
OTHER_COLORS = ("#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#000080")

DPI = 120
LINE_WIDTH = 1.6
SINGLE_SIZE = (6.4, 4.4)
PANEL_SIZE = (4.6, 3.3)


def campaign_colors(campaigns: Sequence[CampaignData], colors: Sequence[str | None] | None = None) -> list[str]:
    """Line colour of each campaign.

    Parameters
    ----------
    campaigns : sequence of CampaignData
        Campaigns in drawing order.
    colors : sequence of str or None, optional
        One matplotlib colour per campaign; ``None`` entries (or no sequence) are chosen
        automatically.

    Returns
    -------
    list of str
        The first campaign of a law in :data:`LAW_COLORS` gets that law's colour; every
        other campaign gets the next unused colour of :data:`OTHER_COLORS`.

    Raises
    ------
    ValueError
        If ``colors`` does not have one entry per campaign.
    """
    if colors is not None and len(colors) != len(campaigns):
        raise ValueError(f"colors must have one entry per campaign ({len(campaigns)}), got {len(colors)}")
    chosen = list(colors) if colors is not None else [None] * len(campaigns)
    used_laws: set[str] = set()
    others = iter(OTHER_COLORS * (1 + len(campaigns) // len(OTHER_COLORS)))
    result = []
    for campaign, color in zip(campaigns, chosen, strict=True):
        if color is None:
            law = campaign.law
            if law in LAW_COLORS and law not in used_laws:
                color = LAW_COLORS[law]
            else:
                color = next(others)
            used_laws.add(law)
        result.append(color)
    return result


def rms_figure(
    campaigns: Sequence[CampaignData],
    title: str,
    log_y: bool = True,
    max_iteration: int | None = None,
    colors: Sequence[str | None] | None = None,
) -> Figure:
    """RMS tracking error against iteration (paper Figs. 1, 4, 6, 7, 10).

    Parameters
    ----------
    campaigns : sequence of CampaignData
        One line each, labelled with ``campaign.label``.
    title : str
        Axes title.
    log_y : bool, optional
        Logarithmic RMS axis (default); non-positive values are masked.
    max_iteration : int, optional
        Largest iteration k shown (inclusive); all trials by default.
    colors : sequence of str or None, optional
        Colour per campaign, see :func:`campaign_colors`.

    Returns
    -------
    Figure
        One axes; one line per campaign, plus hollow markers (a scatter collection,
        not a line) at every reaching-to-sliding switch,
        see :meth:`~smcilc.reports.results.CampaignData.phase_switches`. The legend lists the
        campaigns in order, then the switch marker.

    Raises
    ------
    ValueError
        If no campaign is given or ``max_iteration`` is negative.
    """
    _check_campaigns(campaigns)
    limit = _check_max_iteration(max_iteration)
    fig, ax = _single_axes()
    switch_labelled = False
    for campaign, color in zip(campaigns, campaign_colors(campaigns, colors), strict=True):
        k, rms = campaign.iterations, campaign.rms
        shown = k <= limit
        ax.plot(k[shown], rms[shown], color=color, linewidth=LINE_WIDTH, label=campaign.label)
        switches = campaign.phase_switches()
        switches = switches[switches <= limit]
        if switches.size:
            ax.scatter(
                k[switches],
                rms[switches],
                s=46,
                marker="o",
                facecolors="white",
                edgecolors=color,
                linewidths=1.6,
                zorder=3,
                label="_nolegend_" if switch_labelled else "reaching \u2192 sliding",
            )
            switch_labelled = True
    if log_y:
        ax.set_yscale("log", nonpositive="mask")
    last = max(int(min(c.iterations[-1], limit)) for c in campaigns)
    ax.set_xlim(0, max(last, 1))
    _style_axes(ax, title, "Iteration k", "RMS(e$_k$)", log_y)
    handles, labels = ax.get_legend_handles_labels()
    order = sorted(range(len(labels)), key=lambda i: labels[i] == "reaching \u2192 sliding")  # marker entry last
    ax.legend([handles[i] for i in order], [labels[i] for i in order], loc="best", fontsize="small", framealpha=0.9)
    return fig


def output_figure(
    campaigns: Sequence[CampaignData],
    iterations: Sequence[int],
    title: str,
    colors: Sequence[str | None] | None = None,
    ncols: int | None = None,
) -> Figure:
    """Output trajectories at selected iterations (paper Figs. 2, 5, 8, 9).

    Parameters
    ----------
    campaigns : sequence of CampaignData
        Campaigns to compare; each panel shows every campaign's ``y_k`` against ``t``.
    iterations : sequence of int
        Trial indices k (0-based, as in ``metrics.csv``), one panel each.
    title : str
        Figure title.
    colors : sequence of str or None, optional
        Colour per campaign, see :func:`campaign_colors`.
    ncols : int, optional
        Panel columns; by default 1 for one panel, 2 for up to four (a 2x2 grid for
        four), else 3.

    Returns
    -------
    Figure
        One axes per iteration. Each holds the reference ``y_d`` as a dashed black line
        (one per distinct reference among the campaigns, normally one) followed by one
        solid line per campaign. The legend is in the first panel.

    Raises
    ------
    ValueError
        If no campaign or iteration is given, or an iteration is negative or beyond a
        campaign's last trial.
    """
    _check_campaigns(campaigns)
    ks = [int(k) for k in iterations]
    if not ks:
        raise ValueError("output_figure needs at least one iteration")
    for k in ks:
        if k < 0:
            raise ValueError(f"iteration {k} is negative")
        for campaign in campaigns:
            if k >= campaign.n_trials:
                raise ValueError(
                    f"iteration {k} is beyond campaign {campaign.label!r} ({campaign.n_trials} trials, k = 0.."
                    f"{campaign.n_trials - 1})"
                )
    n = len(ks)
    if ncols is None:
        ncols = 1 if n == 1 else 2 if n <= 4 else 3
    if ncols < 1:
        raise ValueError(f"ncols must be >= 1, got {ncols}")
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = _new_figure((PANEL_SIZE[0] * ncols, PANEL_SIZE[1] * nrows + 0.5))
    grid = fig.subplots(nrows, ncols, squeeze=False)
    panels = list(grid.flat)
    for extra in panels[n:]:
        fig.delaxes(extra)
    palette = campaign_colors(campaigns, colors)
    time_label = _with_unit("Time point t", campaigns, "time_unit")
    output_label = _with_unit("Output", campaigns, "output_unit")
    references = _distinct_references(campaigns)
    for index, (ax, k) in enumerate(zip(panels, ks, strict=False)):
        for number, (t, y_d) in enumerate(references):
            label = "Reference y$_d$" if len(references) == 1 else f"Reference y$_d$ ({number + 1})"
            ax.plot(t, y_d, linestyle="--", color="black", linewidth=1.4, label=label, zorder=3)  # on top of y_k
        for campaign, color in zip(campaigns, palette, strict=True):
            ax.plot(campaign.signals["t"], campaign.signals["y"][k], color=color, linewidth=LINE_WIDTH,
                    label=campaign.label)
        below = index + ncols < n
        _style_axes(ax, f"k = {k}", None if below else time_label, output_label if index % ncols == 0 else None, False)
        if index == 0:
            ax.legend(loc="best", fontsize="x-small", framealpha=0.9)
    fig.suptitle(title)
    return fig


def observer_figure(
    campaigns: Sequence[CampaignData],
    title: str,
    max_iteration: int | None = 100,
    colors: Sequence[str | None] | None = None,
    log_y: bool = False,
) -> Figure:
    """RMS error of the disturbance observer against iteration (paper Fig. 3).

    Parameters
    ----------
    campaigns : sequence of CampaignData
        Campaigns to draw; those without any finite ``observer_rms_error`` (no observer
        or no disturbance probe) are skipped.
    title : str
        Axes title.
    max_iteration : int or None, optional
        Largest iteration k shown (inclusive), 100 by default as in the paper; ``None``
        shows all trials.
    colors : sequence of str or None, optional
        Colour per campaign (one entry per given campaign, skipped ones included).
    log_y : bool, optional
        Logarithmic error axis (linear by default).

    Returns
    -------
    Figure
        One axes with one line per campaign that has observer data.

    Raises
    ------
    ValueError
        If no campaign has observer data or ``max_iteration`` is negative.
    """
    _check_campaigns(campaigns)
    limit = _check_max_iteration(max_iteration)
    palette = campaign_colors(campaigns, colors)
    drawn = [(c, color) for c, color in zip(campaigns, palette, strict=True)
             if np.any(np.isfinite(c.metrics["observer_rms_error"]))]
    if not drawn:
        names = ", ".join(repr(c.label) for c in campaigns)
        raise ValueError(f"no campaign has observer data (observer_rms_error all nan): {names}")
    fig, ax = _single_axes()
    for campaign, color in drawn:
        k = campaign.iterations
        shown = k <= limit
        ax.plot(k[shown], campaign.metrics["observer_rms_error"][shown], color=color, linewidth=LINE_WIDTH,
                label=campaign.label)
    if log_y:
        ax.set_yscale("log", nonpositive="mask")
    last = max(int(min(c.iterations[-1], limit)) for c, _ in drawn)
    ax.set_xlim(0, max(last, 1))
    _style_axes(ax, title, "Iteration k", "RMS($\\theta_k - \\hat{\\theta}_k$)", log_y)
    ax.legend(loc="best", fontsize="small", framealpha=0.9)
    return fig


def channel_figure(campaign: CampaignData, title: str, log_y: bool = True) -> Figure:
    """A campaign on a plant with several channels: the RMS of each output against iteration, and the learned
    input of each input (the last trial) against time.

    Parameters
    ----------
    campaign : CampaignData
        Any campaign (a SISO one gives one line in each panel).
    title : str
        Figure title.
    log_y : bool, optional
        Logarithmic RMS axis (default).

    Returns
    -------
    Figure
        Two axes: left one line per output (labelled with its name) and the RMS over every output (dashed, when
        there are several); right one line per input, ``u_K(t)`` at the input instants ``t - d h``.
    """
    fig = _new_figure((2 * PANEL_SIZE[0] + 1.0, PANEL_SIZE[1] + 0.6))
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    per_output = campaign.channel_rms
    for i, name in enumerate(campaign.outputs[: per_output.shape[1]]):
        left.plot(campaign.iterations, per_output[:, i], color=OTHER_COLORS[i % len(OTHER_COLORS)],
                  linewidth=LINE_WIDTH, label=name)
    if per_output.shape[1] > 1:
        left.plot(campaign.iterations, campaign.rms, color="black", linestyle="--", linewidth=1.0,
                  label="all outputs")
    if log_y:
        left.set_yscale("log", nonpositive="mask")
    _style_axes(left, "RMS per output", "Iteration k", "RMS(e$_k$)", log_y)
    left.legend(loc="best", fontsize="small", framealpha=0.9)
    u = campaign.signals["u"][-1]
    u = u if u.ndim == 2 else u[:, None]
    t = campaign.signals["t"]
    h = float(t[1] - t[0]) if t.size > 1 else 1.0
    degree = int(campaign.manifest.get("identification", {}).get("relative_degree", 1))
    for j, name in enumerate(campaign.inputs[: u.shape[1]]):
        right.step(t - degree * h, u[:, j], where="post", color=OTHER_COLORS[j % len(OTHER_COLORS)],
                   linewidth=LINE_WIDTH, label=name)
    _style_axes(right, f"Learned inputs (trial {campaign.n_trials - 1})", "t", "u$_K$(t)", False)
    right.legend(loc="best", fontsize="small", framealpha=0.9)
    fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write a figure as PNG, atomically.

    The image goes to a temporary file beside ``path`` that then replaces it
    (:func:`smcilc.cosim.io.atomic_path`), so readers never see a partial file.

    Parameters
    ----------
    fig : Figure
        Figure to save (at 120 dpi).
    path : str or Path
        Destination; parent directories are created.

    Returns
    -------
    Path
        ``path``.
    """
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png")
    return Path(path)


# --------------------------------------------------------------------------- helpers


def _new_figure(size: tuple[float, float]) -> Figure:
    fig = Figure(figsize=size, layout="tight")
    FigureCanvasAgg(fig)
    return fig


def _single_axes() -> tuple[Figure, Axes]:
    fig = _new_figure(SINGLE_SIZE)
    return fig, fig.add_subplot()


def _style_axes(ax: Axes, title: str, xlabel: str | None, ylabel: str | None, log_y: bool) -> None:
    ax.set_title(title)
    if xlabel:
        ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.grid(True, which="major", alpha=0.45, linewidth=0.7)
    if log_y:
        ax.grid(True, which="minor", alpha=0.15, linewidth=0.5)


def _check_campaigns(campaigns: Sequence[CampaignData]) -> None:
    if len(campaigns) == 0:
        raise ValueError("at least one campaign is needed")


def _check_max_iteration(max_iteration: int | None) -> float:
    if max_iteration is None:
        return math.inf
    if max_iteration < 0:
        raise ValueError(f"max_iteration must be >= 0, got {max_iteration}")
    return max_iteration


def _with_unit(text: str, campaigns: Sequence[CampaignData], key: str) -> str:
    """``text [unit]`` when every campaign's scenario names the same unit under ``key``."""
    units = {c.manifest["scenario"].get(key) for c in campaigns}
    if len(units) == 1:
        unit = units.pop()
        if isinstance(unit, str) and unit:
            return f"{text} [{unit}]"
    return text


def _distinct_references(campaigns: Sequence[CampaignData]) -> list[tuple[np.ndarray, np.ndarray]]:
    references: list[tuple[np.ndarray, np.ndarray]] = []
    for campaign in campaigns:
        t, y_d = campaign.signals["t"], campaign.signals["y_d"]
        if not any(t.shape == rt.shape and np.allclose(t, rt) and np.allclose(y_d, ry, equal_nan=True)
                   for rt, ry in references):
            references.append((t, y_d))
    return references
