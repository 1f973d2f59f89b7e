"""Plain-text tables and summaries that the CLI prints."""

from __future__ import annotations

from collections.abc import Iterable


def format_table(header: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with left-aligned columns."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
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
        rows.append([r.scenario.name, r.scenario.law.kind, _fmt(s["initial_rms"]), _fmt(s["final_rms"]),
                     _fmt(s["trials_to_10pct"]), _fmt(s["trials_to_1pct"]), _fmt(g["gamma"]), _fmt(g["l"]),
                     "-" if s["diverged_at"] is None else f"trial {s['diverged_at']}"])
    return format_table(["scenario", "law", "initial RMS", "final RMS", "to 10 %", "to 1 %", "gamma", "l",
                         "diverged"], rows)


def run_summary(result) -> str:
    """What ``smcilc run`` prints under the table: the plant, wall time and identified assumptions."""
    from cosim.ilc.lifted import format_bytes  # scipy: not needed by the CLI's other commands

    info, ident = result.manifest["plant"], result.manifest["identification"]
    degree = "relative degree one" if ident["relative_degree_one"] else "ZERO: Assumption 3 fails"
    repeat = "yes" if ident["repeatable"] else "NO (Assumption 1 fails)"
    linear = "linear" if ident["linear"] else "nonlinear"
    loop = info.get("trial_loop", "ctypes") + (f" ({info['trial_loop_note']})" if info.get("trial_loop_note") else "")
    return (f"plant: {info['model_name']} (FMI {info['fmi_version']}, restart by {info['restart_method']}, "
            f"trial loop {loop}); wall time {result.manifest['wall_time_s']:.2f} s\n"
            f"assumptions (identified from {ident['trials']} FMU trials): C Bu = {ident['h0_CBu']:.4g} ({degree}), "
            f"repeatable trials: {repeat}, superposition error {ident['superposition_rel_error']:.2g} ({linear})\n"
            f"lifted model: {ident['structure']} H of {format_bytes(ident['H_bytes'])} ({ident['structure_reason']}); "
            f"prediction error {ident['prediction_rel_error']:.2g}")
