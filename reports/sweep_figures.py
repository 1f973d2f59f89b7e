"""Figures of a sweep (``smcilc sweep``): how robust a gain is across seeds and along a swept gain.

The functions take the sweep's rows (``sweep.csv`` as dicts) and RMS curves (``curves.csv`` by point) and
return :class:`matplotlib.figure.Figure` objects (Agg canvas, nothing shown).

==========================  =========================================================================
function                    content
==========================  =========================================================================
:func:`figure_rms_bands`    RMS over trials: median and 10-90 % band over the seeds, per parameter set
:func:`figure_against`      final RMS or trials to 1 % against a swept gain (median, min-max band)
:func:`write_sweep_figures` the figures that apply to a sweep, as PNG files
==========================  =========================================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from smcilc.reports.campaign_figures import save_figure

__all__ = ["MAX_BANDS", "figure_against", "figure_rms_bands", "write_sweep_figures"]

#: Parameter sets drawn in the band figure (evenly picked along the sweep when there are more).
MAX_BANDS = 6


def _is_seed(key: str) -> bool:
    return key == "seed" or key.endswith(".seed")


def _varying(rows: Sequence[dict], keys: Sequence[str]) -> list[str]:
    """The non-seed keys that take more than one value (single values do not tell points apart)."""
    return [k for k in keys if not _is_seed(k) and len({repr(r[k]) for r in rows}) > 1]


def _groups(rows: Sequence[dict], keys: Sequence[str]) -> dict[tuple, list[dict]]:
    """Rows grouped by their varying non-seed parameters, in sweep order."""
    fixed = _varying(rows, keys)
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in fixed), []).append(row)
    return groups


def _label(fixed: Sequence[str], values: tuple) -> str:
    return ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in zip(fixed, values,
                                                                                                 strict=True)) or "all"


def _figure(size: tuple[float, float] = (7.2, 4.4)):
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def figure_rms_bands(rows: Sequence[dict], curves: dict[int, np.ndarray], keys: Sequence[str], title: str) -> Figure:
    """RMS against trial: per set of non-seed parameters the median over seeds and a 10-90 % band.

    Parameters
    ----------
    rows : sequence of dict
        One per point, with ``point`` and the swept keys.
    curves : dict
        Point -> RMS per trial (points that failed have none).
    keys : sequence of str
        The swept keys; ``seed`` and ``*.seed`` are the Monte Carlo dimension.
    title : str

    Returns
    -------
    Figure
        Log-scale RMS; with one realisation per set, plain lines. Campaigns that stopped early (diverged)
        end where they stopped; the band covers the trials every realisation reached.
    """
    groups = _groups(rows, keys)
    chosen = list(groups)
    if len(chosen) > MAX_BANDS:
        chosen = [chosen[int(round(i))] for i in np.linspace(0, len(chosen) - 1, MAX_BANDS)]
    fig, ax = _figure()
    colors = [f"C{i}" for i in range(10)]
    for color, values in zip(colors, chosen, strict=False):
        series = [curves[r["point"]] for r in groups[values] if r["point"] in curves]
        if not series:
            continue
        n = min(s.size for s in series)
        stack = np.vstack([s[:n] for s in series])
        k = np.arange(n)
        label = _label(_varying(rows, keys), values)
        if stack.shape[0] == 1:
            ax.plot(np.arange(series[0].size), series[0], color=color, linewidth=1.4, label=label)
            continue
        lo, med, hi = np.nanpercentile(stack, [10, 50, 90], axis=0)
        ax.fill_between(k, lo, hi, color=color, alpha=0.22, linewidth=0)
        ax.plot(k, med, color=color, linewidth=1.5, label=f"{label} (median, 10-90 % of {stack.shape[0]})")
    ax.set_yscale("log", nonpositive="mask")
    ax.set_xlabel("trial k")
    ax.set_ylabel("RMS(e$_k$)")
    ax.set_title(title)
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(fontsize="x-small", loc="best")
    return fig


def figure_against(rows: Sequence[dict], keys: Sequence[str], x_key: str, y_key: str, title: str) -> Figure:
    """A result (``final_rms`` or ``trials_to_1pct``) against a swept numeric key.

    Parameters
    ----------
    rows : sequence of dict
        One per point.
    keys : sequence of str
        The swept keys; one line per combination of the other non-seed keys.
    x_key : str
        The swept key on the x axis.
    y_key : str
        ``final_rms`` (log scale; diverged points marked) or ``trials_to_1pct`` (points that never reach
        1 % are counted in the legend).
    title : str

    Returns
    -------
    Figure
        Median over seeds with a min-max band.
    """
    others = [k for k in _varying(rows, keys) if k != x_key]
    lines: dict[tuple, dict[float, list]] = {}
    never: dict[tuple, int] = {}
    diverged_x: dict[tuple, list] = {}
    for row in rows:
        line = tuple(row[k] for k in others)
        y = row.get(y_key)
        if row.get("diverged"):
            diverged_x.setdefault(line, []).append(row[x_key])
        if y is None:
            never[line] = never.get(line, 0) + 1
            continue
        lines.setdefault(line, {}).setdefault(float(row[x_key]), []).append(float(y))
    fig, ax = _figure()
    share = ax.twinx() if y_key == "trials_to_1pct" else None
    for i, (line, by_x) in enumerate(sorted(lines.items(), key=lambda kv: str(kv[0]))):
        xs = sorted(by_x)
        med = [float(np.median(by_x[x])) for x in xs]
        color = f"C{i % 10}"
        label = ", ".join(f"{k} = {v}" for k, v in zip(others, line, strict=True)) or "median"
        if never.get(line) and y_key == "trials_to_1pct":
            label += f" (median of those reaching 1 %; {never[line]} never do)"
        if any(len(by_x[x]) > 1 for x in xs):
            ax.fill_between(xs, [min(by_x[x]) for x in xs], [max(by_x[x]) for x in xs], color=color, alpha=0.2,
                            linewidth=0)
        ax.plot(xs, med, color=color, marker=".", linewidth=1.4, label=label)
        if share is not None:
            reached = {}
            for row in rows:
                if tuple(row[k] for k in others) == line and not row.get("error"):
                    reached.setdefault(float(row[x_key]), []).append(row[y_key] is not None)
            xr = sorted(reached)
            share.plot(xr, [float(np.mean(reached[x])) for x in xr], color=color, linestyle=":", marker="s",
                       markersize=3, linewidth=1.0)
        if y_key == "final_rms" and diverged_x.get(line):
            top = max(max(v) for v in by_x.values())
            ax.scatter(diverged_x[line], [top] * len(diverged_x[line]), marker="x", color=color, zorder=3,
                       label=f"diverged ({len(diverged_x[line])})")
    if y_key == "final_rms":
        ax.set_yscale("log", nonpositive="mask")
    if share is not None:
        share.set_ylim(-0.05, 1.05)
        share.set_ylabel("fraction of points reaching 1 % (dotted)")
    ax.set_xlabel(x_key)
    ax.set_ylabel({"final_rms": "final RMS", "trials_to_1pct": "trials to 1 % of the initial RMS"}.get(y_key, y_key))
    ax.set_title(title)
    ax.grid(True, alpha=0.35, linewidth=0.6)
    if lines:
        ax.legend(fontsize="x-small", loc="best")
    return fig


def _numeric(rows: Sequence[dict], key: str) -> bool:
    values = {row[key] for row in rows}
    return len(values) > 1 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                   for v in values)


def write_sweep_figures(out: str | Path, rows: Sequence[dict], curves: dict[int, np.ndarray],
                        keys: Sequence[str], name: str) -> list[Path]:
    """Write the figures that apply: the RMS bands always; final RMS and trials to 1 % against the first
    numeric non-seed key when there is one. Returns the PNG paths."""
    out = Path(out)
    paths = [save_figure(figure_rms_bands(rows, curves, keys, f"{name}: RMS over trials"), out / "sweep_rms.png")]
    gains = [k for k in keys if not _is_seed(k) and _numeric(rows, k)]
    if gains:
        x = gains[0]
        paths.append(save_figure(figure_against(rows, keys, x, "final_rms", f"{name}: final RMS against {x}"),
                                 out / "sweep_final_rms.png"))
        trials = figure_against(rows, keys, x, "trials_to_1pct", f"{name}: trials to 1 % against {x}")
        paths.append(save_figure(trials, out / "sweep_trials_to_1pct.png"))
    return paths
