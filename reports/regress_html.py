"""Self-contained HTML summary of a regression run (reads suite records only).

The page (inline CSS, figures as inline base64 PNG, no scripts or links) shows

- a banner with the counts and the exit status;
- a table of every case, coloured by verdict (pass, fail, error, new, stale, missing), improvements
  marked as such, with what changed, final RMS and trials to 1 % against the baseline, the certificate
  and the FMU (a changed sha256 is flagged);
- for every changed case (fail or stale with a baseline): the RMS ratio to the baseline in its tube, the
  learned input's and the plant fingerprint's differences in their tolerances;
- the history of the last runs from ``history.jsonl``: a verdict grid (one column per run id, to the second)
  and the drift, the share of its tolerance each case used per run, so that a slow drift over weeks is
  visible before it fails.

==========================  ===============================================================
function                    content
==========================  ===============================================================
:func:`figure_case`         RMS ratio, learned input and plant fingerprint against their tolerances
:func:`figure_drift`        share of its tolerance each case used, over the runs in the history
:func:`render_regress_html` the page
:func:`write_regress_html`  atomic write of ``index.html``
==========================  ===============================================================
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from smcilc.cosim.io import write_text_atomic
from smcilc.reports.regress_junit import xml_safe

__all__ = ["HISTORY_RUNS", "VERDICT_COLORS", "figure_case", "figure_drift", "render_regress_html",
           "write_regress_html"]

#: Runs shown in the history.
HISTORY_RUNS = 30
#: Background colour of each verdict (and of an improvement).
VERDICT_COLORS = {"pass": "#1e7b34", "fail": "#b3261e", "error": "#6a1b9a", "new": "#1565c0",
                  "stale": "#b36b00", "missing": "#757575", "improved": "#00838f"}
_LIGHT = {"pass": "#e8f5e9", "fail": "#fdecea", "error": "#f3e5f5", "new": "#e3f2fd", "stale": "#fff4ce",
          "missing": "#f1f1f1", "improved": "#e0f7fa"}
DPI = 100


def _e(x: Any) -> str:
    return html.escape(xml_safe(str(x)), quote=True)


def _g(x) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return "—" if not math.isfinite(x) else f"{x:.4g}"
    return str(x)


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(size: tuple[float, float], ncols: int = 1) -> tuple[Figure, list]:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]


def _tube_axes(ax, x, ratio, low, high, label: str, ylabel: str, title: str, log: bool) -> None:
    """A ratio (or normalised difference) per sample against its tolerance band, samples outside marked."""
    ax.fill_between([x[0] - 0.5, x[-1] + 0.5] if x.size else [0, 1], low, high, color="#9e9e9e", alpha=0.35,
                    linewidth=0, label=label)
    ax.axhline(1.0 if log else 0.0, color="black", linestyle="--", linewidth=1.0, label="baseline")
    ax.plot(x, ratio, color=VERDICT_COLORS["fail"], marker=".", markersize=3, linewidth=1.2, label="this run")
    with np.errstate(invalid="ignore"):
        outside = np.flatnonzero(~((ratio >= low) & (ratio <= high)))
    if outside.size:
        shown = np.where(np.isfinite(ratio[outside]), ratio[outside], high)
        ax.scatter(x[outside], shown, s=16, color=VERDICT_COLORS["fail"], zorder=3, label=f"{outside.size} outside")
    finite = ratio[np.isfinite(ratio)]
    if log:
        top = max(high, float(np.max(finite)) if finite.size else high) * (1 + (high - 1) * 0.5)
        bottom = min(low, float(np.min(finite[finite > 0])) if np.any(finite > 0) else low) / (1 + (high - 1) * 0.5)
        ax.set_yscale("log")
        ax.set_ylim(bottom, top)
    else:
        span = max(high, float(np.max(np.abs(finite))) if finite.size else high)
        ax.set_ylim(-1.3 * span, 1.3 * span)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize="medium")
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(fontsize="x-small", loc="best")


def figure_case(current, baseline, tolerances: dict, title: str) -> Figure:
    """This run against the baseline of one case, as ratios and differences inside their tolerances.

    Parameters
    ----------
    current, baseline : CaseData
        Objects with ``rms`` (per trial), ``u`` (learned input) and ``plant`` (fingerprint values) arrays and
        a ``record`` (its ``plant`` fingerprint record).
    tolerances : dict
        The case's tolerances (``rms_rtol``, ``rms_floor``, ``rms_atol``, ``u_rtol``, ``plant_rtol``).
    title : str

    Returns
    -------
    Figure
        Left: RMS ratio ``max(r_k, f) / max(b_k, f)`` per trial in the tube ``[1 / (1 + rms_rtol), 1 + rms_rtol]``
        (log scale). Middle: the learned input's difference over the baseline input's range, in
        ``± u_rtol``. Right (when both have a fingerprint): the plant fingerprint's difference over its largest
        baseline value, in ``± allowed``. Samples outside their band are marked.
    """
    fingerprints = (getattr(current, "plant", np.zeros(0)).size and getattr(baseline, "plant", np.zeros(0)).size
                    and current.plant.shape == baseline.plant.shape)
    fig, axes = _figure((12.5 if fingerprints else 10.5, 3.6), ncols=3 if fingerprints else 2)
    b, c = np.asarray(baseline.rms, dtype=float), np.asarray(current.rms, dtype=float)
    floor = max(tolerances["rms_atol"], tolerances["rms_floor"] * abs(b[0]) if b.size else 0.0, 1e-300)
    width = 1.0 + tolerances["rms_rtol"]
    n = min(b.size, c.size)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(c[:n], floor) / np.maximum(b[:n], floor)
    note = "" if b.size == c.size else f" ({c.size} trials vs {b.size})"
    _tube_axes(axes[0], np.arange(n), ratio, 1 / width, width, f"tube ×/÷ {width:g}, floor {floor:.2g}",
               "RMS / baseline RMS", f"RMS tracking error{note}", log=True)
    axes[0].set_xlabel("trial k")
    ub, uc = np.asarray(baseline.u, dtype=float), np.asarray(current.u, dtype=float)
    if ub.shape == uc.shape:
        ub2, uc2 = (ub, uc) if ub.ndim == 2 else (ub[:, None], uc[:, None])  # one column per input
        spans = np.maximum(np.ptp(ub2, axis=0), 1e-300) if ub2.size else np.ones(ub2.shape[1])
        scaled = (uc2 - ub2) / spans  # each input in its own range; several inputs: the worst at each sample
        worst = scaled[np.arange(scaled.shape[0]), np.argmax(np.abs(scaled), axis=1)] if scaled.size else scaled[:, 0]
        _tube_axes(axes[1], np.arange(ub2.shape[0]), worst, -tolerances["u_rtol"], tolerances["u_rtol"],
                   f"± {tolerances['u_rtol']:g}", "(u - u$_b$) / range(u$_b$)",
                   "learned input (last trial)" + (", worst input per sample" if ub.ndim == 2 else ""), log=False)
    axes[1].set_xlabel("sample t")
    if fingerprints:
        record = current.record.get("plant") or {}
        base_plant, cur_plant = np.asarray(baseline.plant, dtype=float), np.asarray(current.plant, dtype=float)
        scale = max(float(np.max(np.abs(base_plant))), 1e-300)
        allowed = tolerances.get("plant_rtol", 0.0)
        noise = max(record.get("noise") or 0.0, (baseline.record.get("plant") or {}).get("noise") or 0.0)
        if record.get("structure") == "dense":
            noise *= math.sqrt(base_plant.size)
        allowed = max(allowed, noise / scale)
        what = "column norm" if record.get("structure") == "dense" else "h$_i$"
        _tube_axes(axes[2], np.arange(base_plant.size), (cur_plant - base_plant) / scale, -allowed, allowed,
                   f"± {allowed:.2g}", f"Δ{what} / max |{what}$_b$|", "plant response (fingerprint)", log=False)
        axes[2].set_xlabel("index i")
    fig.suptitle(title, fontsize="medium")
    return fig


def _run_label(run: dict) -> str:
    """A run in the history: its id (start to the second, UTC), or its start time in older lines."""
    return run.get("run_id") or run.get("started", "?")


def _share_series(history: list[dict]) -> dict[str, list[float]]:
    """Per case, the largest share of a tolerance used in each run (nan where the run has none)."""
    names = sorted({n for run in history for n in run["cases"]})
    series = {}
    for name in names:
        values = []
        for run in history:
            shares = (run["cases"].get(name) or {}).get("shares") or {}
            finite = [v for v in shares.values() if isinstance(v, (int, float)) and math.isfinite(v)]
            values.append(max(finite) if finite else math.nan)
        series[name] = values
    return series


def figure_drift(history: list[dict], threshold: float = 1e-3, labelled: int = 8) -> Figure | None:
    """The share of its tolerance each case used, over the runs of the history.

    The share is the deviation from the baseline over the deviation allowed, the largest over the case's
    comparisons (RMS tube, learned input, plant response, gains, trials): 1 is where the case fails, and
    round-off far below a tube's floor is 0, so a slow drift towards failure stands out.

    Parameters
    ----------
    history : list of dict
        ``history.jsonl`` lines, oldest first.
    threshold : float
        Cases whose share never exceeds it are not drawn.
    labelled : int
        The cases that used most of their tolerance are named in the legend.

    Returns
    -------
    Figure or None
        None when no case used more than ``threshold`` of its tolerance in any run shown.
    """
    series = {n: v for n, v in _share_series(history).items()
              if any(math.isfinite(x) and x > threshold for x in v)}
    if not series:
        return None
    fig, (ax,) = _figure((10.5, 3.8))
    ranked = sorted(series, key=lambda n: -np.nanmax(np.asarray(series[n])))
    x = np.arange(len(history))
    for rank, name in enumerate(ranked):
        values = np.maximum(np.asarray(series[name]), threshold / 10)
        ax.plot(x, values, marker=".", linewidth=1.2, label=name if rank < labelled else "_nolegend_")
    ax.axhline(1.0, color=VERDICT_COLORS["fail"], linewidth=1.0, label="tolerance (fails above)")
    ax.set_yscale("log")
    ax.set_xticks(x, [_run_label(run) for run in history], rotation=45, ha="right", fontsize="x-small")
    ax.set_ylabel("share of tolerance used")
    ax.set_title(f"Drift: share of its tolerance each case used ({len(series)} case(s) above {threshold:g})")
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(fontsize="x-small", loc="best")
    return fig


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1280px;
color:#1b1b1b;line-height:1.4;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}
.banner{font-size:1.25em;font-weight:bold;padding:.6em 1em;border-radius:6px;margin:1em 0;color:#fff}
.banner small{display:block;font-size:.65em;font-weight:normal}
table{border-collapse:collapse;width:100%;font-size:.85em}
th,td{border:1px solid #d0d0d0;padding:.25em .45em;vertical-align:top;text-align:left}
th{background:#f1f3f5}td.num{text-align:right;font-family:ui-monospace,Menlo,Consolas,monospace;white-space:nowrap}
td.verdict{color:#fff;font-weight:bold;white-space:nowrap;width:1%}
.tag{display:inline-block;font-size:.75em;padding:0 .4em;border-radius:3px;color:#fff;margin-left:.3em}
.changed{color:#b3261e;font-weight:bold}
table.history td{padding:0;width:1.6em;height:1.3em;text-align:center;color:#fff;font-size:.75em}
table.history td.name{width:auto;color:#1b1b1b;text-align:left;padding:0 .4em;font-size:.85em}
figure{margin:1em 0;text-align:center}figure img{max-width:100%;border:1px solid #ddd}
.mono{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.9em}
details{margin:.3em 0}details ul{margin:.2em 0 .6em 0;font-size:.85em}
"""


