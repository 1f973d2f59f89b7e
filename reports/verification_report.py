"""Self-contained HTML report of a gain-verification certificate.

The report reads a :class:`optim.Certificate` (checks and answers) and the
:class:`optim.VerificationData` it was computed from (to draw the curves). It refuses data
whose digest differs from the certificate's ``inputs_sha256``, so a report always shows the
data that was certified.

==========================  ==========================================================
function                    content
==========================  ==========================================================
:func:`figure_objective`    J(gamma, l) contours (J(gamma) for one gain) with optima
:func:`figure_delta_v`      dV(0) vs gamma, Theorem 2 bound, exact dV(0) < 0 set
:func:`figure_spectral`     rho(I - gamma H), ||I - gamma H||_2 vs gamma, Theorem 1 set
:func:`figure_transient`    ||(I - gamma H)^k||_2 vs k (transient growth) and the co-simulated RMS
:func:`figure_lemma1`       observer error max_j |theta_tilde| vs k, Lemma 1 bound
:func:`render_report`       the HTML page (template ``templates/verification_report.html``, autoescaped):
                            answers banner, checks, evidence, figures (inline PNG, CSS)
:func:`write_report`        atomic write of the page
==========================  ==========================================================

Figures are :class:`matplotlib.figure.Figure` objects with an Agg canvas; no pyplot
state is used and nothing is shown.
"""

from __future__ import annotations

import base64
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from smcilc.cosim.io import write_text_atomic
from smcilc.cosim.version import describe
from smcilc.optim import Certificate, Check, ClosedFormGains, PredictedRmsProblem, ProblemSolution, VerificationData
from smcilc.optim.certificate import problem_for
from smcilc.optim.curves import delta_v_curve, j_grid, matrix_power_norms, power_norms, spectral_curves
from smcilc.optim.gain_checks import closed_form_gains
from smcilc.optim.growth import describe_growth
from smcilc.optim.observer_checks import lemma1_ratios
from smcilc.optim.problem import law_coefficient
from smcilc.optim.structured import is_structured, lifted_diagonal
from smcilc.optim.theorem_checks import (
    MONOTONE,
    GainInterval,
    delta_v_interval,
    norm_interval,
    theorem1_interval,
    theorem2_bound,
)
from smcilc.optim.trial_map import LiftedMap
from smcilc.reports.pages import render

__all__ = [
    "DEFAULT_TITLE",
    "PAPER_L_SIGN_CHECK",
    "figure_delta_v",
    "figure_lemma1",
    "figure_objective",
    "figure_png",
    "figure_spectral",
    "figure_transient",
    "render_report",
    "write_report",
]

#: Default page title.
DEFAULT_TITLE = "SMC-ILC verification report"
#: Name of the check comparing the printed l* of (32) with the law-consistent l*.
PAPER_L_SIGN_CHECK = "paper (32) as printed: l* = Pi2/Pi vs the law's optimum"

DPI = 110
_SIZE = (6.4, 4.4)
_C_PAPER = "#d62728"
_C_EXACT = "#1f77b4"
_C_NLP = "#ff7f0e"
_C_USED = "#2ca02c"
_C_LAW_CF = "#9467bd"

