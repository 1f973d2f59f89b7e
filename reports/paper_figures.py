"""Figures equivalent to the paper's Figs. 1-10, drawn from reproduction result folders.

Reads ``DIR/campaigns/NAME`` folders written by ``smcilc reproduce`` and writes
``DIR/fig01_gantry_rms_nominal.png`` ... ``DIR/fig10_injection_initial_values.png``.
"""

from __future__ import annotations

from pathlib import Path

from smcilc.cosim.paper.campaigns import FIG10_X0
from smcilc.reports.campaign_figures import observer_figure, output_figure, rms_figure, save_figure
from smcilc.reports.results import load_campaign


def _last(c, k: int) -> int:
    return min(k, c.n_trials - 1)


def _outputs(campaigns, iterations: list[int], title: str):
    """Output panels; campaigns that stopped (diverged) before the last panel are left out and named."""
    kept = [c for c in campaigns if c.n_trials > max(iterations)]
    dropped = [c.label for c in campaigns if c.n_trials <= max(iterations)]
    if dropped:
        title += " (diverged, not shown: " + "; ".join(dropped) + ")"
    return output_figure(kept or campaigns[:1], iterations if kept else [0], title)


def render_paper_figures(out: str | Path) -> list[str]:
    """Draw every figure; returns the PNG file names (relative to ``out``)."""
    out = Path(out)
    root = out / "campaigns"

    def load(name: str, label: str | None = None):
        return load_campaign(root / name, label=label)

    written: list[str] = []

    def save(fig, name: str) -> None:
        save_figure(fig, out / name)
        written.append(name)

    g_nom = [load(f"gantry_nominal_{law}") for law in ("smc", "armstrong", "p")]
    save(rms_figure(g_nom, "Fig. 1 - gantry, nominal: RMS of the tracking error"), "fig01_gantry_rms_nominal.png")
    its = [_last(g_nom[0], k) for k in (2, 20, 100, 200)]
    save(_outputs(g_nom, its, "Fig. 2 - gantry, nominal: outputs"), "fig02_gantry_outputs_nominal.png")
    g_dob = load("gantry_disturbed_smc")
    # the observer's estimate does not depend on the control input, so the longest observer run shows it
    save(observer_figure([load("gantry_disturbed_smc_paper_gains", "Disturbance observer, K = 0.2 I")],
                         "Fig. 3 - gantry, disturbed: observer estimation error"),
         "fig03_gantry_observer_error.png")
    g_dist = [g_dob] + [load(f"gantry_disturbed_{law}") for law in ("armstrong", "p")]
    g_paper = [load("gantry_disturbed_smc_paper_gains", "Proposed, paper's gains (l = -1435.87 as printed)"),
               load("gantry_disturbed_smc_paper_gains_l_sign_flipped", "Proposed, paper's gamma, l = +1435.87")]
    save(rms_figure(g_dist + g_paper, "Fig. 4 - gantry, disturbed: RMS of the tracking error"),
         "fig04_gantry_rms_disturbed.png")
    its = [_last(g_dist[1], k) for k in (5, 50, 200, 499)]
    save(_outputs(g_dist[1:] + g_paper, its, "Fig. 5 - gantry, disturbed: outputs"),
         "fig05_gantry_outputs_disturbed.png")
    g_noobs = load("gantry_disturbed_smc_no_observer", "Proposed, without DOB")
    save(rms_figure([g_dob.with_label("Proposed, with DOB (designed gains)"), g_noobs] + g_paper,
                    "Fig. 6 - gantry, disturbed: with vs without DOB", max_iteration=10),
         "fig06_gantry_dob.png")
    i_nom = [load(f"injection_nominal_{law}") for law in ("smc", "armstrong", "p")]
    i_dist = [load("injection_disturbed_smc")] + [load(f"injection_disturbed_{law}") for law in ("armstrong", "p")]
    i_dist = [c.with_label(c.label + ", disturbed") for c in i_dist]
    save(rms_figure(i_nom + i_dist, "Fig. 7 - injection moulding: RMS, nominal and disturbed"),
         "fig07_injection_rms.png")
    its = [_last(i_nom[0], k) for k in (2, 20, 50, 100)]
    save(_outputs(i_nom, its, "Fig. 8 - injection moulding, nominal: outputs"),
         "fig08_injection_outputs_nominal.png")
    save(_outputs(i_dist, its, "Fig. 9 - injection moulding, disturbed: outputs"),
         "fig09_injection_outputs_disturbed.png")
    x0_runs = [load(f"injection_nominal_smc_x0_{v:+.0f}", f"x0 = {v:.0f}") for v in FIG10_X0]
    save(rms_figure(x0_runs, "Fig. 10 - injection moulding: RMS for different initial states",
                    colors=["#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e"]),
         "fig10_injection_initial_values.png")
    return written