def _verdict_cell(entry: dict) -> str:
    verdict = entry["verdict"]
    text = verdict
    if entry.get("improved"):
        text += " ▲ improved"
    if entry.get("baseline_updated"):
        text += " (baseline updated)"
    color = VERDICT_COLORS["improved" if entry.get("improved") else verdict]
    return f'<td class="verdict" style="background:{color}">{_e(text)}</td>'


def _what_changed(entry: dict) -> str:
    if entry["verdict"] == "error":
        error = entry.get("error") or {}
        return f"<b>{_e(error.get('kind', 'error'))}</b>: {_e(error.get('message', ''))}"
    failed = [c for c in entry["comparisons"] if not c["passed"]]
    was = entry.get("verdict_before_update")
    prefix = f"was {_e(was)} against the previous baseline. " if was not in (None, "pass") else ""
    if entry["verdict"] == "new":
        return prefix + "no baseline yet"
    if not failed:
        return prefix + "—"
    return prefix + "<br>".join(f"<b>{_e(c['name'])}</b>: {_e(c['detail'])}" for c in failed)


def _fmu_cell(entry: dict) -> str:
    fmu = entry.get("fmu") or {}
    sha, base = fmu.get("sha256"), entry.get("baseline_fmu_sha256")
    if not sha:
        return "<td>—</td>"
    changed = base is not None and base != sha
    mark = f' <span class="changed" title="baseline FMU {_e(base)}">changed</span>' if changed else ""
    return f'<td class="mono" title="{_e(sha)}">{_e(fmu.get("file", ""))}<br>{_e(sha[:12])}{mark}</td>'


