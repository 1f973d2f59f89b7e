"""Plain-text tables and summaries that the CLI prints, sized to the terminal.

:func:`format_table` lays a table out in at most ``width`` columns when given (every line, the rule under the header
too): the columns keep their natural width while the table fits, and the widest give way first, their cells
wrapped at word boundaries (a word longer than its column is broken).  :func:`terminal_width` asks the terminal
(``COLUMNS`` wins; output into a pipe or a file is not wrapped).  Colour (:func:`paint`) is added only
when :func:`use_colour` says the stream is a TTY, ``NO_COLOR`` (https://no-color.org) is not set and the terminal
is not ``dumb``; colour codes never count toward a width.
"""

from __future__ import annotations

import os
import sys
import textwrap
from collections.abc import Callable, Iterable, Sequence
from typing import TextIO

#: The narrowest a column is made before every column gets an equal share of the width.
MIN_COLUMN = 8
_GAP = "  "
_ANSI = {"green": "32", "red": "31", "yellow": "33", "grey": "90", "bold": "1"}
#: Colour of each status, answer and verdict word.
COLOURS = {"pass": "green", "fail": "red", "not_applicable": "grey", "yes": "green", "no": "red",
           "undecided": "yellow", "n/a": "grey", "PASS": "green", "FAIL": "red", "error": "red", "stale": "yellow",
           "new": "yellow", "missing": "grey", "improved": "green"}


def terminal_width(stream: TextIO | None = None) -> int | None:
    """Columns of the terminal ``stream`` (default stdout) shows: ``COLUMNS`` if set, else the terminal's own width;
    None for a pipe or a file (lines are not wrapped there, so they stay one line each for grep and logs)."""
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return max(20, int(columns))
    stream = sys.stdout if stream is None else stream
    try:
        columns = os.get_terminal_size(stream.fileno()).columns if stream.isatty() else 0
    except (AttributeError, OSError, ValueError):  # no file descriptor (a captured stream), or a closed one
        return None
    return max(20, columns) if columns else None  # a terminal that does not say its size: not wrapped


def use_colour(stream: TextIO) -> bool:
    """Whether to colour what goes to ``stream``: a TTY, no ``NO_COLOR``, a terminal that is not ``dumb``."""
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and "NO_COLOR" not in os.environ and os.environ.get("TERM") != "dumb"


def paint(text: str, colour: str | None, enabled: bool) -> str:
    """``text`` in ``colour`` (green, red, yellow, grey, bold) when ``enabled``, else ``text`` as it is."""
    if not enabled or not colour or not text:
        return text
    return f"\033[{_ANSI[colour]}m{text}\033[0m"


def wrap(text: str, width: int | None, indent: str = "  ") -> str:
    """Prose wrapped at ``width`` at word boundaries (continuation lines indented); None: as it is."""
    if width is None:
        return text
    return "\n".join(textwrap.fill(line, width, subsequent_indent=indent, break_on_hyphens=False) or line
                     for line in text.split("\n"))


