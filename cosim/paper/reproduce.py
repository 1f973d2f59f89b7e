"""Reproduce the paper's two examples on the bundled FMUs.

Runs, on the gantry robot (Example 1) and the injection-moulding process
(Example 2), nominal and under the paper's non-repetitive disturbances, the
proposed SMC-ILC against the Armstrong-type reconstruction and P-type ILC,
with and without the disturbance observer; Example 2's disturbed campaigns run
under both readings of its upsilon (redrawn every trial, fixed per campaign).
The campaigns are :data:`smcilc.cosim.paper.campaigns.PAPER_CAMPAIGNS` (the bundled
``paper`` suite is written from the same table), each with the exponent alpha
this module derives.  Every campaign is written as a normal result folder (``DIR/campaigns/NAME``);
:func:`write_summary` writes ``summary.md`` with the paper's printed gains beside
ours, the table of readings (:mod:`smcilc.cosim.paper.readings`) that reproduce each
printed gain with alpha as an interval, and each qualitative claim of the paper
judged reproduced, not reproduced or a tie (comparisons need a relative margin of
:data:`FASTER_MARGIN`) with its numbers.  Figures are drawn from the result
folders by :mod:`smcilc.reports.paper_figures`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcilc.cosim.campaign import CampaignResult, run_campaign, write_results
from smcilc.cosim.fmi.worker import WorkerPlant
from smcilc.cosim.ilc.gains import alpha_for_gamma, paper_closed_form, smc_direction
from smcilc.cosim.ilc.identify import identify
from smcilc.cosim.io import write_text_atomic
from smcilc.cosim.paper.campaigns import (
    EXAMPLES,
    FIG10_X0,
    PAPER_CAMPAIGNS,
    PAPER_GAINS,
    UPSILON_SUFFIX,
    PaperCampaign,
)
from smcilc.cosim.paper.readings import HORIZONS, ReadingRow, format_intervals, scan_example, trial_zero
from smcilc.cosim.scenario import Scenario, bundled_scenarios, load_scenario

FASTER_MARGIN = 0.01
"""A comparison ("faster", "tracks better", "lowers the RMS") is decided only when the two RMS values differ by
more than this fraction of the larger; closer values are reported as a tie, not as reproduced."""
UPSILON_READINGS = {"paper_example2": "upsilon redrawn every trial",
                    "paper_example2_fixed_upsilon": "upsilon fixed per campaign"}


@dataclass
class Reproduction:
    """All campaigns of a reproduction and what was derived from them."""

    out: Path
    campaigns: dict[str, CampaignResult] = field(default_factory=dict)
    gains: list[dict] = field(default_factory=list)
    claims: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    readings: list[ReadingRow] = field(default_factory=list)


def _with_law(scenario: Scenario, name: str, **law_changes) -> Scenario:
    return scenario.replace(name=name, law=dataclasses.replace(scenario.law, **law_changes))


def _mean(values: np.ndarray, lo: int, hi: int) -> float:
    part = values[lo:hi]
    return float(np.mean(part)) if part.size else math.nan


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def _scaled(scenario: Scenario, trials_scale: float) -> Scenario:
    return scenario.replace(trials=max(2, int(round(scenario.trials * trials_scale))))


def paper_scenario(campaign: PaperCampaign, trials_scale: float = 1.0) -> Scenario:
    """The scenario of a paper campaign: its bundled scenario with its keys replaced (as the ``paper`` suite's
    case), named after the campaign, before the reproduction sets alpha; ``trials_scale`` shortens it."""
    s = load_scenario(bundled_scenarios()[campaign.scenario], campaign.overrides,
                      origin=f"paper campaign {campaign.name!r}")
    return _scaled(s.replace(name=campaign.name), trials_scale)


def run_reproduction(out: str | Path, progress: bool = False, trials_scale: float = 1.0,
                     readings: tuple[str, ...] = ("gantry", "injection")) -> Reproduction:
    """Run every campaign of the reproduction and write them under ``out/campaigns``.

    ``trials_scale`` shortens every campaign (used by fast tests); 1.0 is the paper's length.
    ``readings`` lists the examples whose printed gains are scanned over every reading.
    """
    rep = Reproduction(out=Path(out))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(PAPER_CAMPAIGNS), unit="campaign", file=sys.stderr, leave=False)

    files = bundled_scenarios()
    for example in EXAMPLES:
        base = {case: _scaled(load_scenario(files[f"{example}_{case}_smc"]), trials_scale)
                for case in ("nominal", "disturbed")}
        campaigns = [c for c in PAPER_CAMPAIGNS if c.example == example]
        with WorkerPlant(base["nominal"]) as plant:
            ident = identify(plant, base["nominal"].horizon, base["nominal"].plant.identification_amplitude)
            H = ident.H
            # trial-0 data: u = 0, so e0 = y_d - y(0, tau_0); taken from a short campaign on the FMU
            probe = {case: run_campaign(s.replace(trials=1), plant=plant, identification=ident)
                     for case, s in base.items()}
            if example in readings:
                n0, dist0 = base["nominal"].horizon, base["disturbed"].disturbance
                data = {n: trial_zero(plant, ident if n == n0 else identify(
                    plant, n, base["nominal"].plant.identification_amplitude), n, dist0.kind, dist0.seed)
                    for n in HORIZONS[example]}
                rep.readings += scan_example(example, data)
            alpha = base["nominal"].law.alpha
            alpha_note = f"alpha = {alpha} (bundled default; the paper does not state alpha)"
            for case in ("nominal", "disturbed"):
                key = f"{example}_{case}"
                paper = PAPER_GAINS[key]
                e0 = probe[case].signals["e"][0]
                th0 = None if case == "nominal" else 0.2 * e0  # K = 0.2 I, z0 = 0: theta_hat_0 = K e0
                roots = alpha_for_gamma(H, e0, paper["gamma"], smc_direction, th0)
                rep.gains.append({"case": key, "paper_gamma": paper["gamma"], "paper_l": paper["l"],
                                  "e0": e0, "theta_hat0": th0, "alpha_reproducing_gamma_smc": roots})
            nominal_roots = rep.gains[-2]["alpha_reproducing_gamma_smc"]
            if example == "injection" and nominal_roots:
                alpha = float(nominal_roots[0])
                alpha_note = (f"alpha = {alpha:.4f}, **chosen to match** the paper's printed gamma_opt = "
                              f"{PAPER_GAINS['injection_nominal']['gamma']} (nominal case); the paper does not "
                              "state alpha")
            rep.notes.append(f"{example}: {alpha_note}.")
            for row in rep.gains[-2:]:  # our gains: the ones the proposed law's campaign designed, at this alpha
                if row["theta_hat0"] is not None:
                    row["paper_formula_l"] = paper_closed_form(H, row["e0"], smc_direction(alpha), row["theta_hat0"])[1]
                row["alpha"] = alpha
                del row["e0"], row["theta_hat0"]

            runs = {c.name: _with_law(paper_scenario(c, trials_scale), c.name, alpha=alpha) for c in campaigns}
            for c in campaigns:
                if c.own_plant:
                    continue  # other start values (Fig. 10's x0): run below, each on an instance of its own
                if bar is not None:
                    bar.set_description(c.name)
                result = run_campaign(runs[c.name], plant=plant, identification=ident)
                if bar is not None:
                    bar.update()
                rep.campaigns[c.name] = result
                write_results(result, rep.out / "campaigns" / c.name)
        for c in campaigns:
            if not c.own_plant:
                continue
            result = run_campaign(runs[c.name])
            if bar is not None:
                bar.update()
            rep.campaigns[c.name] = result
            write_results(result, rep.out / "campaigns" / c.name)
    if bar is not None:
        bar.close()
    for row in rep.gains:
        gains = rep.campaigns[row["case"] + "_smc"].manifest["gains"]
        row["our_gamma"] = gains["gamma"]
        row["our_l"] = gains["l"] if row["paper_l"] is not None else None
    rep.claims = evaluate_claims(rep.campaigns)
    return rep


def _rms(rep_campaigns: dict[str, CampaignResult], name: str) -> np.ndarray:
    return rep_campaigns[name].metrics["rms"]


def _at(values: np.ndarray, k: int) -> float:
    return float(values[k]) if k < values.size else math.nan


def compare_lower(a: float, b: float, margin: float = FASTER_MARGIN) -> str:
    """``"yes"`` if ``a`` is below ``b`` by more than ``margin`` of the larger, ``"no"`` if above, else ``"tie"``.

    Non-finite values (a diverged campaign) compare as larger than any finite one.
    """
    fa, fb = math.isfinite(a), math.isfinite(b)
    if not (fa and fb):
        return "tie" if fa == fb else ("yes" if fa else "no")
    scale = max(abs(a), abs(b))
    if a < b - margin * scale:
        return "yes"
    if b < a - margin * scale:
        return "no"
    return "tie"


def _verdict(results: list[str]) -> str:
    if all(r == "yes" for r in results):
        return "reproduced"
    if "no" in results:
        return "not reproduced"
    return f"tie (within {FASTER_MARGIN:.0%})"


def evaluate_claims(c: dict[str, CampaignResult]) -> list[dict]:
    """Each qualitative claim of the paper, with the numbers that decide it.

    Every claim has a ``verdict``: ``reproduced``, ``not reproduced`` or, for a comparison whose two sides differ
    by less than :data:`FASTER_MARGIN`, a tie; ``reproduced`` (bool) is ``verdict == "reproduced"``.
    """
    claims = []

    def claim(figure: str, text: str, verdict: str | bool, numbers: str) -> None:
        if not isinstance(verdict, str):
            verdict = "reproduced" if bool(verdict) else "not reproduced"
        claims.append({"figure": figure, "claim": text, "verdict": verdict, "reproduced": verdict == "reproduced",
                       "numbers": numbers})

    margin = f" (margin {FASTER_MARGIN:.0%})"
    smc, arm, p = (_rms(c, f"gantry_nominal_{law}") for law in ("smc", "armstrong", "p"))
    k = min(10, smc.size - 1)
    for other, name in ((p, "P-ILC (same gamma)"), (arm, "the Armstrong-type law")):
        claim("Fig. 1", f"Gantry, nominal: the proposed method converges faster than {name} in the initial phase "
              "(RMS after 10 trials)" + margin, _verdict([compare_lower(smc[k], other[k])]),
              f"RMS(e_{k}): proposed {_fmt6(smc[k])}, {name} {_fmt6(other[k])}")
    finals = [smc[-1] / smc[0], arm[-1] / arm[0], p[-1] / p[0]]
    claim("Fig. 1", "Gantry, nominal: all three laws drive the error towards zero (final RMS below 1 % of "
          "initial)", all(f < 0.01 for f in finals),
          "final/initial RMS: " + ", ".join(f"{n} {_fmt(f)}"
                                            for n, f in zip(("proposed", "Armstrong", "P"), finals, strict=True)))
    d_smc, d_arm, d_p, d_noobs = (_rms(c, f"gantry_disturbed_{law}")
                                 for law in ("smc", "armstrong", "p", "smc_no_observer"))
    means = [_mean_or_inf(c, f"gantry_disturbed_{law}", x)
             for law, x in zip(("smc", "armstrong", "p", "smc_no_observer"), (d_smc, d_arm, d_p, d_noobs),
                               strict=True)]
    claim("Fig. 4", "Gantry, disturbed: the proposed law with observer tracks better than the Armstrong-type law "
          "and P-ILC (mean RMS over trials 50-500)" + margin,
          _verdict([compare_lower(means[0], means[1]), compare_lower(means[0], means[2])]),
          f"mean RMS 50-500: proposed+DOB {_fmt(means[0])}, Armstrong-type {_fmt(means[1])}, P-type {_fmt(means[2])}"
          + _diverged_note(c, ("gantry_disturbed_smc",)))
    claim("Fig. 6", "Gantry, disturbed: the observer lowers the RMS (mean over trials 50-500, with vs without DOB)"
          + margin, _verdict([compare_lower(means[0], means[3])]),
          f"mean RMS 50-500: with DOB {_fmt(means[0])}, without DOB {_fmt(means[3])}"
          + _diverged_note(c, ("gantry_disturbed_smc",)))
    m_pg = _mean_or_inf(c, "gantry_disturbed_smc_paper_gains", _rms(c, "gantry_disturbed_smc_paper_gains"))
    m_pgf = _mean_or_inf(c, "gantry_disturbed_smc_paper_gains_l_sign_flipped",
                         _rms(c, "gantry_disturbed_smc_paper_gains_l_sign_flipped"))
    claim("Fig. 6", "Gantry, disturbed, with the paper's printed gains (gamma = 198.87): the observer lowers the RMS "
          "compared with no observer" + margin, _verdict([compare_lower(min(m_pg, m_pgf), means[3])]),
          f"mean RMS 50-500: l = -1435.87 as printed {_fmt(m_pg)}, l = +1435.87 {_fmt(m_pgf)}, without DOB "
          f"{_fmt(means[3])}" + _diverged_note(c, ("gantry_disturbed_smc_paper_gains",
                                                    "gantry_disturbed_smc_paper_gains_l_sign_flipped")))
    # theta_hat_k does not depend on the control input (Lemma 1's recursion), so any observer campaign
    # that ran long enough shows the observer; the designed-gain one may have diverged
    obs = c["gantry_disturbed_smc_paper_gains"].metrics["observer_rms_error"]
    k = min(100, obs.size - 1)
    claim("Fig. 3", "Gantry, disturbed: the observer's estimation error decreases over the first 100 trials",
          obs[k] < obs[0], f"observer RMS error: trial 0 {_fmt(float(obs[0]))}, trial {k} {_fmt(float(obs[k]))}")
    cases = [("nominal", "")] + [(f"disturbed, {UPSILON_READINGS[kind]}", UPSILON_SUFFIX[kind])
                                 for kind in UPSILON_READINGS]
    for label, suffix in cases:
        case = "nominal" if label == "nominal" else "disturbed"
        r = c[f"injection_{case}_smc{suffix}"]
        t10 = r.summary["trials_to_10pct"]
        claim("Fig. 7", f"Injection moulding, {label}: the proposed method converges rapidly (RMS below 10 % of "
              "initial)", t10 is not None, f"trials to 10 %: {t10}; RMS {_fmt(r.summary['initial_rms'])} -> "
              f"{_fmt(r.summary['final_rms'])}" + _diverged_note(c, (f"injection_{case}_smc{suffix}",)))
        run_smc = _monotone_run(r.metrics["rms"])
        run_p = _monotone_run(c[f"injection_{case}_p{suffix}"].metrics["rms"])
        claim("Fig. 7", f"Injection moulding, {label}: the proposed law decreases the error monotonically in its "
              "initial reaching phase, where P-ILC (same gamma) only converges asymptotically",
              run_smc >= 2 and run_smc > run_p,
              f"initial trials of monotone RMS decrease: proposed {run_smc}, P-type {run_p}")
        if case == "disturbed":  # with the printed gains (0.0188, -0.0027), l as printed and sign-flipped
            names = [f"injection_disturbed_smc_paper_gains{flip}{suffix}" for flip in ("", "_l_sign_flipped")]
            t10s = [c[n].summary["trials_to_10pct"] for n in names]
            claim("Fig. 7", f"Injection moulding, {label}, the paper's printed gains: the proposed method converges "
                  "rapidly (RMS below 10 % of initial)", any(t is not None for t in t10s),
                  "; ".join(f"l = {sign}0.0027: trials to 10 % {t}, RMS {_fmt(c[n].summary['initial_rms'])} -> "
                            f"{_fmt(c[n].summary['final_rms'])}"
                            for sign, t, n in zip(("-", "+"), t10s, names, strict=True)))
    runs = [c[f"injection_nominal_smc_x0_{v:+.0f}"] for v in FIG10_X0]
    initial = np.array([r.summary["initial_rms"] for r in runs])
    final = np.array([r.summary["final_rms"] for r in runs])
    order = np.argsort(initial)
    numbers = "; ".join(f"x0={v:+.0f}: RMS {_fmt(float(i))} -> {_fmt(float(f))}"
                        for v, i, f in zip(FIG10_X0, initial, final, strict=True))
    claim("Fig. 10", "Injection moulding: x0 = 60 gives the smallest final error and x0 = -60 the largest",
          int(np.argmin(final)) == FIG10_X0.index(60.0) and int(np.argmax(final)) == FIG10_X0.index(-60.0), numbers)
    claim("Fig. 10", "Injection moulding: a higher initial RMS gives a better final accuracy (x0 = 60 has the "
          "largest initial error)", bool(np.all(np.diff(final[order]) < 0)), numbers)
    return claims


def _mean_or_inf(c: dict[str, CampaignResult], name: str, rms: np.ndarray) -> float:
    """Mean RMS over trials 50-500; a diverged campaign counts as infinitely bad."""
    return math.inf if c[name].summary.get("diverged_at") is not None else _mean(rms, 50, 500)


def _fmt6(x: float) -> str:
    return f"{x:.6f}" if math.isfinite(x) else _fmt(x)


def _monotone_run(rms: np.ndarray) -> int:
    """Number of initial trials over which the RMS strictly decreases."""
    steps = np.diff(rms) < 0
    return int(np.argmin(steps)) if not steps.all() else int(steps.size)


def _diverged_note(c: dict[str, CampaignResult], names: tuple[str, ...]) -> str:
    notes = [f"{n} diverged at trial {c[n].summary['diverged_at']}" for n in names
             if c[n].summary.get("diverged_at") is not None]
    return (" (" + "; ".join(notes) + ")") if notes else ""


def _readings_section(rows: list[ReadingRow]) -> list[str]:
    if not rows:
        return []
    lines = ["## Readings of the printed gains", "",
             "Every reading the paper admits (cosim/paper/readings.py): the trial length N, the time axis of y_d, "
             "the reaching function, and for the disturbed gains the observer's z0 and the e0_hat of (32); alpha is "
             "scanned over (0, 1) and the intervals where the designed value rounds to the printed one (within half a "
             "unit of its last digit) are listed. A single number is an interval narrower than 5e-5. Disturbed gains "
             "use the seed's draw of trial 0. Readings are labelled, not tuned: a match with one free parameter "
             "(alpha) for one printed number is weak evidence.", ""]
    for case in dict.fromkeys(r.case for r in rows):
        mine = [r for r in rows if r.case == case]
        printed = PAPER_GAINS[case]
        if printed["l"] is None:
            hits = [r for r in mine if r.gamma_alpha]
            lines += [f"### {case}: gamma = {printed['gamma']}", "",
                      f"{len(hits)} of {len(mine)} readings reproduce it.", "",
                      "| N | y_d axis | reaching | gamma* over alpha | alpha reproducing the printed gamma |",
                      "|---|---|---|---|---|"]
            for r in mine:
                lines.append(f"| {r.N} | {r.axis} | {_cell(r.reaching)} | {_span(r.gamma_range)} | "
                             f"{'**' + format_intervals(r.gamma_alpha) + '**' if r.gamma_alpha else 'none'} |")
        else:
            both = [r for r in mine if r.reproduces]
            partial = [r for r in mine if r.gamma_alpha or r.l_law_alpha or r.l_printed_alpha]
            shown = [r for r in mine if r.is_default or r in partial]
            lines += [f"### {case}: gamma = {printed['gamma']}, l = {printed['l']}", "",
                      f"{len(both)} of {len(mine)} readings reproduce both at one alpha; {len(partial)} reproduce "
                      "gamma or l alone (listed, with the default reading first).", "",
                      "| N | y_d axis | reaching | z0 | e0_hat | gamma* over alpha | l* (law) over alpha | "
                      "alpha: gamma | alpha: l, law's sign | alpha: l, (32) as printed | alpha: both |",
                      "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in sorted(shown, key=lambda r: not r.is_default):
                together = _union(r.both_law_alpha, r.both_printed_alpha)
                lines.append(f"| {r.N} | {r.axis} | {_cell(r.reaching)} | {r.z0} | {r.e0_hat} | "
                             f"{_span(r.gamma_range)} | {_span(r.l_range)} | "
                             f"{format_intervals(r.gamma_alpha)} | {format_intervals(r.l_law_alpha)} | "
                             f"{format_intervals(r.l_printed_alpha)} | {format_intervals(together)} |")
        lines.append("")
    return lines


def _cell(text: str) -> str:
    """Markdown table cell text (``|`` escaped)."""
    return text.replace("|", "\\|")


def _span(r: list[float]) -> str:
    return f"{_fmt(r[0])} … {_fmt(r[1])}" if r else "—"


def _union(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    return sorted(a + b)


def write_summary(rep: Reproduction, figures: list[str]) -> Path:
    """Write ``summary.md`` (atomically) and return its path."""
    lines = ["# Reproduction of the SMC-ILC paper on the bundled FMUs", "",
             "Every number below was computed by this run: plants co-simulated as FMUs through fmpy, H identified "
             "from impulse trials of the FMU, gains designed from trial 0 by Theorem 3 (law-consistent sign of l).",
             "", "## Choices the paper leaves open", ""]
    lines += [f"- {n}" for n in rep.notes]
    lines += ["- Disturbance draws: seed 1. Example 2's upsilon_1, upsilon_2 \"vary arbitrarily\": the disturbed "
              "injection campaigns run under both readings, redrawn every trial (the bundled scenarios) and drawn "
              "once per campaign (`paper_example2_fixed_upsilon`, campaigns `*_upsilon_fixed`); claims are judged "
              "under each.",
              "- Observer: K = 0.2 I, z0 = 0, so theta_hat_0 = K e0.",
              "- Switching: Remark 7's dV rule (reaching while dV(k) < 0, then sliding, latched).",
              "- The Armstrong-type law is a **reconstruction** (du = gamma Sig^alpha(e)); the text of the paper's "
              "reference [3] could not be obtained.",
              f"- Comparisons (\"faster\", \"tracks better\", \"lowers the RMS\") need a relative margin of "
              f"{FASTER_MARGIN:.0%}; closer values are a tie, not a reproduction.",
              "- A campaign whose RMS exceeds 1e6 x its initial RMS is stopped and reported as diverged.", "",
              "## Gains: paper vs ours", "",
              "| case | paper gamma | our gamma* | paper l | our l* (law-consistent) | (32) as printed, l | "
              "alpha used |",
              "|---|---|---|---|---|---|---|"]
    for g in rep.gains:
        lines.append(f"| {g['case']} | {_fmt(g['paper_gamma'])} | {_fmt(g['our_gamma'])} | {_fmt(g['paper_l'])} | "
                     f"{_fmt(g['our_l'])} | {_fmt(g.get('paper_formula_l'))} | {_fmt(g['alpha'])} |")
    lines += ["", "Our gains are those the proposed law's campaign designed from its trial 0 at the alpha used.",
              "Formula (32) as printed minimises gamma a + l b + c, while the law's prediction (34) has "
              "-l H theta_hat_0: its l* has the opposite sign of the law-consistent minimiser (gamma* agrees).", ""]
    lines += _readings_section(rep.readings)
    lines += ["## The paper's claims", "", "| figure | claim | verdict | numbers |", "|---|---|---|---|"]
    for cl in rep.claims:
        verdict = cl["verdict"] if cl["verdict"] == "reproduced" else f"**{cl['verdict']}**"
        lines.append(f"| {cl['figure']} | {cl['claim']} | {verdict} | {cl['numbers']} |")
    lines += ["", "## Campaigns", "", "| campaign | gamma | l | initial RMS | final RMS | trials to 10 % | "
              "trials to 1 % | diverged at |", "|---|---|---|---|---|---|---|---|"]
    for name, r in rep.campaigns.items():
        s, g = r.summary, r.manifest["gains"]
        lines.append(f"| {name} | {_fmt(g['gamma'])} | {_fmt(g['l'])} | {_fmt(s['initial_rms'])} | "
                     f"{_fmt(s['final_rms'])} | {_fmt(s['trials_to_10pct'])} | {_fmt(s['trials_to_1pct'])} | "
                     f"{_fmt(s['diverged_at'])} |")
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return write_text_atomic(rep.out / "summary.md", "\n".join(lines) + "\n")