def _pair(entry: dict, key: str) -> str:
    s, b = entry.get("summary") or {}, entry.get("baseline_summary") or {}
    cur, old = s.get(key), b.get(key)
    if not entry.get("baseline_summary"):
        return f'<td class="num">{_g(cur)}</td>'
    return f'<td class="num">{_g(cur)}<br><span style="color:#666">{_g(old)}</span></td>'


def _certificate_cell(entry: dict) -> str:
    cert = entry.get("certificate")
    if cert is None:
        return "<td>—</td>"
    if cert["passed"]:
        return "<td>pass</td>"
    answers = cert.get("failed_answers")
    checks = ", ".join(cert["failed"]) or "no check failed"
    if not answers:  # a record written before the certificate named its answers
        return f'<td title="{_e(checks)}">fail ({len(cert["failed"])} checks)</td>'
    return f'<td title="failed checks: {_e(checks)}">fail: {"<br>".join(_e(a) for a in answers)}</td>'


def _case_table(record: dict, times: dict) -> str:
    rows = []
    for entry in record["cases"]:
        light = _LIGHT["improved" if entry.get("improved") else entry["verdict"]]
        wall = times.get(entry["name"], {}).get("wall_time_s")
        rows.append(f'<tr style="background:{light}"><td><a href="#case-{_e(entry["name"])}">{_e(entry["name"])}</a>'
                    f'<br><span class="mono" style="color:#666">{_e(entry["scenario"]["source"])}</span></td>'
                    f'{_verdict_cell(entry)}<td>{_what_changed(entry)}</td>'
                    f'{_pair(entry, "final_rms")}{_pair(entry, "trials_to_1pct")}'
                    f'{_certificate_cell(entry)}{_fmu_cell(entry)}<td class="num">{_g(wall)} s</td></tr>')
    for name in record["missing"]:
        rows.append(f'<tr style="background:{_LIGHT["missing"]}"><td>{_e(name)}</td>'
                    f'<td class="verdict" style="background:{VERDICT_COLORS["missing"]}">missing</td>'
                    '<td colspan="6">the baseline has this case, the suite does not '
                    "(delete its folder to drop it)</td></tr>")
    head = ("<tr><th>case<br><small>scenario</small></th><th>verdict</th><th>what changed</th>"
            "<th>final RMS<br><small>baseline</small></th><th>trials to 1 %<br><small>baseline</small></th>"
            "<th>certificate</th><th>FMU<br><small>sha256</small></th><th>time</th></tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _history_table(history: list[dict]) -> str:
    runs = history[-HISTORY_RUNS:]
    names = sorted({n for run in runs for n in run["cases"]})
    head = "".join(f'<th title="run {_e(_run_label(run))}, started {_e(run.get("started", ""))}" '
                   f'style="font-size:.65em;writing-mode:vertical-rl">{_e(_run_label(run))}</th>' for run in runs)
    rows = []
    for name in names:
        cells = []
        for run in runs:
            entry = run["cases"].get(name)
            if entry is None:
                cells.append('<td style="background:#fff"></td>')
                continue
            key = "improved" if entry.get("improved") else entry["verdict"]
            cells.append(f'<td style="background:{VERDICT_COLORS.get(key, "#999")}" '
                         f'title="{_e(_run_label(run))}: {_e(key)}, final RMS {_g(entry.get("final_rms"))}">'
                         f'{_e(key[0].upper())}</td>')
        rows.append(f'<tr><td class="name">{_e(name)}</td>{"".join(cells)}</tr>')
    return f'<table class="history" style="width:auto"><tr><th>case</th>{head}</tr>{"".join(rows)}</table>'


def _legend() -> str:
    return " ".join(f'<span class="tag" style="background:{c}">{_e(k)}</span>' for k, c in VERDICT_COLORS.items())


def render_regress_html(record: dict, timing: dict, history: list[dict], pairs: dict) -> str:
    """The HTML page of a run.

    Parameters
    ----------
    record : dict
        ``regress.json``.
    timing : dict
        ``timing.json``.
    history : list of dict
        ``history.jsonl`` lines, oldest first (this run last).
    pairs : dict
        Case name -> (current, baseline) data with ``rms`` and ``u`` arrays, for the changed-case plots.
    """
    suite, counts = record["suite"], record["counts"]
    status = record["exit_status"]
    text = ", ".join(f"{n} {k}" for k, n in counts.items())
    if record["improved"]:
        text += f" ({len(record['improved'])} improved)"
    only_stale = status == 1 and "fail" not in counts
    meaning = {0: "PASS", 1: "STALE baseline: review and update" if only_stale else "FAIL: regressions to review",
               3: "ERROR: cases did not run"}
    color = VERDICT_COLORS["pass" if status == 0 else "error" if status == 3 else "stale" if only_stale else "fail"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>smcilc regress {_e(suite['name'])}</title><style>{_CSS}</style></head><body>",
        f"<h1>Regression suite <code>{_e(suite['name'])}</code></h1>",
        f"<div>{_e(suite.get('description', ''))}</div>",
        f'<div class="banner" style="background:{color}">{_e(meaning.get(status, status))} — {_e(text)}'
        f"<small>exit status {status} · started {_e(timing.get('started', ''))} · {_e(timing.get('engine', ''))} · "
        f"wall time {_g(timing.get('wall_time_s'))} s · baseline {_e(record['baseline'])}"
        + (f" · <b>baseline rewritten ({_e(record['update_baseline'])}): "
           f"{_e(', '.join(record.get('baseline_rewritten') or []) or 'no case')}</b>"
           if record["update_baseline"] else "") + "</small></div>",
        f"<h2>Cases</h2><p>{_legend()} · rows: this run, below it in grey the baseline.</p>",
        _case_table(record, timing.get("cases", {})),
    ]
    changed = [e for e in record["cases"] if e["name"] in pairs
               and (e["verdict"] in ("fail", "stale") or e.get("verdict_before_update") not in (None, "pass", "new"))]
    parts.append(f"<h2>Changed cases ({len(changed)})</h2>")
    if not changed:
        parts.append("<p>No case differs from its baseline.</p>")
    for entry in changed:
        current, baseline = pairs[entry["name"]]
        fig = figure_case(current, baseline, entry["tolerances"], entry["name"])
        parts.append(f'<figure id="plot-{_e(entry["name"])}"><img alt="{_e(entry["name"])}: baseline vs this run" '
                     f'src="data:image/png;base64,{_png(fig)}"><figcaption>{_what_changed(entry)}</figcaption></figure>')
    parts.append(f"<h2>History (last {min(len(history), HISTORY_RUNS)} of {len(history)} runs)</h2>")
    parts.append(_history_table(history))
    drift = figure_drift(history[-HISTORY_RUNS:])
    if drift is None:
        parts.append("<p>No case used more than 0.1 % of a tolerance in any run shown: no drift.</p>")
    else:
        parts.append(f'<figure><img alt="drift" src="data:image/png;base64,{_png(drift)}"><figcaption>The share of '
                     "its tolerance each case used per run (deviation over the deviation allowed, the largest over "
                     "its comparisons); a line creeping towards 1 is a drift that has not failed yet."
                     "</figcaption></figure>")
    parts.append("<h2>Comparisons</h2>")
    for entry in record["cases"]:
        items = "".join(f"<li>{'✔' if c['passed'] else '✘'} <b>{_e(c['name'])}</b>: {_e(c['detail'])}</li>"
                        for c in entry["comparisons"])
        parts.append(f'<details id="case-{_e(entry["name"])}"><summary>{_e(entry["name"])}: {_e(entry["verdict"])}'
                     f"</summary><ul>{items or '<li>no comparisons</li>'}</ul></details>")
    parts.append("</body></html>\n")
    return "".join(parts)


def write_regress_html(directory: str | Path, record: dict, timing: dict, history: list[dict], pairs: dict) -> Path:
    """Write ``index.html`` of a run into ``directory`` atomically; returns its path."""
    return write_text_atomic(Path(directory) / "index.html", render_regress_html(record, timing, history, pairs))
