"""Comparisons of a case with its baseline, and the expectations a case states.

Every comparison returns a :class:`Comparison` (name, passed, one-line detail with the numbers, and the
direction of the change where one exists, so that improvements can be told from regressions):

``rms tube``
    The RMS curve over trials inside a tube around the baseline in log space:
    ``|ln max(r_k, f) - ln max(b_k, f)| <= ln(1 + rms_rtol)`` with the floor
    ``f = max(rms_atol, rms_floor * b_0)``.  Round-off far below the floor never fails; a convergence
    shifted by a trial does.  Curves of different lengths (one campaign diverged) fail.  A plant with several
    outputs has one more tube per output, ``rms tube <output>``, each around its own baseline curve.
``learned input``
    ``max_t |u_K(t) - u_K^b(t)| <= u_rtol * (max u_K^b - min u_K^b)``, the input of the last trial; with several
    inputs, each input within ``u_rtol`` of its own range.
``plant response``
    The plant fingerprint (:mod:`smcilc.cosim.regress.fingerprint`: identified Markov parameters, or a dense
    H's column norms) within ``plant_rtol`` of its largest value; fails for a changed plant even where learning
    compensates the change.
``gains``
    ``gamma`` and ``l`` within ``gains_rtol`` (relative to the larger magnitude; a gain matrix: the largest
    element difference relative to the larger largest element); None only equals None.
``trials to 10 %`` / ``trials to 1 %``
    Within ``trials_tol`` trials; "never reached" only equals "never reached".
``certificate``
    The same checks with the same status each (``pass``, ``fail``, or a status the certificate names).
``scenario``
    The campaign's identity (:func:`smcilc.cosim.identity.campaign_identity`, stored as the record's
    ``scenario.resolved``) key by key; a different one makes the baseline stale (not compared).

A comparison with a tolerance also reports its ``share``: the deviation over the deviation allowed (1 is the
edge of the tolerance), which the HTML history draws as the drift.

Expectations hold without a baseline: ``converge_to`` (RMS at or below that fraction of the initial RMS
within the scenario's trials), ``certificate`` (``pass``, ``fail`` or ``any``) and ``max_final_rms``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from smcilc.cosim.regress.baseline import CaseData
from smcilc.cosim.regress.fingerprint import plant_deviation

CERTIFICATE_EXPECTATIONS = ("pass", "fail", "any")
VERDICTS = ("pass", "fail", "error", "new", "stale", "missing")


@dataclass(frozen=True)
class Tolerances:
    """How far a case may move from its baseline (suite defaults, overridable per case).

    Attributes
    ----------
    rms_rtol : float
        Relative tube half-width of the RMS curve, applied in log space (0.02: a factor 1.02).
    rms_floor : float
        Floor of the RMS tube relative to the baseline's initial RMS; values below it compare as equal.
    rms_atol : float
        Absolute floor of the RMS tube, in the output's unit (the larger floor applies).
    u_rtol : float
        Tolerance of the learned input relative to the range of the baseline's input.
    gains_rtol : float
        Relative tolerance of gamma and l.
    trials_tol : int
        Allowed difference of the trials to 10 % and 1 % of the initial RMS.
    plant_rtol : float
        Plant fingerprint: allowed deviation of the identified Markov parameters (dense H: column norms)
        relative to their largest magnitude (raised to the identification's noise threshold where larger).
    """

    rms_rtol: float = 0.02
    rms_floor: float = 1e-9
    rms_atol: float = 0.0
    u_rtol: float = 0.01
    gains_rtol: float = 1e-3
    trials_tol: int = 1
    plant_rtol: float = 1e-6


@dataclass(frozen=True)
class Expectations:
    """What a case must achieve whatever its baseline says.

    Attributes
    ----------
    converge_to : float or None
        The RMS must reach this fraction of the initial RMS within the scenario's trials.
    certificate : str
        ``pass``, ``fail`` or ``any`` (the verification verdict; needs ``verify = true``).
    max_final_rms : float or None
        Upper bound of the RMS of the last trial.
    reason : str or None
        Why the verdict is what ``certificate`` expects (a case expected to fail says why).
    """

    converge_to: float | None = None
    certificate: str = "any"
    max_final_rms: float | None = None
    reason: str | None = None


@dataclass(frozen=True)
class Comparison:
    """One comparison or expectation and its outcome.

    Attributes
    ----------
    name : str
        e.g. ``rms tube``, ``gains``, ``expect converge_to``.
    kind : str
        ``baseline`` or ``expectation``.
    passed : bool
    detail : str
        One line with the numbers (measured, allowed).
    direction : str or None
        ``better`` or ``worse`` when the change has a direction (RMS, trials, check statuses).
    share : float or None
        The deviation over the deviation allowed (comparisons with a tolerance; 1 is the edge).
    """

    name: str
    kind: str
    passed: bool
    detail: str
    direction: str | None = None
    share: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Verdict:
    """The outcome of one case.

    Attributes
    ----------
    verdict : str
        One of :data:`VERDICTS`.
    comparisons : list of Comparison
    improved : bool
        The case differs from its baseline only in its RMS curve and trial counts, each for the better,
        while every other comparison (plant response, learned input, gains, certificate) passed and the
        expectations hold.
    """

    verdict: str
    comparisons: list[Comparison] = field(default_factory=list)
    improved: bool = False

    @property
    def failures(self) -> list[Comparison]:
        return [c for c in self.comparisons if not c.passed]


def _share(deviation: float, allowed: float) -> float:
    """Deviation over the allowed deviation (0 for none, inf when nothing is allowed)."""
    if deviation == 0:
        return 0.0
    return deviation / allowed if allowed > 0 else math.inf


def _g(x: float | None) -> str:
    return "none" if x is None else f"{x:.4g}"


def compare_rms(current: np.ndarray, baseline: np.ndarray, tol: Tolerances, name: str = "rms tube") -> Comparison:
    """The RMS curve in the log-space tube around the baseline's (see the module docstring); ``name`` names the
    comparison (``rms tube <output>`` for one output of several)."""
    cur, base = np.asarray(current, dtype=float), np.asarray(baseline, dtype=float)
    floor = max(tol.rms_atol, tol.rms_floor * abs(float(base[0])) if base.size else 0.0, 1e-300)
    n = min(cur.size, base.size)
    limit = math.log1p(tol.rms_rtol)
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = np.log(np.maximum(cur[:n], floor)) - np.log(np.maximum(base[:n], floor))
    dev = np.where(np.isnan(cur[:n]) & np.isnan(base[:n]), 0.0, dev)
    bad = ~(np.abs(dev) <= limit)  # nan (one side nan) counts as outside
    if cur.size != base.size:
        direction = "worse" if cur.size < base.size else "better"  # a campaign stops early when it diverges
        return Comparison(name, "baseline", False,
                          f"{cur.size} trials run, baseline {base.size} (a campaign stops when it diverges)",
                          direction)
    share = float(np.max(np.abs(np.nan_to_num(dev, nan=np.inf)))) / max(limit, 1e-300) if n else 0.0
    if not bad.any():
        worst = int(np.argmax(np.abs(dev))) if n else 0
        return Comparison(name, "baseline", True,
                          f"inside the tube: worst factor {math.exp(abs(dev[worst])) if n else 1.0:.6g} at trial "
                          f"{worst} (allowed {1 + tol.rms_rtol:g}, floor {floor:.3g})", share=share)
    k = int(np.flatnonzero(bad)[np.argmax(np.abs(np.nan_to_num(dev[bad], nan=np.inf)))])
    outside = dev[bad]
    direction = "better" if np.all(outside < 0) else "worse" if np.all(outside > 0) else None
    return Comparison(name, "baseline", False,
                      f"{int(bad.sum())} of {n} trials outside the tube (first at trial "
                      f"{int(np.flatnonzero(bad)[0])}); "
                      f"worst at trial {k}: RMS {_g(float(cur[k]))} vs baseline {_g(float(base[k]))} "
                      f"(factor {math.exp(abs(dev[k])) if np.isfinite(dev[k]) else math.inf:.4g}, allowed "
                      f"{1 + tol.rms_rtol:g})", direction, share)


def compare_input(current: np.ndarray, baseline: np.ndarray, tol: Tolerances,
                  inputs: tuple[str, ...] = ()) -> Comparison:
    """The learned input (last trial) within ``u_rtol`` of the baseline input's range; with several inputs
    (``(N, m)`` arrays, ``inputs`` their names) each input within ``u_rtol`` of its own range."""
    cur, base = np.asarray(current, dtype=float), np.asarray(baseline, dtype=float)
    if cur.shape != base.shape:
        what = "samples" if base.ndim == 1 else "samples x inputs"
        return Comparison("learned input", "baseline", False,
                          f"{' x '.join(map(str, cur.shape))} {what}, baseline {' x '.join(map(str, base.shape))}")
    cur2, base2 = (cur, base) if cur.ndim == 2 else (cur[:, None], base[:, None])
    spans = np.ptp(base2, axis=0) if base2.size else np.zeros(base2.shape[1])
    scaled = np.abs(cur2 - base2) / np.maximum(spans, 1e-300)  # the difference in each input's range
    t, j = np.unravel_index(int(np.argmax(scaled)), scaled.shape) if scaled.size else (0, 0)
    worst, span = (float(np.abs(cur2 - base2)[t, j]), float(spans[j])) if scaled.size else (0.0, 0.0)
    same_finite = bool(np.all(np.isfinite(cur) == np.isfinite(base)))
    ok = bool(np.all(scaled <= tol.u_rtol)) and same_finite
    top = float(np.max(scaled)) if scaled.size else 0.0
    share = _share(top, tol.u_rtol) if same_finite and math.isfinite(top) else math.inf
    which = f" of {inputs[j] if j < len(inputs) else f'input {j + 1}'}" if cur.ndim == 2 else ""
    return Comparison("learned input", "baseline", ok,
                      f"max |u - u_baseline|{which} = {worst:.4g} at sample {t + 1} ({worst / max(span, 1e-300):.3g} "
                      f"of the baseline's range {span:.4g}; allowed {tol.u_rtol:g})", share=share)


def compare_gains(current: dict, baseline: dict, tol: Tolerances) -> Comparison:
    """gamma and l within ``gains_rtol``."""
    problems, worst = [], 0.0
    for key in ("gamma", "l"):
        c, b = current.get(key), baseline.get(key)
        if c is None or b is None:
            if (c is None) != (b is None):
                problems.append(f"{key} {_g(c)} vs baseline {_g(b)}")
            continue
        ca, ba = np.asarray(c, dtype=float), np.asarray(b, dtype=float)
        if ca.shape != ba.shape:
            problems.append(f"{key} of shape {ca.shape} vs baseline {ba.shape}")
            continue
        scale = max(float(np.max(np.abs(ca), initial=0.0)), float(np.max(np.abs(ba), initial=0.0)))
        rel = 0.0 if scale == 0.0 else float(np.max(np.abs(ca - ba))) / scale
        worst = max(worst, rel)
        if not rel <= tol.gains_rtol:
            text = (f"{c:.6g} vs baseline {b:.6g}" if ca.ndim == 0 else
                    f"matrix, largest element difference {float(np.max(np.abs(ca - ba))):.6g}")
            problems.append(f"{key} {text} (relative {rel:.3g})")
    share = _share(worst, tol.gains_rtol)
    if problems:
        return Comparison("gains", "baseline", False, "; ".join(problems) + f" (allowed {tol.gains_rtol:g})",
                          share=share if share > 1 else math.inf)
    return Comparison("gains", "baseline", True, f"worst relative difference {worst:.3g} (allowed {tol.gains_rtol:g})",
                      share=share)


def compare_trials(current: dict, baseline: dict, tol: Tolerances, key: str, label: str) -> Comparison:
    """Trials to reach a fraction of the initial RMS, within ``trials_tol``."""
    c, b = current.get(key), baseline.get(key)
    name = f"trials to {label}"
    if c is None or b is None:
        if c is None and b is None:
            return Comparison(name, "baseline", True, "never reached, as in the baseline")
        text = f"{'never' if c is None else c} vs baseline {'never' if b is None else b}"
        return Comparison(name, "baseline", False, text, "worse" if c is None else "better")
    ok = abs(c - b) <= tol.trials_tol
    return Comparison(name, "baseline", ok, f"{c} vs baseline {b} (allowed ± {tol.trials_tol})",
                      None if c == b else "better" if c < b else "worse", _share(abs(c - b), tol.trials_tol))


def check_statuses(certificate: dict | None) -> dict[str, str]:
    """Check name -> status of a certificate record (``{}`` without one)."""
    return {} if certificate is None else dict(certificate["checks"])


def compare_certificate(current: dict | None, baseline: dict | None) -> Comparison:
    """Every certificate check with the same status as in the baseline."""
    if (current is None) != (baseline is None):
        where = "baseline" if baseline is None else "this run"
        return Comparison("certificate", "baseline", False, f"no certificate in the {where} (verify setting changed?)")
    cur, base = check_statuses(current), check_statuses(baseline)
    changes = [f"{name}: {base[name]} -> {cur[name]}" for name in base if name in cur and cur[name] != base[name]]
    gone = [name for name in base if name not in cur]
    added = [name for name in cur if name not in base]
    parts = changes + [f"check gone: {n}" for n in gone] + [f"new check: {n}" for n in added]
    if not parts:
        return Comparison("certificate", "baseline", True, f"{len(cur)} checks, statuses as in the baseline")
    changed = [n for n in base if n in cur and cur[n] != base[n]]
    better = not gone and not added and all(base[n] == "fail" and cur[n] == "pass" for n in changed)
    worse = any(base[n] == "pass" and cur.get(n) == "fail" for n in base)
    return Comparison("certificate", "baseline", False, "; ".join(parts),
                      "better" if better else "worse" if worse else None)


def check_expectations(data: CaseData, expect: Expectations) -> list[Comparison]:
    """The case's expectations on its own results."""
    out = []
    summary, rms = data.record["summary"], data.rms
    rms0 = float(rms[0])
    if expect.converge_to is not None:
        target = expect.converge_to * rms0
        hits = np.flatnonzero(rms <= target)
        best = float(np.nanmin(rms)) / rms0 if rms0 > 0 else math.nan
        diverged = summary.get("diverged_at")
        if hits.size and diverged is None:
            out.append(Comparison("expect converge_to", "expectation", True,
                                  f"RMS <= {expect.converge_to:g} x initial at trial {int(hits[0])}"))
        else:
            why = f"diverged at trial {diverged}" if diverged is not None else f"best {best:.4g} x initial"
            out.append(Comparison("expect converge_to", "expectation", False,
                                  f"RMS never reached {expect.converge_to:g} x initial within {rms.size} trials "
                                  f"({why})"))
    if expect.certificate != "any":
        cert = data.record.get("certificate")
        got = None if cert is None else ("pass" if cert["passed"] else "fail")
        failed = [n for n, s in check_statuses(cert).items() if s == "fail"]
        out.append(Comparison("expect certificate", "expectation", got == expect.certificate,
                              f"certificate {got or 'missing'}, expected {expect.certificate}"
                              + (f" (failed: {', '.join(failed)})" if failed else "")
                              + (f"; expected because {expect.reason}" if expect.reason else "")))
    if expect.max_final_rms is not None:
        final = float(rms[-1])
        out.append(Comparison("expect max_final_rms", "expectation", bool(final <= expect.max_final_rms),
                              f"final RMS {final:.4g}, allowed {expect.max_final_rms:.4g}"))
    return out


def _flatten(obj, prefix: str = "") -> dict:
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: obj}


