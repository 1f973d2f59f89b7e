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
        kind, given = r.manifest["law"].get("law", r.scenario.law.kind), r.scenario.law.kind
        rows.append([r.scenario.name, kind if kind == given else f"{given}: {kind}", _fmt(s["initial_rms"]),
                     _fmt(s["final_rms"]),
                     _fmt(s["trials_to_10pct"]), _fmt(s["trials_to_1pct"]), _fmt(g["gamma"]), _fmt(g["l"]),
                     "-" if s["diverged_at"] is None else f"trial {s['diverged_at']}"])
    return format_table(["scenario", "law", "initial RMS", "final RMS", "to 10 %", "to 1 %", "gamma", "l",
                         "diverged"], rows)


def identification_lines(info: dict, ident: dict) -> list[str]:
    """The run summary's lines on how the plant was identified: amplitude, noise floor, rollback, self-checks."""
    lines = []
    if "amplitude_source" in ident:  # identifications before issue 19 recorded neither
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
    lines = [f"plant: {info['model_name']} (FMI {info['fmi_version']}, restart by {info['restart_method']}, "
             f"trial loop {loop}); wall time {result.manifest['wall_time_s']:.2f} s",
             f"assumptions (identified from {ident['trials']} FMU trials): relative degree {d} ({degree}), "
             f"first Markov parameter {ident['first_markov']:.4g}, repeatable trials: {repeat}, "
             f"superposition error {ident['superposition_rel_error']:.2g} ({linear})",
             f"lifted model: {ident['structure']} H of {format_bytes(ident['H_bytes'])} ({ident['structure_reason']}); "
             f"prediction error {ident['prediction_rel_error']:.2g}"]
    lines += identification_lines(info, ident)
    safety = result.manifest["gains"].get("safety")
    if safety is not None:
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