# (substring of the check name, plain-words explanation); first match wins.
_EXPLANATIONS: tuple[tuple[str, str], ...] = (
    ("optimum: closed form", "The paper's closed form (32), evaluated with numpy from its vectors a, b, c (l with the "
     "sign the law needs), against the minimiser ipopt finds for the predicted error CasADi states from the law's own "
     "update. Two independent computations: a slip in either (the printed sign, a wrong direction, an unconverged "
     "solve) makes them differ."),
    ("gains used", "The gains the campaign ran (designed with numpy's normal equations, or given explicitly) against "
     "ipopt's minimiser of the design law's predicted trial-1 error."),
    ("design well-posed", "Two gains are determined only if a = -H s and b = H θ̂0 are not nearly parallel: cos²(a, b) "
     "must not exceed 0.999 (the same rule gamma = \"auto\" uses in campaigns). Beyond it γ* and l* swing under a "
     "small change of the data. One gain: a must not vanish."),
    (PAPER_L_SIGN_CHECK, "A finding about the paper, deciding no answer: the proof of Theorem 3 writes +l H θ̂0 where "
     "the law (34) has −l H θ̂0, so the printed l* = Π2/Π has the opposite sign of the law's optimum."),
    ("observer gains", "The disturbance observer (9) forgets its initial error only if every gain satisfies "
     "|1 − k_i| < 1; otherwise its estimate grows from trial to trial."),
    ("Theorem 1", "Theorem 1 (17): the error of the linear (sliding / P-type) phase converges iff ρ(I − γH) < 1. "
     "Computed twice: from the diagonal of H (exact for a causal plant), and from the norms of the matrix powers "
     "(I − γH)^K by repeated squaring, which never read the diagonal. For a triangular matrix the two are tied by "
     "rigorous inequalities; a matrix that is not what its diagonal says (non-causal identification) breaks them."),
    ("monotone:", "‖I − γH‖₂ < 1: the error norm decreases at every trial (nominal plant), and the ultimate bound "
     "(19), which divides by 1 − ‖I − γH‖, is finite. For a non-normal H this is much stronger than (17)."),
    ("frequency domain", "|1 − γ G(e^{jω})| < 1 on the symbol of the identified Markov parameters: monotone "
     "convergence for every trial length, and the largest multiplicative plant uncertainty keeping it."),
    ("Theorem 2", "Theorem 2 as printed: (17) with the strict 0 < ρ and γ < ‖e0‖/‖m‖ (31). The values give the exact "
     "set where the predicted ΔV(0) < 0, which the theorem's condition approximates."),
    ("predicted e1_hat", "The certificate's prediction of trial 1, ê1 (34) with the certified law and gains, against "
     "the co-simulated e1 (corrected by θ0 − θ̂0, measured by probe trials): a wrong H, other gains or another law "
     "than the one that ran cannot pass."),
    ("lifted model", "Every co-simulated trial must follow e_(k+1) = e_k − H Δu_k + θ_k (8) within a tolerance from "
     "the identification's linearity and repeatability errors: the certified H describes the FMU."),
    ("Lemma 1 recursion", "Lemma 1's proof gives θ̂_(k+1) = (I − K)θ̂_k + Kθ_k; the recorded estimates must obey it "
     "(the residual is K times the model error). The bounds (12) follow from it and are drawn in the figure."),
    ("RMS trend", "When Theorem 1 says the learning converges, the campaign must not diverge and, nominally, no trial "
     "of the linear phase may exceed the transient-growth factor times its starting error."),
)


# --------------------------------------------------------------------------- figures
def _new_figure(size: tuple[float, float] = _SIZE, nrows: int = 1) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(nrows, 1, i + 1) for i in range(nrows)]
    return fig, axes


def _span(points: Sequence[float], pad: float = 0.25, min_width: float = 1e-3) -> tuple[float, float]:
    """Axis range covering the finite ``points`` with relative padding."""
    pts = [float(p) for p in points if p is not None and math.isfinite(float(p))]
    if not pts:
        return -1.0, 1.0
    lo, hi = min(pts), max(pts)
    width = max(hi - lo, min_width * max(1.0, abs(lo), abs(hi)))
    return lo - pad * width, hi + pad * width


def _finite(x: float | None) -> bool:
    return x is not None and math.isfinite(float(x))