def _widths(natural: list[int], room: int) -> list[int]:
    """Column widths summing to at most ``room``: the widest columns are capped first, at one common width (what the
    cap leaves over goes back to them); if even MIN_COLUMN does not fit, every column gets an equal share."""
    if sum(natural) <= room:
        return list(natural)
    for cap in range(max(natural), MIN_COLUMN - 1, -1):
        widths = [min(w, cap) for w in natural]
        if sum(widths) <= room:
            spare = room - sum(widths)
            for i in (i for i, w in enumerate(natural) if w > cap):
                give = min(spare, natural[i] - cap)
                widths[i] += give
                spare -= give
            return widths
    share = max(1, room // len(natural))
    return [min(w, share) for w in natural]


def _pieces(text: str, width: int | None) -> list[str]:
    """A cell's line as the lines of its column: wrapped at words at ``width`` (None: as it is)."""
    if width is None:
        return [text]
    return textwrap.wrap(text, max(1, width), break_on_hyphens=False) or [""]


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]], width: int | None = None,
                 style: Callable[[int, int, str], str | None] | None = None, colour: bool = False) -> str:
    """A plain-text table with left-aligned columns, in at most ``width`` columns when given.

    Parameters
    ----------
    header : sequence of str
        Column titles (an empty title makes an untitled column).
    rows : sequence of sequences
        Cells, shown with ``str``; a cell's own line breaks are kept.
    width : int, optional
        The most characters any line may have (cells wrap at words); None: every cell on one line.
    style : callable, optional
        ``style(row, column, text)``: the colour name of a data cell (row 0 is the first data row), or None.
    colour : bool
        Apply ``style`` (see :func:`use_colour`).

    Returns
    -------
    str
        The header, a rule, the rows; trailing blanks stripped.
    """
    table = [[str(c) for c in header], *[[str(c) for c in row] for row in rows]]
    n = len(table[0])
    if any(len(row) != n for row in table):
        raise ValueError(f"every row needs {n} cells")
    natural = [max(len(part) for row in table for part in row[i].split("\n")) for i in range(n)]
    widths = natural if width is None else _widths(natural, max(n, width - len(_GAP) * (n - 1)))
    lines = []
    for r, row in enumerate(table):
        cells = [[piece for part in row[i].split("\n") for piece in _pieces(part, widths[i] if width else None)]
                 for i in range(n)]
        for k in range(max(len(c) for c in cells)):
            parts = []
            for i in range(n):
                text = cells[i][k] if k < len(cells[i]) else ""
                name = style(r - 1, i, row[i]) if style is not None and colour and r > 0 else None
                parts.append(paint(text, name, colour) + " " * (widths[i] - len(text)))
            lines.append(_GAP.join(parts).rstrip())
        if r == 0:
            lines.append(_GAP.join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(x) -> str:
    if x is None:
        return "-"
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def summary_table(results: Iterable) -> str:
    """One row per campaign: initial/final RMS, trials to 10 % and 1 %, gains."""
    rows = []
    for r in results:
        s, g = r.summary, r.manifest["gains"]
        kind, given = r.manifest["law"].get("law", r.scenario.law.kind), r.scenario.law.kind
        gamma = "matrix" if isinstance(g["gamma"], list) else _fmt(g["gamma"])
        rows.append([r.scenario.name, kind if kind == given else f"{given}: {kind}", _fmt(s["initial_rms"]),
                     _fmt(s["final_rms"]), _fmt(s["trials_to_10pct"]), _fmt(s["trials_to_1pct"]), gamma, _fmt(g["l"]),
                     "-" if s["diverged_at"] is None else f"trial {s['diverged_at']}"])
        for o in s.get("per_output", ()):
            rows.append([f"  {o['output']}", "", _fmt(o["initial_rms"]), _fmt(o["final_rms"]),
                         _fmt(o["trials_to_10pct"]), _fmt(o["trials_to_1pct"]), "", "", ""])
    return format_table(["scenario", "law", "initial RMS", "final RMS", "to 10 %", "to 1 %", "gamma", "l",
                         "diverged"], rows)


def _matrix(rows) -> str:
    return "[" + "; ".join(", ".join(_fmt(x) for x in row) for row in rows) + "]"


def identification_lines(info: dict, ident: dict) -> list[str]:
    """The run summary's lines on how the plant was identified: amplitude, noise floor, rollback, self-checks."""
    lines = []
    if "channels" in ident:  # several channels: per input and per output
        ch = ident["channels"]
        lines.append("identification amplitudes " + ", ".join(
            f"{name} {a:g}" for name, a in zip(ch["inputs"], ch["amplitudes"], strict=True))
                     + f" ({ident['amplitude_source']})")
        lines += [f"noise floor of {o['output']}: {o['noise']['described']}" for o in ch["per_output"]]
    elif "amplitude_source" in ident:  # identifications before issue 19 recorded neither
        lines.append(f"identification amplitude {ident['amplitude']:g} ({ident['amplitude_source']}); "
                     f"noise floor {ident['noise']['described']}")
    rollback = info.get("rollback", "")
    if rollback.startswith("not honoured: "):
        lines.append(f"NOTE: the FMU does not honour noSetFMUStatePriorToCurrentPoint = false "
                     f"({rollback.removeprefix('not honoured: ')}): trials restart by {info['restart_method']}, "
                     "stepped with true")
    if ident.get("reads", {}).get("perturb"):
        reads = ident["reads"]
        lines.append(f"NOTE: start-of-step reads differ from end-of-step reads by {reads['max_abs_difference']:.3g} "
                     f"(allowed {reads['allowance']:.3g}): {reads['note']}")
    if ident.get("feedthrough_note"):
        lines.append(f"WARNING: {ident['feedthrough_note']}")
    if ident.get("stepping_warning"):
        lines.append(f"WARNING: {ident['stepping_warning']}")
    return lines


def run_summary(result) -> str:
    """What ``smcilc run`` prints under the table: the plant, wall time, identified assumptions and gain safety."""
    from smcilc.cosim.constrained_design import constraint_lines
    from smcilc.cosim.ilc.lifted import format_bytes  # scipy: not needed by the CLI's other commands

    info, ident = result.manifest["plant"], result.manifest["identification"]
    d = ident["relative_degree"]
    degree = {0: "direct feedthrough: e(t) updates u(t)", 1: "e(t+1) updates u(t), as in the paper"}.get(
        d, f"delay: e(t+{d}) updates u(t)")
    repeat = "yes" if ident["repeatable"] else f"to {ident['repeatability_max_abs']:.2g} (Assumption 1 fails)"
    if ident["linear"]:
        linear = f"linear to the noise floor {ident['noise_floor']:.2g}"
    else:
        linear = (f"NONLINEAR (threshold {ident['superposition_threshold']:.2g}): H is a "
                  f"{ident['H_label']}")
    loop = info.get("trial_loop", "ctypes") + (f" ({info['trial_loop_note']})" if info.get("trial_loop_note") else "")
    channels = ident.get("channels")
    first = (f"first Markov parameter {ident['first_markov']:.4g}" if not channels else
             "first Markov block G_" + str(d) + " = " + _matrix(channels["first_markov_block"]))
    lines = [f"plant: {info['model_name']} (FMI {info['fmi_version']}, restart by {info['restart_method']}, "
             f"trial loop {loop}); wall time {result.manifest['wall_time_s']:.2f} s",
             f"assumptions (identified from {ident['trials']} FMU trials): relative degree {d} ({degree}), "
             f"{first}, repeatable trials: {repeat}, "
             f"superposition error {ident['superposition_rel_error']:.2g} ({linear})",
             f"lifted model: {ident['structure']} H of {format_bytes(ident['H_bytes'])} ({ident['structure_reason']}); "
             f"prediction error {ident['prediction_rel_error']:.2g}"]
    if channels:
        lines.append(f"channels: inputs {', '.join(channels['inputs'])} -> outputs {', '.join(channels['outputs'])}; "
                     "relative degree per pair (output x input) " + _matrix(channels["relative_degrees"])
                     + ("" if channels["time_invariant"] else "; NOT time invariant on every pair"))
    lines += identification_lines(info, ident)
    lines += constraint_lines(result.manifest)
    safety = result.manifest["gains"].get("safety")
    if channels and safety is not None:
        lines.append(f"gain matrix: rho(I - G_d Gamma) = {safety['rho']:.4g}: "
                     + ("safe" if safety["safe"] else "UNSAFE"))
    elif safety is not None:
        verdict = "safe" if safety["safe"] else "UNSAFE" + (
            ", run because allow_unsafe_gains = true" if result.manifest["gains"]["gamma_source"] != "explicit"
            else ", run as given")
        lo_hi = safety["interval"]
        interval = "none" if lo_hi is None else f"{lo_hi[0]:.4g} .. {lo_hi[1]:.4g}"
        lines.append(f"gain: rho(I - gamma H) = {safety['rho']:.4g} (safe gamma interval {interval})"
                     + ("" if safety["cos2"] is None else f", two-gain design cos^2 = {safety['cos2']:.6g}")
                     + f": {verdict}")
    lines += law_lines(result.manifest)
    return "\n".join(lines)


def law_lines(manifest: dict) -> list[str]:
    """What ``smcilc run`` prints about a designed law: why ``auto`` chose it, its filters, monotonicity, floor."""
    law, gains = manifest.get("law") or {}, manifest.get("gains") or {}
    out = []
    if law.get("auto"):
        out.append(f"law: auto chose {law['law']}: {law['auto']['reason']}")
    d = gains.get("law_design") or {}

    def g(x) -> str:  # a number of the record (None: not computed, or non-finite in a written manifest)
        return "-" if x is None or x != x else f"{x:.6g}"

    if law.get("law") == "qfilter" and d:
        out.append(f"Q-filtered ILC: L = {d['shape']} (gain {d['gain']:.6g}), Q = zero-phase Butterworth order "
                   f"{d['q_order']} (x2), cutoff {d['q_cutoff']:.3g} of Nyquist, {len(d['Q']['taps'])} taps; "
                   f"max |Q(1 - LG)| = {g(d['symbol_sup'])} on {d['symbol']}; {d['monotone_check']} = "
                   f"{g(d['trial_map_norm'])}; converged error floor {g(d['floor_relative'])} of the initial RMS")
    elif law.get("law") == "model_inverse" and d:
        out.append(f"model-inverse ILC: beta = {d['learning_rate']:.6g}, {d['rule']}, Q {len(d['Q']['taps'])} taps "
                   f"(cutoff {d['q_cutoff']:.3g}); {d['monotone_check']}; floor {g(d['floor_relative'])} of the "
                   "initial RMS")
    elif law.get("law") == "norm_optimal" and d:
        out.append(f"norm-optimal ILC: q = {d['q_weight']:.6g}, r = {d['r_weight']:.6g}, s = {d['s_weight']:.6g} "
                   f"({d['rule']}); monotone by construction")
    return out


def _after_nonblank(text: str, count: int) -> int:
    """The index in ``text`` of its first non-blank character after ``count`` non-blank ones (wrapping keeps them)."""
    seen = 0
    for i, char in enumerate(text):
        if not char.isspace():
            if seen == count:
                return i
            seen += 1
    return len(text)


def verify_summary(certificate, name: str, out, growth: str, width: int | None = None, colour: bool = False) -> str:
    """What ``smcilc verify`` prints: the verdict and the answers first, the checks compactly, the files.

    Parameters
    ----------
    certificate : smcilc.optim.Certificate
        The certificate (read by its attributes; cosim does not import optim).
    name : str
        The scenario's name.
    out : path-like
        The folder the certificate, its arrays and the report were written to.
    growth : str
        The transient growth in words.
    width : int, optional
        The most characters a line may have (see :func:`format_table`).
    colour : bool
        Colour verdict, answers and statuses (a TTY only: :func:`use_colour`).

    Returns
    -------
    str
        Every check's name, equation and status; the detail of the checks that failed or were not decided
        (the full text of every check is in ``report.html`` and ``certificate.json``).
    """
    law = certificate.law
    gamma, comp = certificate.inputs["gamma"], certificate.inputs["l"]
    gains = ("" if gamma is None else f": gamma = {gamma:.6g}") + ("" if comp is None else f", l = {comp:.6g}")
    verdict = "PASS" if certificate.passed else "FAIL"
    head = f"{name} ({law['name']}){gains}; required {', '.join(certificate.required)}:"
    first = wrap(f"{head} {verdict}" + ("" if certificate.passed else " (" + "; ".join(certificate.failures()) + ")"),
                 width)
    at = _after_nonblank(first, len("".join(head.split())))
    # painted after wrapping: colour codes take no columns
    lines = [first[:at] + paint(verdict, COLOURS[verdict], colour) + first[at + len(verdict):], ""]
    answers = [[n, a["answer"], "required" if n in certificate.required else "", a["detail"]]
               for n, a in certificate.answers.items() if n != "transient_growth"]
    lines.append(format_table(["answer", "", "", "decided by"], answers, width,
                              lambda r, c, text: COLOURS.get(text) if c == 1 else None, colour))
    lines.append(wrap(f"transient growth: {growth}", width))
    lines.append(wrap(f"law: {law['update']}", width))
    lines.append(wrap(f"scope: {law['scope']}", width))
    floor = law.get("error_floor") or {}
    if floor.get("rms"):
        lines.append(wrap(f"converged error floor: RMS {floor['rms']:.4g} ({floor['over_initial']:.3g} x the "
                          f"initial; {floor['how']})", width))
    checks = certificate.checks
    counts = {s: sum(c.status == s for c in checks) for s in ("pass", "fail", "not_applicable")}
    lines += ["", f"{len(checks)} checks: {counts['pass']} pass, {counts['fail']} fail, "
                  f"{counts['not_applicable']} not applicable"]
    rows = [[c.name, c.equation, c.status + ("" if c.decided else " (undecided)")] for c in checks]
    lines.append(format_table(["check", "eq.", "status"], rows, width,
                              lambda r, c, text: COLOURS.get(text.split()[0]) if c == 2 else None, colour))
    notes = [c for c in checks if c.status == "fail" or not c.decided]
    if notes:
        lines += ["", "why (full text of every check: report.html, certificate.json):"]
        lines += [wrap(f"- {c.name}: {c.detail}", width) for c in notes]
    lines += ["", wrap(f"certificate: {out}/certificate.json (arrays: arrays.npz)", width),
              wrap(f"report:      {out}/report.html", width)]
    return "\n".join(lines)
