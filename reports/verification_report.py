"""Self-contained HTML report of a gain-verification certificate.

The report reads a :class:`optim.Certificate` (the checks) and the arrays it was
computed from (to draw the curves). It refuses arrays whose hashes differ from the
certificate's, so a report always shows the data that was certified.

==========================  ==========================================================
function                    content
==========================  ==========================================================
:func:`figure_objective`    J(gamma, l) contours (J(gamma) for one gain) with optima
:func:`figure_delta_v`      dV(0) vs gamma, Theorem 2 bound, exact dV(0) < 0 set
:func:`figure_spectral`     rho(I - gamma H), ||I - gamma H||_2 vs gamma, Theorem 1 set
:func:`figure_lemma1`       observer error max_j |theta_tilde| vs k, Lemma 1 bound
:func:`render_report`       the HTML page (figures as inline base64 PNG, inline CSS)
:func:`write_report`        atomic write of the page
==========================  ==========================================================

Figures are :class:`matplotlib.figure.Figure` objects with an Agg canvas; no pyplot
state is used and nothing is shown.
"""

from __future__ import annotations

import base64
import html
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

from fmus.atomic import write_text_atomic
from optim import Certificate, Check, PredictedRmsProblem, ProblemSolution, array_sha256, closed_form_gains
from optim.curves import delta_v_curve, j_grid, spectral_curves
from optim.observer_checks import lemma1_ratios
from optim.problem import as_gain_vector
from optim.theorem_checks import delta_v_interval, norm_interval, theorem1_interval, theorem2_bound

__all__ = [
    "DEFAULT_TITLE",
    "PAPER_L_SIGN_CHECK",
    "figure_delta_v",
    "figure_lemma1",
    "figure_objective",
    "figure_png",
    "figure_spectral",
    "render_report",
    "write_report",
]

#: Default page title.
DEFAULT_TITLE = "SMC-ILC gain verification report"
#: Name of the check comparing the printed l* of (32) with the law-consistent l*.
PAPER_L_SIGN_CHECK = "paper l* vs law-consistent l*"

DPI = 110
_SIZE = (6.4, 4.4)
_C_PAPER = "#d62728"
_C_EXACT = "#1f77b4"
_C_NLP = "#ff7f0e"
_C_USED = "#2ca02c"
_C_LAW_CF = "#9467bd"