def figure_objective(
    problem: PredictedRmsProblem,
    closed: ClosedFormGains,
    solution: ProblemSolution,
    gamma_used: float | None = None,
    l_used: float | None = None,
    n_grid: int = 161,
) -> Figure:
    """Predicted mean-square error J with the closed-form and CasADi/ipopt optima.

    Parameters
    ----------
    problem : PredictedRmsProblem
        The design law's symbolic problem.
    closed : ClosedFormGains
        The closed form (32) of that law.
    solution : ProblemSolution
        ``problem.solve()``.
    gamma_used, l_used : float, optional
        Gains used by the campaign, marked when given.
    n_grid : int, optional
        Grid points per axis.

    Returns
    -------
    Figure
        Two-gain case: filled contours of ``J(gamma, l)`` with the paper's closed form
        (32) as printed ``(gamma*, Pi2/Pi)``, the closed form with the law's sign
        ``(gamma*, -Pi2/Pi)``, ipopt's optimum and the gains used. One-gain case: the
        curve ``J(gamma)`` with the same points on it.
    """
    cf, sol = closed, solution
    fig, (ax,) = _new_figure((6.4, 5.6))
    gpts = [0.0, cf.gamma, sol.gamma, gamma_used]
    if problem.one_gain:
        g = np.linspace(*_span(gpts, pad=0.35), n_grid)
        grid = j_grid(problem, g)
        ax.plot(g, grid.J[0], color="black", linewidth=1.5, label="J(γ)")
        pts = [
            ("closed form (38)-(39): γ = −a'c/a'a", cf.gamma, None, _C_PAPER, "X", 90),
            ("CasADi/ipopt optimum", sol.gamma, None, _C_EXACT, "o", 230),
        ]
        if _finite(gamma_used):
            pts.append(("gain used", float(gamma_used), None, _C_USED, "s", 420))
        for label, gx, _lx, color, marker, size in pts:
            if _finite(gx):
                jv = problem.objective(gx)
                _marker(ax, gx, jv, color, marker, size, f"{label}: γ={gx:.4g}, J={jv:.3g}")
        ax.set_xlabel("γ")
        ax.set_ylabel("J = ‖ê₁‖² / N")
        ax.set_title(f"Predicted mean-square error of trial 1 ({problem.law} law, one gain, θ̂₀ = 0)")
    else:
        lpts = [0.0, cf.l_paper, cf.l_law, sol.l, l_used]
        g = np.linspace(*_span(gpts, pad=0.35), n_grid)
        lv = np.linspace(*_span(lpts, pad=0.3), n_grid)
        grid = j_grid(problem, g, lv)
        jmin = float(min(np.min(grid.J), sol.J))
        jmax = float(np.max(grid.J))
        levels = np.unique(jmin + (jmax - jmin) * np.linspace(0.0, 1.0, 16) ** 2)
        cs = ax.contourf(grid.gamma, grid.l, grid.J, levels=levels, cmap="Blues_r", alpha=0.85)
        ax.contour(grid.gamma, grid.l, grid.J, levels=levels, colors="k", linewidths=0.4, alpha=0.5)
        fig.colorbar(cs, ax=ax, label="J(γ, l) = ‖ê₁‖² / N")
        pts = [
            ("paper (32) as printed: (γ*, Π₂/Π)", cf.gamma, cf.l_paper, _C_PAPER, "X", 120),
            ("(32) with law sign: (γ*, −Π₂/Π)", cf.gamma, cf.l_law, _C_LAW_CF, "D", 50),
            ("CasADi/ipopt optimum", sol.gamma, sol.l, _C_EXACT, "o", 230),
        ]
        if _finite(gamma_used) and _finite(l_used):
            pts.append(("gains used", float(gamma_used), float(l_used), _C_USED, "s", 420))
        for label, gx, lx, color, marker, size in pts:
            if _finite(gx) and _finite(lx):
                jv = problem.objective(gx, lx)
                _marker(ax, gx, lx, color, marker, size, f"{label}: γ={gx:.4g}, l={lx:.4g}, J={jv:.3g}")
        ax.set_xlabel("γ")
        ax.set_ylabel("l")
        ax.set_title(f"Predicted mean-square error of trial 1, J(γ, l) ({problem.law} law)")
    ax.grid(True, alpha=0.35, linewidth=0.6)
    leg = ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize="x-small", framealpha=0.92)
    for handle in leg.legend_handles:
        if hasattr(handle, "set_sizes"):
            handle.set_sizes([50.0])  # equal legend symbols; the plot keeps nested sizes
    return fig


def _marker(ax: Axes, x: float, y: float, color: str, marker: str, size: float, label: str) -> None:
    """One optimum marker: filled for X/D, a plain cross for +, hollow otherwise."""
    if marker == "+":
        ax.scatter([x], [y], s=size, marker=marker, color=color, linewidths=1.8, zorder=5, label=label)
    elif marker in ("X", "D"):
        ax.scatter([x], [y], s=size, marker=marker, color=color, zorder=4, label=label)
    else:
        ax.scatter([x], [y], s=size, marker=marker, facecolors="none", edgecolors=color, linewidths=1.8,
                   zorder=4, label=label)


def figure_delta_v(
    problem: PredictedRmsProblem,
    gamma_used: float | None = None,
    l_used: float | None = None,
    n_grid: int = 400,
) -> Figure:
    """``dV(0) = ||e1_hat||^2 - ||e0||^2`` against ``gamma`` with Theorem 2's bound.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gamma_used : float, optional
        Learning gain used, marked when given.
    l_used : float, optional
        Disturbance gain held fixed along the curve (0 when not given or one gain).
    n_grid : int, optional
        Points on the gamma axis.

    Returns
    -------
    Figure
        The quadratic ``dV(0)``, the exact set where ``dV(0) < 0`` shaded, the set
        Theorem 2 admits (Theorem 1 interval and ``gamma < ||e0||/||m||``) hatched,
        and the bound ``||e0||/||m||`` (31) as a vertical line.
    """
    lval = None if problem.one_gain else l_used
    bound = theorem2_bound(problem.H, problem.e0, problem.alpha)[0] if problem.law == "smc" else math.nan
    exact, _coeffs = delta_v_interval(problem, lval)
    t1 = theorem1_interval(problem.H)
    pts = [0.0, bound, gamma_used, t1.lo, t1.hi]
    if not exact.empty:
        pts += [exact.lo, exact.hi]
    lo, hi = _span(pts, pad=0.15)
    g = np.linspace(lo, hi, n_grid)
    dv = delta_v_curve(problem, g, lval).series["dV0"]
    fig, (ax,) = _new_figure()
    ax.plot(g, dv, color="black", linewidth=1.5, label="ΔV(0) (predicted, exact)")
    ax.axhline(0.0, color="grey", linewidth=0.8)
    if not exact.empty:
        ax.axvspan(max(exact.lo, lo), min(exact.hi, hi), color=_C_USED, alpha=0.18,
                   label=f"ΔV(0) < 0 exactly: ({exact.lo:.4g}, {exact.hi:.4g})")
    thm2_hi = min(t1.hi, bound)
    if t1.lo < thm2_hi:
        ax.axvspan(max(t1.lo, lo), min(thm2_hi, hi), facecolor="none", edgecolor=_C_EXACT, hatch="//",
                   linewidth=0.0, alpha=0.6, label=f"Theorem 2 admits ({t1.lo:.4g}, {thm2_hi:.4g})")
    if _finite(bound):
        ax.axvline(bound, color=_C_PAPER, linestyle="--", linewidth=1.4,
                   label=f"Theorem 2 bound ‖e₀‖/‖m‖ = {bound:.4g}")
    if _finite(gamma_used):
        gu = float(gamma_used)
        dvu = float(delta_v_curve(problem, [gu], lval).series["dV0"][0])
        ax.scatter([gu], [dvu], s=60, marker="s", color=_C_USED, zorder=4,
                   label=f"gain used γ = {gu:.4g}: ΔV(0) = {dvu:.3g}")
    ax.set_xlim(lo, hi)
    ax.set_xlabel("γ")
    ax.set_ylabel("ΔV(0) = ‖ê₁‖² − ‖e₀‖²")
    fixed = "" if problem.one_gain else f" (l fixed at {0.0 if lval is None else float(lval):.4g})"
    ax.set_title("Predicted Lyapunov decrease of trial 1" + fixed)
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(loc="best", fontsize="x-small", framealpha=0.92)
    return fig


