"""Curves for the verification report (no plotting here): J(gamma, l), DeltaV(0), rho, ||I - gamma H||_2, ||A^k||.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smcilc.optim.powers import norm2
from smcilc.optim.problem import PredictedRmsProblem, validate_lifted_matrix
from smcilc.optim.structured import ConvolutionPowers, is_structured

__all__ = ["Curves", "JGrid", "delta_v_curve", "j_grid", "matrix_power_norms", "power_norms", "spectral_curves"]


@dataclass(frozen=True)
class JGrid:
    """Objective on a gain grid: ``J[i, j] = J(gamma[j], l[i])``."""

    gamma: NDArray[np.float64]
    l: NDArray[np.float64]  # noqa: E741
    J: NDArray[np.float64]


@dataclass(frozen=True)
class Curves:
    """Curves over an axis ``x`` (``series`` name -> values)."""

    x: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    xlabel: str = "gamma"


def j_grid(problem: PredictedRmsProblem, gammas: ArrayLike, ls: ArrayLike | None = None) -> JGrid:
    """Evaluate ``J`` on a ``(gamma, l)`` grid with the exact quadratic.

    ``J`` is quadratic, so ``J(x) = J(0) + g(0)'x + x'Hx/2`` with the symbolic gradient and
    Hessian at 0; this is exact, not an approximation.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gammas : array_like
        Gamma axis.
    ls : array_like, optional
        l axis (ignored, set to ``[0]``, in the one-gain case).

    Returns
    -------
    JGrid
    """
    g = np.asarray(gammas, dtype=float)
    lv = np.array([0.0]) if (problem.one_gain or ls is None) else np.asarray(ls, dtype=float)
    at0 = problem.evaluate(0.0, 0.0)
    J0, g0, Hs = at0["J"], at0["grad"], at0["hess"]
    G, L = np.meshgrid(g, lv)
    if problem.one_gain:
        J = J0 + g0[0] * G + 0.5 * Hs[0, 0] * G**2
    else:
        J = J0 + g0[0] * G + g0[1] * L + 0.5 * (Hs[0, 0] * G**2 + 2 * Hs[0, 1] * G * L + Hs[1, 1] * L**2)
    return JGrid(g, lv, J)


def delta_v_curve(problem: PredictedRmsProblem, gammas: ArrayLike, l: float | None) -> Curves:  # noqa: E741
    """``dV(0) = ||e1_hat||^2 - ||e0||^2`` versus ``gamma`` for fixed ``l`` (series ``"dV0"``)."""
    g = np.asarray(gammas, dtype=float)
    A, B, C = problem.delta_v_coefficients(l)
    return Curves(g, {"dV0": A * g**2 + B * g + C})


def spectral_curves(H: ArrayLike, gammas: ArrayLike) -> Curves:
    """``rho(I - gamma D)`` from the diagonal and ``||I - gamma H||_2`` versus ``gamma``.

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gammas : array_like
        Gamma axis.

    Returns
    -------
    Curves
        Series ``"rho"`` and ``"norm2"``; for ``H`` given by its Markov parameters ``"norm2"`` is the
        frequency-domain upper bound ``sup_w |1 - gamma G(e^jw)|`` (no N x N matrix is formed).
    """
    if is_structured(H):
        g = np.asarray(gammas, dtype=float)
        h = np.asarray(H.markov)
        G = np.fft.rfft(h, int(2 ** max(12, np.ceil(np.log2(16 * h.size)))))
        rho = np.abs(1.0 - g * h[0])
        return Curves(g, {"rho": rho, "norm2": np.array([float(np.max(np.abs(1.0 - x * G))) for x in g])})
    Hm = validate_lifted_matrix(H)
    d = np.diag(Hm)
    g = np.asarray(gammas, dtype=float)
    eye = np.eye(Hm.shape[0])
    rho = np.array([np.max(np.abs(1.0 - x * d)) for x in g])
    nrm = np.array([norm2(eye - x * Hm) for x in g])
    return Curves(g, {"rho": rho, "norm2": nrm})


def power_norms(H: ArrayLike, gamma: float, trials: int) -> Curves:
    """``||(I - gamma H)^k||_2`` for ``k = 1..trials`` (series ``"norm"``; ``inf`` past overflow).

    Parameters
    ----------
    H : array_like
        Lifted matrix.
    gamma : float
        Learning gain.
    trials : int
        Last ``k``.

    Returns
    -------
    Curves
        ``x`` = k.  For ``H`` given by its Markov parameters the values are the upper bounds of
        :class:`smcilc.optim.structured.ConvolutionPowers`, at every ``k`` up to 64 and on a log-spaced
        set of ``k`` beyond.
    """
    if is_structured(H):
        a = -gamma * np.asarray(H.markov)
        a[0] += 1.0
        powers = ConvolutionPowers(a)
        ks = np.unique(np.r_[np.arange(1, min(trials, 64) + 1),
                             np.geomspace(min(trials, 64), max(trials, 1), 64).astype(int)])
        logs = [powers.log_bound(int(k)) for k in ks]
        return Curves(ks.astype(float), {"norm": np.exp(np.array([np.inf if v is None else v for v in logs]))},
                      xlabel="trial k")
    Hm = validate_lifted_matrix(H)
    return matrix_power_norms(np.eye(Hm.shape[0]) - gamma * Hm, trials)


def matrix_power_norms(A: ArrayLike, trials: int) -> Curves:
    """``||A^k||_2`` for ``k = 1..trials`` of a square matrix (series ``"norm"``; log-scaled, no overflow).

    Parameters
    ----------
    A : array_like
        A law's trial map.
    trials : int
        Last ``k``.

    Returns
    -------
    Curves
        ``x`` = k.
    """
    A = np.asarray(A, dtype=float)
    k = np.arange(1, trials + 1)
    logs = []
    M, s = np.eye(A.shape[0]), 0.0
    for _ in k:
        M = M @ A
        n = float(norm2(M))
        if n == 0.0:
            s = -np.inf
        elif np.isfinite(s):
            s, M = s + np.log(n), M / n
        logs.append(s)
    with np.errstate(over="ignore"):
        return Curves(k.astype(float), {"norm": np.exp(np.array(logs))}, xlabel="trial k")