def compare_scenario(current: dict, baseline: dict) -> Comparison:
    """The identity keys of the case (its resolved scenario) against the baseline's, key by key.

    A key that differs, or that the baseline has and the current scenario lacks, makes the baseline
    stale (``passed`` false).  Keys only the current scenario has were added to the scenario format after
    the baseline was made: they are named in the detail but do not make it stale (what they change, the
    comparisons of the results show).
    """
    cur, base = _flatten(current), _flatten(baseline)
    changed = [f"{k}: {base[k]!r} -> {cur[k]!r}" for k in base if k in cur and cur[k] != base[k]]
    changed += [f"{k}: {base[k]!r} -> (gone)" for k in base if k not in cur]
    added = [f"{k} = {cur[k]!r}" for k in cur if k not in base]
    note = f"; keys new since the baseline: {', '.join(added)}" if added else ""
    if changed:
        return Comparison("scenario", "baseline", False, "baseline made from a different scenario: "
                          + "; ".join(changed) + note)
    return Comparison("scenario", "baseline", True, "same resolved scenario" + note)


def compare_plant(current: CaseData, baseline: CaseData, tol: Tolerances) -> Comparison:
    """The plant fingerprints of a case and its baseline (:func:`smcilc.cosim.regress.fingerprint.plant_deviation`)."""
    passed, detail, share = plant_deviation(current.record.get("plant"), current.plant, baseline.record.get("plant"),
                                            baseline.plant, tol.plant_rtol)
    return Comparison("plant response", "baseline", passed, detail, share=share)