def figure_spectral(H: ArrayLike, gamma_used: float | None = None, n_grid: int | None = None,
                    norm_set: GainInterval | None = None) -> Figure:
    """Spectral radius and 2-norm of ``I - gamma H`` against ``gamma``.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.
    gamma_used : float, optional
        Learning gain used, marked when given.
    n_grid : int, optional
        Points on the gamma axis (default 81, or 41 for N > 100: each point is one 2-norm).
    norm_set : GainInterval, optional
        Where ``||I - gamma H||_2 < 1`` (from the certificate); computed when not given.

    Returns
    -------
    Figure
        ``rho(I - gamma H)`` and ``||I - gamma H||_2`` with the line 1, the Theorem 1
        interval (17) shaded (dead-beat gain ``1/h0``, excluded by the strict
        ``0 < rho``, dotted) and the set where ``||I - gamma H||_2 < 1`` as a bar.
    """
    t1 = theorem1_interval(H)
    ni = norm_interval(H) if norm_set is None else norm_set
    pts = [0.0, gamma_used] + ([t1.lo, t1.hi] if not t1.empty else [])
    if t1.empty:
        d0 = abs(float(lifted_diagonal(H)[0])) or 1.0
        pts += [-2.0 / d0, 2.0 / d0]
    lo, hi = _span(pts, pad=0.2)
    g = np.linspace(lo, hi, n_grid or (81 if np.shape(H)[0] <= 100 else 41))
    curves = spectral_curves(H, g)
    fig, (ax,) = _new_figure()
    ax.plot(g, curves.series["rho"], color=_C_EXACT, linewidth=1.6, label="ρ(I − γH)")
    ax.plot(g, curves.series["norm2"], color=_C_NLP, linewidth=1.6,
            label="sup_ω |1 − γG(e^jω)| ≥ ‖I − γH‖₂" if is_structured(H) else "‖I − γH‖₂")
    ax.axhline(1.0, color="black", linewidth=1.0, linestyle="--", label="1")
    if not t1.empty:
        ax.axvspan(t1.lo, t1.hi, color=_C_USED, alpha=0.15,
                   label=f"Theorem 1 (17): ({t1.lo:.4g}, {t1.hi:.4g})")
        for x in t1.excluded:
            ax.axvline(x, color=_C_USED, linestyle=":", linewidth=1.2, label=f"dead-beat 1/h₀ = {x:.4g} (ρ = 0)")
    if not ni.empty:
        ax.plot([max(ni.lo, lo), min(ni.hi, hi)], [0.02, 0.02], color=_C_NLP, linewidth=5, alpha=0.6,
                solid_capstyle="butt", transform=ax.get_xaxis_transform(),
                label=f"‖I − γH‖₂ < 1: ({ni.lo:.4g}, {ni.hi:.4g})")
    if _finite(gamma_used):
        ax.axvline(float(gamma_used), color=_C_PAPER, linewidth=1.3, label=f"gain used γ = {float(gamma_used):.4g}")
    ax.set_xlim(lo, hi)
    top = float(np.nanmax(np.r_[curves.series["rho"], curves.series["norm2"]]))
    ax.set_ylim(0.0, min(max(1.5, 1.1 * top), 4.0))
    ax.set_xlabel("γ")
    ax.set_ylabel("ρ, ‖·‖₂")
    ax.set_title("Convergence condition of Theorem 1")
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(loc="upper right", fontsize="x-small", framealpha=0.92)
    return fig