# (substring of the check name, plain-words explanation); first match wins.
_EXPLANATIONS: tuple[tuple[str, str], ...] = (
    ("observer gains", "The disturbance observer (9) forgets its initial error only if every gain satisfies "
     "|1 - k_i| < 1; otherwise its estimate grows from trial to trial."),
    ("closed form vs exact", "The paper's closed-form optimum (32) (with l taken with the sign the learning law "
     "needs) is evaluated and compared with the minimiser that CasADi computes exactly by solving the "
     "stationarity equations (39) of the symbolically stated predicted-RMS problem."),
    ("NLP (ipopt)", "An independent numerical optimiser (ipopt) minimises the same CasADi objective from zero; "
     "agreement shows the exact solution is the actual minimum, not an algebra slip."),
    ("gradient vanishes", "At the optimum the symbolic gradient (38) must be zero, and the stationarity system "
     "must be linear in the gains (the objective is quadratic), so the optimum is unique."),
    (PAPER_L_SIGN_CHECK, "Compares l* = Pi2/Pi exactly as printed in (32) with the minimiser of the error the "
     "learning law (34) actually produces. The proof of Theorem 3 uses +l H theta_hat0 where the law has "
     "-l H theta_hat0, so the printed l* has the opposite sign. A failure here is a finding about the "
     "paper, not a fault of the gains or of the tool."),
    ("Pi != 0", "The determinant Pi of (32)/(40) must be non-zero for the two gains to be determined "
     "uniquely; this holds exactly when the two directions a and b are not parallel."),
    ("Hessian positive definite", "The second-derivative matrix (41) must be positive definite, so that the "
     "stationary point is a minimum of the predicted error and not a saddle or maximum."),
    ("gains used equal", "The gains used by the campaign must equal the certified optimum (within the tolerance); "
     "otherwise the certificate is about different gains than the ones run."),
    ("spectral radius", "Theorem 1 (17): the tracking error converges when the spectral radius of I - gamma H is "
     "strictly between 0 and 1. For a lower-triangular H this is |1 - gamma h0| < 1, i.e. a gain interval."),
    ("Theorem 1 interval confirmed", "The exact Theorem 1 interval is cross-checked on a gain grid with a "
     "general eigenvalue solver, guarding against errors in the closed-form interval."),
    ("bound (19)", "The ultimate error bound (19) divides by 1 - ||I - gamma H||_2; it is finite only if that "
     "matrix norm is below 1, which is stronger than the spectral-radius condition (17) for non-normal H."),
    ("Theorem 2", "Theorem 2 (31): the gain must satisfy (17) and be below ||e0|| / ||m||. The values list where "
     "this stated condition and the exact set of gains with dV(0) < 0 disagree."),
    ("exact reaching condition", "The exact decrease condition (26)-(28): the predicted squared error of trial 1 "
     "must be smaller than that of trial 0 (dV(0) < 0) for the gains used."),
    ("observer error recursion", "Consistency of the recorded observer data with the observer recursion (9): the "
     "estimation error must stay below the bound that recursion implies. A failure means the data do not come "
     "from the observer with these gains."),
    ("intermediate bound", "The bound printed inside the proof of Lemma 1, applied trial by trial to the measured "
     "observer error. It can fail on correct data because of slips in the printed proof (see the detail)."),
    ("Lemma 1 bound", "Lemma 1 (12): every element of the observer estimation error stays below "
     "beta/(1 - |mu_j|). The paper drops the transient term, so the bound may fail in early trials and hold "
     "afterwards; beta is measured from the data."),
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


def _problem_solution(problem: PredictedRmsProblem, solution: ProblemSolution | None) -> ProblemSolution:
    return problem.solve() if solution is None else solution


def figure_objective(
    problem: PredictedRmsProblem,
    gamma_used: float | None = None,
    l_used: float | None = None,
    solution: ProblemSolution | None = None,
    n_grid: int = 161,
) -> Figure:
    """Predicted mean-square error J with the closed-form and CasADi optima.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem (its phase mode decides the law's gamma coefficient).
    gamma_used, l_used : float, optional
        Gains used by the campaign, marked when given.
    solution : ProblemSolution, optional
        ``problem.solve()``; computed when not given.
    n_grid : int, optional
        Grid points per axis.

    Returns
    -------
    Figure
        Two-gain case: filled contours of ``J(gamma, l)`` with the paper's closed form
        (32) as printed ``(gamma*, Pi2/Pi)``, the law-consistent closed form
        ``(gamma*, -Pi2/Pi)``, the exact CasADi optimum, the ipopt optimum and the
        gains used. One-gain case (``theta_hat0 = 0``): the curve ``J(gamma)`` with
        the same points on it.
    """
    sol = _problem_solution(problem, solution)
    cf = closed_form_gains(problem.H, problem.e0, problem.theta_hat0, problem.alpha, shape=problem.shape)
    fig, (ax,) = _new_figure((6.4, 5.6))
    gpts = [0.0, cf.gamma, sol.gamma, sol.nlp_gamma, gamma_used]
    if problem.one_gain:
        g = np.linspace(*_span(gpts, pad=0.35), n_grid)
        grid = j_grid(problem, g)
        ax.plot(g, grid.J[0], color="black", linewidth=1.5, label="J(γ)")
        pts = [
            ("closed form (38)-(39): γ = −a'c/a'a", cf.gamma, None, _C_PAPER, "X", 90),
            ("CasADi exact optimum", sol.gamma, None, _C_EXACT, "o", 230),
            ("CasADi NLP (ipopt)", sol.nlp_gamma, None, _C_NLP, "+", 260),
        ]
        if _finite(gamma_used):
            pts.append(("gain used", float(gamma_used), None, _C_USED, "s", 420))
        for label, gx, _lx, color, marker, size in pts:
            if _finite(gx):
                jv = problem.objective(gx)
                _marker(ax, gx, jv, color, marker, size, f"{label}: γ={gx:.4g}, J={jv:.3g}")
        ax.set_xlabel("γ")
        ax.set_ylabel("J = ‖ê₁‖² / N")
        ax.set_title("Predicted mean-square error of trial 1 (one gain, θ̂₀ = 0)")
    else:
        lpts = [0.0, cf.l_paper, cf.l_law, sol.l, sol.nlp_l, l_used]
        g = np.linspace(*_span(gpts, pad=0.35), n_grid)
        lv = np.linspace(*_span(lpts, pad=0.3), n_grid)
        grid = j_grid(problem, g, lv)
        jmin = float(min(np.min(grid.J), sol.J))
        jmax = float(np.max(grid.J))
        levels = jmin + (jmax - jmin) * np.linspace(0.0, 1.0, 16) ** 2
        levels = np.unique(levels)
        cs = ax.contourf(grid.gamma, grid.l, grid.J, levels=levels, cmap="Blues_r", alpha=0.85)
        ax.contour(grid.gamma, grid.l, grid.J, levels=levels, colors="k", linewidths=0.4, alpha=0.5)
        fig.colorbar(cs, ax=ax, label="J(γ, l) = ‖ê₁‖² / N")
        pts = [
            ("paper (32) as printed: (γ*, Π₂/Π)", cf.gamma, cf.l_paper, _C_PAPER, "X", 120),
            ("(32) with law sign: (γ*, −Π₂/Π)", cf.gamma, cf.l_law, _C_LAW_CF, "D", 50),
            ("CasADi exact optimum", sol.gamma, sol.l, _C_EXACT, "o", 230),
            ("CasADi NLP (ipopt)", sol.nlp_gamma, sol.nlp_l, _C_NLP, "+", 260),
        ]
        if _finite(gamma_used) and _finite(l_used):
            pts.append(("gains used", float(gamma_used), float(l_used), _C_USED, "s", 420))
        for label, gx, lx, color, marker, size in pts:
            if _finite(gx) and _finite(lx):
                jv = problem.objective(gx, lx)
                _marker(ax, gx, lx, color, marker, size, f"{label}: γ={gx:.4g}, l={lx:.4g}, J={jv:.3g}")
        ax.set_xlabel("γ")
        ax.set_ylabel("l")
        ax.set_title("Predicted mean-square error of trial 1, J(γ, l)")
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
    bound, _m = theorem2_bound(problem.H, problem.e0, problem.alpha)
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


def figure_spectral(H: ArrayLike, gamma_used: float | None = None, n_grid: int = 241) -> Figure:
    """Spectral radius and 2-norm of ``I - gamma H`` against ``gamma``.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.
    gamma_used : float, optional
        Learning gain used, marked when given.
    n_grid : int, optional
        Points on the gamma axis.

    Returns
    -------
    Figure
        ``rho(I - gamma H)`` and ``||I - gamma H||_2`` with the line 1, the Theorem 1
        interval (17) shaded (dead-beat gain ``1/h0``, excluded by the strict
        ``0 < rho``, dotted) and the set where ``||I - gamma H||_2 < 1`` as a bar.
    """
    t1 = theorem1_interval(H)
    ni = norm_interval(H)
    pts = [0.0, gamma_used] + ([t1.lo, t1.hi] if not t1.empty else [])
    if t1.empty:
        d0 = abs(float(np.asarray(H, dtype=float)[0, 0])) or 1.0
        pts += [-2.0 / d0, 2.0 / d0]
    lo, hi = _span(pts, pad=0.2)
    g = np.linspace(lo, hi, n_grid)
    curves = spectral_curves(H, g)
    fig, (ax,) = _new_figure()
    ax.plot(g, curves.series["rho"], color=_C_EXACT, linewidth=1.6, label="ρ(I − γH)")
    ax.plot(g, curves.series["norm2"], color=_C_NLP, linewidth=1.6, label="‖I − γH‖₂")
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
        of the error to each bound (the printed (12), the proof's intermediate bound,
        the bound implied by the observer recursion), with the line 1 above which a
        bound is violated.
    """
    th = np.atleast_2d(np.asarray(theta, dtype=float))
    tk = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    r = lemma1_ratios(th, tk, K)
    mu = np.abs(1.0 - as_gain_vector(K, th.shape[1]))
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
                              ("proof's intermediate bound", r.intermediate, _C_LAW_CF),
                              ("observer recursion bound", r.recursion, _C_EXACT)):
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
_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1180px;
color:#1b1b1b;line-height:1.4;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}
.banner{font-size:1.3em;font-weight:bold;padding:.6em 1em;border-radius:6px;margin:1em 0;color:#fff}
.banner.pass{background:#1e7b34}.banner.fail{background:#b3261e}
.banner small{display:block;font-size:.65em;font-weight:normal}
.warn{background:#fff4ce;border-left:5px solid #c99a00;padding:.6em 1em;margin:1em 0}
table{border-collapse:collapse;width:100%;font-size:.88em}
th,td{border:1px solid #d0d0d0;padding:.3em .5em;vertical-align:top;text-align:left}
th{background:#f1f3f5}
table.inputs{width:auto}table.inputs th{width:14em}
tr.fail td{background:#fdecea}tr.fail td.status{background:#b3261e;color:#fff;font-weight:bold}
tr.pass td.status{background:#1e7b34;color:#fff;font-weight:bold}
tr.paper td{background:#fff4ce}tr.paper td.status{background:#b36b00;color:#fff;font-weight:bold}
.tag{display:inline-block;font-size:.75em;padding:0 .4em;border-radius:3px;background:#b36b00;color:#fff;
margin-left:.3em}
code,.mono{font-family:ui-monospace,'SFMono-Regular',Menlo,Consolas,monospace;font-size:.92em}
.values{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.85em;white-space:normal}
.values div{margin:0}
figure{margin:1em 0;text-align:center}figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.88em;color:#444;text-align:left;max-width:52em;margin:.4em auto}
.grid{display:grid;grid-template-columns:repeat(auto-fit,minmax(520px,1fr));gap:1em}
dt{font-weight:bold;margin-top:.6em}dd{margin-left:1.5em}
details pre{font-size:.78em;background:#f6f8fa;padding:.8em;overflow:auto;max-height:30em}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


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


def _check_row(index: int, check: Check) -> str:
    paper = (not check.passed) and check.name == PAPER_L_SIGN_CHECK
    cls = "paper" if paper else ("pass" if check.passed else "fail")
    status = "PASS" if check.passed else "FAIL"
    tag = '<span class="tag">paper discrepancy</span>' if paper else ""
    values = "".join(f"<div>{_e(k)} = {_e(_fmt_value(v))}</div>" for k, v in check.values.items())
    return (
        f'<tr class="{cls}" data-check="{_e(check.name)}"><td>{index}</td><td>{_e(check.name)}{tag}</td>'
        f"<td>{_e(check.equation)}</td><td class=\"status\">{status}</td><td>{_e(_num(check.tolerance))}</td>"
        f'<td class="values">{values}</td><td>{_e(check.detail)}</td></tr>'
    )


def _img(fig: Figure, alt: str, caption: str) -> str:
    data = base64.b64encode(figure_png(fig)).decode("ascii")
    return (f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _k_summary(k: Sequence[float]) -> str:
    kv = np.asarray(k, dtype=float)
    if kv.size and np.all(kv == kv[0]):
        return f"k_i = {_num(float(kv[0]))} for all {kv.size} samples (|1 − k_i| = {_num(abs(1 - float(kv[0])))})"
    mu = float(np.abs(1 - kv).max())
    return f"k_i in [{_num(float(kv.min()))}, {_num(float(kv.max()))}], max |1 − k_i| = {_num(mu)}"


def _consistency(certificate: Certificate, problem: PredictedRmsProblem, alpha: float, rho: float | None,
                 gamma_used: float, l_used: float | None, theta: ArrayLike | None,
                 theta_hat: ArrayLike | None) -> list[str]:
    """Differences between the report's arguments and the certificate's inputs."""
    inp = certificate.inputs
    mine = {"H": array_sha256(problem.H), "e0": array_sha256(problem.e0), "K": array_sha256(problem.K),
            "z0": array_sha256(problem.z0)}
    if theta is not None and theta_hat is not None:
        mine["theta"] = array_sha256(np.asarray(theta, dtype=float))
        mine["theta_hat"] = array_sha256(np.asarray(theta_hat, dtype=float))
    problems = [f"hash of {k} differs from the certificate" for k, h in mine.items()
                if inp.hashes.get(k) != h]
    for key in ("theta", "theta_hat"):
        if key in inp.hashes and key not in mine:
            problems.append(f"the certificate has {key} but none was passed to the report")

    def differ(a: float | None, b: float | None) -> bool:
        if a is None or b is None:
            return (a is None) != (b is None)
        return not math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)

    if differ(alpha, inp.alpha):
        problems.append(f"alpha = {alpha!r} but the certificate has {inp.alpha!r}")
    if differ(rho, inp.rho):
        problems.append(f"rho = {rho!r} but the certificate has {inp.rho!r}")
    if differ(gamma_used, inp.gamma_used):
        problems.append(f"gamma_used = {gamma_used!r} but the certificate has {inp.gamma_used!r}")
    if not problem.one_gain and differ(l_used, inp.l_used):
        problems.append(f"l_used = {l_used!r} but the certificate has {inp.l_used!r}")
    return problems


def render_report(
    certificate: Certificate,
    H: ArrayLike,
    e0: ArrayLike,
    K: ArrayLike,
    z0: ArrayLike,
    alpha: float,
    rho: float | None,
    gamma_used: float,
    l_used: float | None,
    theta: ArrayLike | None = None,
    theta_hat: ArrayLike | None = None,
    title: str = DEFAULT_TITLE,
) -> str:
    """Render a certificate as one self-contained HTML page.

    The page has inline CSS, figures as inline base64 PNG and no links or scripts.
    The arrays must be the ones the certificate was computed from (checked by hash);
    they are only used to draw the figures, every verdict comes from the certificate.

    Parameters
    ----------
    certificate : Certificate
        Output of :func:`optim.verify` (or :meth:`Certificate.from_json`).
    H, e0, K, z0 : array_like
        Lifted matrix, trial-0 error, observer gains and observer initial state.
    alpha : float
        Exponent of ``sig_alpha``.
    rho : float or None
        Boundary-layer size.
    gamma_used, l_used : float or None
        Certified gains (``l_used`` is ignored in the one-gain case).
    theta, theta_hat : array_like, optional
        Campaign disturbance differences and observer estimates ``(trials, N)``;
        add the Lemma 1 figure.
    title : str, optional
        Page title.

    Returns
    -------
    str
        The HTML document.

    Raises
    ------
    ValueError
        If the arrays or parameters differ from those recorded in the certificate.
    """
    inp = certificate.inputs
    problem = PredictedRmsProblem(H, e0, K, z0, alpha, rho=rho, mode=inp.mode)  # type: ignore[arg-type]
    mismatch = _consistency(certificate, problem, alpha, rho, gamma_used, l_used, theta, theta_hat)
    if mismatch:
        raise ValueError("report data do not match the certificate: " + "; ".join(mismatch))
    sol = problem.solve()
    cf = closed_form_gains(problem.H, problem.e0, problem.theta_hat0, problem.alpha, shape=problem.shape)
    l_eff = None if problem.one_gain else l_used

    checks = certificate.checks
    failures = certificate.failures()
    passed = certificate.passed
    paper_fail = [c for c in failures if c.name == PAPER_L_SIGN_CHECK]
    verdict = "PASS" if passed else "FAIL"
    sub = f"{len(checks) - len(failures)} of {len(checks)} checks passed"
    if paper_fail:
        sub += ("; one failure is the known sign discrepancy of the printed l* in (32) "
                "(a finding about the paper, see the note below the table)")
        if len(failures) == 1:
            sub += "; every other check passed"

    parts: list[str] = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f"<p>Scenario: <b>{_e(inp.scenario or '(unnamed)')}</b></p>",
        f'<div class="banner {verdict.lower()}" id="verdict" data-passed="{str(passed).lower()}">'
        f"{verdict}<small>{_e(sub)}</small></div>",
    ]

    # ---- inputs
    z = inp.z0
    mode_text = {"reaching": "reaching law (14) at every sample (as Theorem 3 assumes)",
                 "boundary_layer": "per-sample switch (13): sliding law (15) where |e0| < rho"}.get(inp.mode, inp.mode)
    rows = [
        ("N (trial length)", str(inp.N)),
        ("alpha (q = 1 − alpha)", f"{_num(inp.alpha)} (q = {_num(1.0 - inp.alpha)})"),
        ("rho (boundary layer)", "none" if inp.rho is None else _num(inp.rho)),
        ("phase mode", f"{inp.mode}: {mode_text}"
         + (f"; {int(problem.sliding.sum())} of {inp.N} samples in the boundary layer"
            if inp.mode == "boundary_layer" else "")),
        ("observer gains K", _k_summary(inp.K)),
        ("observer initial state z0", f"‖z0‖ = {_num(z.get('norm'))}, min {_num(z.get('min'))}, "
         f"max {_num(z.get('max'))}; z0 = K e0 (θ̂0 = 0, one gain): {_num(bool(z.get('equals_K_e0')))}"),
        ("‖e0‖₂, ‖θ̂0‖₂", f"{_num(float(np.linalg.norm(problem.e0)))}, "
         f"{_num(float(np.linalg.norm(problem.theta_hat0)))}"),
        ("gains used", f"γ = {_num(inp.gamma_used)}"
         + ("" if inp.l_used is None else f", l = {_num(inp.l_used)}")),
        ("exact optimum (CasADi)", f"γ* = {_num(sol.gamma)}"
         + ("" if sol.one_gain else f", l* = {_num(sol.l)}") + f", J = {_num(sol.J)}, RMS = {_num(sol.rms)}"),
        ("paper closed form (32)", f"γ* = {_num(cf.gamma)}"
         + ("" if cf.one_gain else f", l* = Π2/Π = {_num(cf.l_paper)} as printed")),
        ("library versions", ", ".join(f"{k} {v}" for k, v in sorted(inp.versions.items()))),
    ]
    parts.append("<h2>Inputs</h2><table class=\"inputs\">")
    parts += [f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows]
    parts.append("</table><h3>Input hashes (SHA-256)</h3><table class=\"inputs\">")
    parts += [f"<tr><th>{_e(k)}</th><td><code>{_e(v)}</code></td></tr>" for k, v in sorted(inp.hashes.items())]
    parts.append("</table>")

    # ---- checks
    order = sorted(range(len(checks)), key=lambda i: (checks[i].passed, i))
    parts.append("<h2>Checks</h2>")
    parts.append(f"<p>{len(failures)} failing check(s) are listed first; # is the order in which the "
                 "checks ran. Tolerances are relative unless the detail says otherwise (0 for strict "
                 "inequalities).</p>")
    parts.append('<table class="checks"><thead><tr><th>#</th><th>check</th><th>equation</th><th>result</th>'
                 "<th>tolerance</th><th>key values</th><th>detail</th></tr></thead><tbody>")
    parts += [_check_row(i + 1, checks[i]) for i in order]
    parts.append("</tbody></table>")
    parts.append(
        '<p class="warn"><b>Note on the paper l* sign check.</b> '
        + _e("A failing \"paper l* vs law-consistent l*\" check is an honest discrepancy with the formula (32) "
             "as printed, not a tool error: the printed l* = Π2/Π has the opposite sign to the minimiser of "
             "the error produced by the learning law (34), because the proof of Theorem 3 writes +l H θ̂0 "
             "where the law has −l H θ̂0. The tool certifies the law-consistent l* = −Π2/Π (γ* is unaffected).")
        + "</p>"
    )

    # ---- figures
    parts.append("<h2>Figures</h2><div class=\"grid\">")
    if problem.one_gain:
        cap1 = ("Figure 1. Predicted mean-square error of trial 1, J(γ) = ‖ê1‖²/N, in the one-gain case "
                "(θ̂0 = 0, no disturbance gain). Marked: the closed form γ* = −a'c/a'a, CasADi's exact "
                "optimum (hollow circle), ipopt's optimum (cross) and the gain used.")
    else:
        cap1 = ("Figure 1. Contours of the predicted mean-square error of trial 1, J(γ, l) = ‖ê1‖²/N. "
                "Marked: the paper's closed form (32) as printed (γ*, Π2/Π), the closed form with the "
                "law's sign (γ*, −Π2/Π), CasADi's exact optimum (hollow circle), ipopt's optimum (cross) "
                "and the gains used. The printed point lies off the minimum when the sign check fails.")
    parts.append(_img(figure_objective(problem, inp.gamma_used, l_eff, sol), "J contours", cap1))
    parts.append(_img(
        figure_delta_v(problem, inp.gamma_used, l_eff), "Delta V(0) against gamma",
        "Figure 2. Predicted decrease ΔV(0) = ‖ê1‖² − ‖e0‖² against γ"
        + ("" if problem.one_gain else " with l held at the value used")
        + ". Green: the exact set where ΔV(0) < 0. Hatched: the set Theorem 2 admits (Theorem 1 interval and "
          "γ < ‖e0‖/‖m‖, dashed red line, m = H Tanh(|e0|^q) Sig^α(e0)). Where hatching lies outside the "
          "green band, Theorem 2 admits gains that do not decrease the error.",
    ))
    parts.append(_img(
        figure_spectral(problem.H, inp.gamma_used), "spectral radius against gamma",
        "Figure 3. Spectral radius ρ(I − γH) (Theorem 1, (17)) and 2-norm ‖I − γH‖₂ (needed for the bound "
        "(19) to be finite) against γ. Green: the Theorem 1 interval; the orange bar at the bottom marks "
        "where the norm is below 1; the dashed line is 1; the red line is the gain used.",
    ))
    if theta is not None and theta_hat is not None:
        parts.append(_img(
            figure_lemma1(theta, theta_hat, problem.K), "observer error against iteration",
            "Figure 4. Observer estimation error θ̃k = θk − θ̂k (worst sample j) against iteration k with "
            "Lemma 1's bound β/(1 − |μj|), β measured from the data (top), and the worst ratio of the error "
            "to each bound (bottom): above 1 the bound is violated on that trial.",
        ))
    parts.append("</div>")

    # ---- explanations
    parts.append("<h2>What each check means</h2><dl>")
    seen: set[str] = set()
    for c in checks:
        text = next((t for key, t in _EXPLANATIONS if key in c.name), None)
        key = text or c.name
        if key in seen:
            continue
        seen.add(key)
        label = c.name
        if "closed form vs exact" in c.name:
            label = "γ, l, J: closed form vs exact stationarity"
        elif "NLP (ipopt)" in c.name:
            label = "γ, l, J: NLP (ipopt) vs exact stationarity"
        parts.append(f"<dt>{_e(label)} {_e(c.equation)}</dt>"
                     f"<dd>{_e(text or 'No explanation recorded for this check; see its detail column.')}</dd>")
    parts.append("</dl>")
    parts.append(
        "<p>" + _e("Notation: e0 is the trial-0 tracking error, H the lifted plant matrix (Markov parameters), "
                   "θ̂0 = K e0 − z0 the observer's first disturbance estimate, ê1 = e0 − H Δu0 + θ̂0 the "
                   "predicted error of trial 1 (34), J = ‖ê1‖²/N the predicted mean-square error that "
                   "Theorem 3 minimises over γ and l.") + "</p>"
    )
    parts.append("<h2>Certificate (JSON)</h2><details><summary>show the full certificate</summary>"
                 f"<pre>{_e(certificate.to_json())}</pre></details>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(path: str | os.PathLike[str], html: str) -> Path:
    """Write an HTML report atomically.

    The text goes to a temporary file in the destination folder, which then replaces
    ``path`` (:func:`fmus.atomic.write_text_atomic`); readers never see a partial report.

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