#: Comparisons that may fail for the better and still leave a case ``improved``; every other one must pass.
IMPROVABLE = ("rms tube", "trials to 10 %", "trials to 1 %")


def compare_case(current: CaseData, baseline: CaseData, tol: Tolerances) -> list[Comparison]:
    """Every baseline comparison of a case."""
    cs, bs = current.record["summary"], baseline.record["summary"]
    channels = current.record.get("channels") or {}
    outputs = list(channels.get("outputs", []))
    per_output = []
    if current.channel_rms.shape[1:] != baseline.channel_rms.shape[1:]:
        per_output = [Comparison("channels", "baseline", False, f"{current.channel_rms.shape[1]} outputs, baseline "
                                 f"{baseline.channel_rms.shape[1]}")]
    else:
        for i in range(current.channel_rms.shape[1]):
            label = outputs[i] if i < len(outputs) else f"output {i + 1}"
            per_output.append(compare_rms(current.channel_rms[:, i], baseline.channel_rms[:, i], tol,
                                          f"rms tube {label}"))
    return [
        compare_plant(current, baseline, tol),
        compare_rms(current.rms, baseline.rms, tol),
        *per_output,
        compare_input(current.u, baseline.u, tol, tuple(channels.get("inputs", []))),
        compare_gains(current.record["gains"], baseline.record["gains"], tol),
        compare_trials(cs, bs, tol, "trials_to_10pct", "10 %"),
        compare_trials(cs, bs, tol, "trials_to_1pct", "1 %"),
        compare_certificate(current.record.get("certificate"), baseline.record.get("certificate")),
    ]


def judge(current: CaseData, baseline: CaseData | None, tol: Tolerances, expect: Expectations) -> Verdict:
    """The verdict of a case that ran: ``pass``, ``fail``, ``new`` (no baseline) or ``stale``.

    A stale baseline (made from a different resolved scenario, :func:`compare_scenario`) is not compared;
    expectations are checked in every case, and a failed expectation makes the case ``fail``.
    """
    expectations = check_expectations(current, expect)
    expectation_failed = any(not c.passed for c in expectations)
    if baseline is None:
        return Verdict("fail" if expectation_failed else "new", expectations)
    scenario = compare_scenario(current.record["scenario"]["resolved"], baseline.record["scenario"]["resolved"])
    if not scenario.passed:
        return Verdict("fail" if expectation_failed else "stale", [scenario, *expectations])
    comparisons = [scenario, *compare_case(current, baseline, tol), *expectations]
    failed = [c for c in comparisons if not c.passed]
    if not failed:
        return Verdict("pass", comparisons)
    improved = all((c.name in IMPROVABLE or c.name.startswith("rms tube ")) and c.direction == "better"
                   for c in failed)
    return Verdict("fail", comparisons, improved)