def figure_transient(H: ArrayLike, gamma: float | None, e: ArrayLike | None = None, linear_from: int | None = None,
                     peak_trial: int | None = None, trial_map: ArrayLike | None = None) -> Figure:
    """Transient growth ``||M^k||_2`` against ``k`` with the co-simulated error (``M = I - gamma H``, or ``trial_map``).

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gamma : float or None
        Learning gain (with ``trial_map`` None).
    trial_map : array_like, optional
        The law's dense trial map ``M`` (a law that is not a gamma-law).
    e : array_like, optional
        Co-simulated errors ``(trials, N)``; ``||e_k|| / ||e_s||`` is drawn from the first
        linear trial ``s`` (``linear_from``, else 0).
    linear_from : int, optional
        First trial of the linear phase.
    peak_trial : int, optional
        Where the growth peaks (the axis extends past it).

    Returns
    -------
    Figure
        Log-scale curves with the line 1 (above it the error can grow).
    """
    trials = 60 if e is None else np.asarray(e).shape[0]
    last = int(min(max(trials, 2 * (peak_trial or 0), 20), 2000))
    curve = power_norms(H, gamma, last) if trial_map is None else matrix_power_norms(np.asarray(trial_map), last)
    name = "(I − γH)" if trial_map is None else "M"
    fig, (ax,) = _new_figure()
    ax.plot(curve.x, curve.series["norm"], color=_C_EXACT, linewidth=1.6,
            label=f"upper bound of ‖{name}^k‖₂" if is_structured(H) else f"‖{name}^k‖₂ (worst case)")
    if e is not None:
        ev = np.asarray(e, dtype=float)
        s = linear_from or 0
        ref = float(np.linalg.norm(ev[s]))
        if ref > 0 and s < ev.shape[0] - 1:
            k = np.arange(1, ev.shape[0] - s)
            ax.plot(k, np.linalg.norm(ev[s + 1:], axis=1) / ref, color=_C_USED, linewidth=1.2, marker=".",
                    markersize=3, label=f"co-simulated ‖e_(s+k)‖ / ‖e_s‖, s = {s}")
    ax.axhline(1.0, color="black", linestyle="--", linewidth=1.0, label="1")
    if peak_trial:
        ax.axvline(peak_trial, color=_C_PAPER, linestyle=":", linewidth=1.2, label=f"peak at k = {peak_trial}")
    ax.set_yscale("log", nonpositive="mask")
    ax.set_xlabel("trial k of the linear phase")
    ax.set_ylabel("amplification")
    ax.set_title("Transient growth of the linear learning dynamics")
    ax.grid(True, alpha=0.35, linewidth=0.6)
    ax.legend(loc="best", fontsize="x-small", framealpha=0.92)
    return fig


def figure_lemma1(theta: ArrayLike, theta_hat: ArrayLike, K: ArrayLike) -> Figure:
    """Observer estimation error against iteration with the bounds of Lemma 1.

    Parameters
    ----------
    theta : array_like
        True ``theta_k``, shape ``(trials, N)``.
    theta_hat : array_like
        Observer estimates, same shape.
    K : array_like
        Observer gains.

    Returns
    -------
    Figure
        Top: ``max_j |theta_tilde_k^j|`` and the bound (12) ``beta/(1 - |mu_j|)``
        (a band over ``j`` when the gains differ). Bottom: the worst ratio over ``j``
        of the error to each bound (the printed (12) and the bound implied by the
        observer recursion), with the line 1 above which a bound is violated.
    """
    th = np.atleast_2d(np.asarray(theta, dtype=float))
    tk = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    r = lemma1_ratios(th, tk, K)
    mu = np.abs(1.0 - np.broadcast_to(np.asarray(K, dtype=float), (th.shape[1],)))
    err = np.max(np.abs(th - tk), axis=1)
    with np.errstate(divide="ignore"):
        bnd = r.beta_theta / (1.0 - mu)
    fig, (ax1, ax2) = _new_figure((6.4, 6.2), nrows=2)
    k = r.trial
    ax1.plot(k, err, color="black", linewidth=1.5, marker=".", label="max_j |θ̃ₖʲ| (measured)")
    if np.allclose(bnd, bnd[0]):
        ax1.axhline(float(bnd[0]), color=_C_PAPER, linestyle="--", linewidth=1.4,
                    label=f"Lemma 1 (12): β/(1−|μ|) = {float(bnd[0]):.3g}")
    else:
        ax1.axhspan(float(bnd.min()), float(bnd.max()), color=_C_PAPER, alpha=0.2,
                    label=f"Lemma 1 (12): β/(1−|μⱼ|) in [{bnd.min():.3g}, {bnd.max():.3g}]")
    ax1.set_yscale("log", nonpositive="mask")
    ax1.set_ylabel("|θ̃| (worst sample)")
    ax1.set_title(f"Observer estimation error (β measured = {r.beta_theta:.3g}, κ = ‖θ̂₀‖ = {r.kappa:.3g})")
    for name, vals, color in (("(12) printed", r.asymptotic, _C_PAPER),
                              ("bound implied by the recursion", r.recursion, _C_EXACT)):
        shown = np.where(np.isfinite(vals), vals, np.nan)
        ax2.plot(k, shown, linewidth=1.4, color=color, marker=".", label=name)
    ax2.axhline(1.0, color="black", linestyle="--", linewidth=1.0, label="1 (bound reached)")
    ax2.set_yscale("log", nonpositive="mask")
    ax2.set_xlabel("Iteration k")
    ax2.set_ylabel("max_j |θ̃ₖʲ| / bound")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.35, linewidth=0.6)
        ax.legend(loc="best", fontsize="x-small", framealpha=0.92)
    return fig


def figure_png(fig: Figure, dpi: int = DPI) -> bytes:
    """Render a figure to PNG bytes (without the software/link metadata chunk).

    Parameters
    ----------
    fig : Figure
        Figure to render.
    dpi : int, optional
        Resolution.

    Returns
    -------
    bytes
        PNG image.
    """
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


# --------------------------------------------------------------------------- HTML
def _num(x: Any) -> str:
    """Compact number formatting (4 significant digits)."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.4g}"
    return str(x)


def _fmt_value(v: Any, max_items: int = 6) -> str:
    """Compact text of a check value (numbers, strings, nested lists)."""
    if isinstance(v, list):
        if v and all(isinstance(x, list) for x in v):
            return "[" + "; ".join(_fmt_value(row, max_items) for row in v[:max_items]) + (
                "; …" if len(v) > max_items else "") + "]"
        if len(v) <= max_items:
            return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
        nums = [float(x) for x in v if isinstance(x, (int, float)) and not isinstance(x, bool)]
        fin = [x for x in nums if math.isfinite(x)]
        head = ", ".join(_fmt_value(x) for x in v[:3])
        tail = ", ".join(_fmt_value(x) for x in v[-2:])
        extra = f" (n={len(v)}" + (f", max={_num(max(fin))}" if fin else "") + ")"
        return f"[{head}, …, {tail}]{extra}"
    return _num(v)


_STATUS_CLASS = {"pass": "pass", "fail": "fail", "not_applicable": "na"}
_STATUS_TEXT = {"pass": "PASS", "fail": "FAIL", "not_applicable": "n/a"}
_ANSWER_LABEL = {"optimal": "optimal", "converges": "converges", "monotone": "monotone", "learns": "learns",
                 "well_posed": "design well-posed", "cosim_consistent": "co-simulation consistent",
                 "paper_conditions": "paper's conditions (as printed)"}


def _check_context(index: int, check: Check) -> dict[str, Any]:
    paper = check.answer is None and check.status == "fail"
    return {"index": index, "name": check.name, "equation": check.equation, "answer": check.answer or "—",
            "status": check.status, "status_text": _STATUS_TEXT[check.status], "decided": check.decided,
            "css": "paper" if paper else _STATUS_CLASS[check.status], "paper": paper,
            "tolerance": _num(check.tolerance), "detail": check.detail,
            "key_values": [(k, _fmt_value(v)) for k, v in check.values.items()]}


def _figure(fig: Figure, alt: str, caption: str) -> dict[str, str]:
    return {"alt": alt, "caption": caption, "png": base64.b64encode(figure_png(fig)).decode("ascii")}


def _k_summary(k: Sequence[float]) -> str:
    kv = np.asarray(k, dtype=float)
    if kv.size and np.all(kv == kv[0]):
        return f"k_i = {_num(float(kv[0]))} for all {kv.size} samples (|1 − k_i| = {_num(abs(1 - float(kv[0])))})"
    mu = float(np.abs(1 - kv).max())
    return f"k_i in [{_num(float(kv.min()))}, {_num(float(kv.max()))}], max |1 − k_i| = {_num(mu)}"


def _growth_text(g: dict[str, Any], symbol: str) -> str:
    return describe_growth(g, symbol)


def _answer_context(certificate: Certificate) -> list[dict[str, Any]]:
    out = []
    for name, label in _ANSWER_LABEL.items():
        a = certificate.answers[name]
        out.append({"name": name, "label": label, "value": a["answer"], "css": a["answer"].replace("/", ""),
                    "required": name in certificate.required, "checks": a["checks"], "detail": a["detail"]})
    return out


def render_report(certificate: Certificate, data: VerificationData, title: str = DEFAULT_TITLE,
                  theta_note: str | None = None) -> str:
    """Render a certificate as one self-contained HTML page.

    The page has inline CSS, figures as inline base64 PNG and no links or scripts. The
    banner states the answers (optimal, converges, monotone, ...) and the transient growth;
    every verdict comes from the certificate, the data only draw the figures.

    Parameters
    ----------
    certificate : Certificate
        Output of :func:`smcilc.optim.verify` (or :meth:`optim.Certificate.from_json`).
    data : VerificationData
        The data the certificate was computed from (checked by digest).
    title : str, optional
        Page title.
    theta_note : str, optional
        How the true ``theta_k`` was obtained (shown with the co-simulated evidence).

    Returns
    -------
    str
        The HTML document.

    Raises
    ------
    ValueError
        If the data differ from those recorded in the certificate.
    """
    inp = certificate.inputs
    if data.digest() != inp.get("inputs_sha256"):
        raise ValueError("report data do not match the certificate (inputs_sha256 differs)")
    checks = certificate.checks
    growth = certificate.answers["transient_growth"]
    law = certificate.law
    problem = sol = cf = l_eff = None
    if data.gamma_law:
        problem = problem_for(data)
        sol = problem.solve()
        cf = closed_form_gains(data.H, data.e0, data.theta_hat0,
                               law_coefficient(data.e0, problem.law, data.alpha, data.rho, problem.mode))
        l_eff = None if problem.one_gain else data.l

    passed = certificate.passed
    chips = [{"name": a["name"], "label": a["label"], "value": a["value"], "css": a["css"], "required": a["required"]}
             for a in _answer_context(certificate)]
    floor = law.get("error_floor") or {}
    rows = [
        ("N (trial length)", str(data.N)),
        ("law", data.law),
        ("trial map", law.get("update", "")),
        ("converged error floor", "—" if floor.get("rms") is None else
         f"RMS {_num(floor['rms'])} ({_num(floor['over_initial'])} × the initial): {floor['how']}"),
        ("learns", f"tolerance {_num(data.tolerance)} of the initial RMS (above the floor), growth bound "
                   f"{_num(data.growth_bound)} × the initial RMS"),
    ]
    if data.gamma_law:
        mode_text = {"reaching": "reaching law (14) at every sample of trial 0",
                     "boundary_layer": "per-sample switch (13): sliding law (15) where |e0| < rho"}[data.mode]
        rows += [
            ("law phase on trial 0", mode_text if data.law == "smc" else "—"),
            ("alpha", "—" if data.alpha is None else _num(data.alpha)),
            ("rho (boundary layer)", "none" if data.rho is None else _num(data.rho)),
            ("gains used", f"γ = {_num(data.gamma)}" + ("" if data.l is None else f", l = {_num(data.l)}")
             + ("  (explicit)" if data.design_law is None else "")),
            ("CasADi/ipopt optimum", f"γ* = {_num(sol.gamma)}" + ("" if sol.one_gain else f", l* = {_num(sol.l)}")
             + f", predicted RMS of trial 1 = {_num(sol.rms)}"),
            ("paper closed form (32)", f"γ* = {_num(cf.gamma)}" + ("" if cf.one_gain else
                                                                   f", l* = Π2/Π = {_num(cf.l_paper)} as printed")),
        ]
    rows += [
        ("observer", "none" if data.K is None else _k_summary(data.K)
         + f"; ‖z0‖ = {_num(float(np.linalg.norm(data.z0)))}, ‖θ̂0‖ = {_num(float(np.linalg.norm(data.theta_hat0)))}"),
        ("library versions", ", ".join(f"{k} {v}" for k, v in sorted(inp["versions"].items()) if k != "smcilc")),
        ("code", describe(inp["versions"]["smcilc"]) if "smcilc" in inp["versions"] else "not recorded"),
    ]
    hashes = [(f"array {k} {tuple(v['shape'])}", v["sha256"]) for k, v in sorted(inp["arrays"].items())]
    hashes += sorted(data.hashes.items()) + [("inputs_sha256", inp["inputs_sha256"])]
    order = sorted(range(len(checks)), key=lambda i: ({"fail": 0, "pass": 1, "not_applicable": 2}[checks[i].status], i))
    m = certificate.margins
    margins = [
        ("identification uncertainty δ (relative)", _num(m["identification_uncertainty"])),
        ("from", str(m["identification"])),
        ("converges stays yes while C·Bu is off by less than",
         "—" if m["converges_max_relative_error_of_CBu"] is None else _num(m["converges_max_relative_error_of_CBu"])),
        ("monotone stays yes under multiplicative uncertainty below",
         "—" if m["monotone_max_multiplicative_uncertainty"] is None
         else f"{_num(m['monotone_max_multiplicative_uncertainty'])} ({m['monotone_uncertainty_measured_as']})"),
        ("uncertainty model", m["model"]),
    ]
    cs = certificate.cosim
    evidence = None if cs is None else [
        ("trials run", str(cs["trials"])),
        ("RMS: initial → final", f"{_num(cs['initial_rms'])} → {_num(cs['final_rms'])} "
                                 f"(final/initial {_num(cs['final_over_initial'])})"),
        ("largest RMS / initial", f"{_num(cs['max_over_initial'])} at trial {cs['max_at_trial']}"),
        ("trials to 10 % / 1 % of initial", f"{_num(cs['trials_to_10pct'])} / {_num(cs['trials_to_1pct'])}"),
        ("monotone decrease", _num(cs["monotone_decrease"])),
        ("diverged at", "—" if cs["diverged_at"] is None else str(cs["diverged_at"])),
        ("true θ_k", theta_note or "—"),
    ]
    return render("verification_report.html", title=title, scenario=data.scenario or "(unnamed)", law=data.law,
                  design_law=data.design_law if data.design_law not in (None, data.law) else None,
                  passed=passed, chips=chips, required=certificate.required,
                  growth=_growth_text(growth, law.get("map_symbol", "M")),
                  verdict="PASS: every required answer is yes" if passed
                  else "FAIL: " + "; ".join(certificate.failures()),
                  scope=law.get("scope", ""), inputs=rows, hashes=hashes, answers=_answer_context(certificate),
                  checks=[_check_context(i + 1, checks[i]) for i in order], margins=margins, evidence=evidence,
                  figures=_figures(certificate, data, problem, sol, cf, l_eff, growth),
                  meanings=[(f"{c.name} {c.equation}", next((t for key, t in _EXPLANATIONS if key in c.name),
                                                             "See the detail column.")) for c in checks],
                  certificate_json=certificate.to_json())


def _figures(certificate: Certificate, data: VerificationData, problem, sol, cf, l_eff, growth) -> list[dict]:
    """The report's figures, in order, as inline PNG with their alt text and caption."""
    figures = []
    if data.gamma_law:
        cap1 = ("Figure 1. Predicted mean-square error of trial 1, J = ‖ê1‖²/N, of the law that runs, with the "
                "closed form (32) (as printed and with the law's sign of l), CasADi/ipopt's optimum (hollow circle) "
                "and the gains used.")
        figures.append(_figure(figure_objective(problem, cf, sol, data.gamma, l_eff), "J of the gains", cap1))
        figures.append(_figure(
            figure_delta_v(problem, data.gamma, l_eff), "Delta V(0) against gamma",
            "Figure 2. Predicted decrease ΔV(0) = ‖ê1‖² − ‖e0‖² against γ. Green: the exact set where ΔV(0) < 0; "
            "hatched: the set Theorem 2 admits; dashed red: the bound (31) ‖e0‖/‖m‖ (smc law only)."))
    if data.gamma_law and data.law != "armstrong":
        figures.append(_figure(
            figure_spectral(data.H, data.gamma, norm_set=GainInterval(
                *certificate.check(MONOTONE).values["interval"])), "spectral radius against gamma",
            "Figure 3. ρ(I − γH) (Theorem 1) and ‖I − γH‖₂ (monotone, (19)) against γ. Green: the Theorem 1 interval; "
            "the orange bar marks where the norm is below 1; the red line is the gain used."))
        figures.append(_figure(
            figure_transient(data.H, data.gamma, data.e, data.linear_from, growth.get("trial")), "transient growth",
            "Figure 4. Worst-case amplification ‖(I − γH)^k‖₂ of the linear learning dynamics against k (it converges "
            "when ρ < 1, but may first grow: the transient growth), and the co-simulated error relative to the start "
            "of the linear phase."))
    elif not data.gamma_law and not data.structured:
        M = LiftedMap(data.law_map, np.asarray(data.H)).M
        figures.append(_figure(
            figure_transient(data.H, None, data.e, data.linear_from, growth.get("trial"), trial_map=M),
            "transient growth", "Figure 1. Worst-case amplification ‖M^k‖₂ of the law's trial map against k, and the "
            "co-simulated error relative to trial 0."))
    if data.theta is not None and data.theta_hat is not None and np.all(np.isfinite(data.theta)):
        figures.append(_figure(
            figure_lemma1(data.theta, data.theta_hat, data.K), "observer error against iteration",
            "Figure 5. Observer estimation error θ̃k = θk − θ̂k (worst sample) with Lemma 1's bound β/(1 − |μj|), β "
            "measured from the data (top), and the worst ratio of the error to each bound (bottom)."))
    return figures


def write_report(path: str | os.PathLike[str], html: str) -> Path:
    """Write an HTML report atomically.

    The text goes to a temporary file in the destination folder, which then replaces
    ``path`` (:func:`smcilc.cosim.io.write_text_atomic`); readers never see a partial report.

    Parameters
    ----------
    path : str or path-like
        Destination; parent folders are created.
    html : str
        Document from :func:`render_report`.

    Returns
    -------
    Path
        ``path``.
    """
    return write_text_atomic(path, html)
