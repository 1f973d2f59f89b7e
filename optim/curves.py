"""Curves for the verification report (no plotting here): J(gamma, l), DeltaV(0), rho and ||I - gamma H||_2.

Notation (lifted SISO, see :mod:`optim.problem`): ``s`` is the per-sample
coefficient of ``gamma`` in the update (reaching term ``tanh(|e|^q) sig^a(e)`` or
``e`` in the boundary layer), ``a = -H s``, ``b = H theta_hat0``,
``c = e0 + theta_hat0``.  The law (34) gives ``e1_hat = gamma a - l b + c``; the
proof of Theorem 3 writes ``Phi = gamma a + l b + c``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from optim.problem import (
    PredictedRmsProblem,
    validate_lifted_matrix,
)


# ---------------------------------------------------------------- curves
@dataclass(frozen=True)
class JGrid:
    """Objective on a gain grid: ``J[i, j] = J(gamma[j], l[i])``."""

    gamma: NDArray[np.float64]
    l: NDArray[np.float64]  # noqa: E741
    J: NDArray[np.float64]


@dataclass(frozen=True)
class Curves:
    """Curves over a gain axis ``x`` (``series`` name -> values)."""

    x: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    xlabel: str = "gamma"


def j_grid(problem: PredictedRmsProblem, gammas: ArrayLike, ls: ArrayLike | None = None) -> JGrid:
    """Evaluate ``J`` on a ``(gamma, l)`` grid using the exact quadratic.

    ``J`` is quadratic, so ``J(x) = J(0) + g(0)'x + x'Hx/2`` with the symbolic
    gradient and Hessian; this is exact, not an approximation.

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
        Grid of values.
    """
    g = np.asarray(gammas, dtype=float)
    lv = np.array([0.0]) if (problem.one_gain or ls is None) else np.asarray(ls, dtype=float)
    at0 = problem.evaluate(0.0, 0.0)
    J0, g0, Hs = at0["J"], at0["grad"], at0["hess"]
    G, L = np.meshgrid(g, lv)
    if problem.one_gain:
        J = J0 + g0[0] * G + 0.5 * Hs[0, 0] * G**2
    else:
        J = (J0 + g0[0] * G + g0[1] * L
             + 0.5 * (Hs[0, 0] * G**2 + 2 * Hs[0, 1] * G * L + Hs[1, 1] * L**2))
    return JGrid(g, lv, J)


def delta_v_curve(problem: PredictedRmsProblem, gammas: ArrayLike, l: float | None) -> Curves:  # noqa: E741
    """``dV(0) = ||e1_hat||^2 - ||e0||^2`` versus ``gamma`` for fixed ``l``.

    Parameters
    ----------
    problem : PredictedRmsProblem
        Symbolic problem.
    gammas : array_like
        Gamma axis.
    l : float or None
        Fixed disturbance gain.

    Returns
    -------
    Curves
        Series ``"dV0"``.
    """
    g = np.asarray(gammas, dtype=float)
    A, B, C = problem.delta_v_coefficients(l)
    return Curves(g, {"dV0": A * g**2 + B * g + C})


def spectral_curves(H: ArrayLike, gammas: ArrayLike) -> Curves:
    """``rho(I - gamma H)`` (exact and eigvals) and ``||I - gamma H||_2`` vs ``gamma``.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular matrix.
    gammas : array_like
        Gamma axis.

    Returns
    -------
    Curves
        Series ``"rho"`` (from the diagonal), ``"rho_eigvals"`` and ``"norm2"``.
    """
    Hm = validate_lifted_matrix(H)
    d = np.diag(Hm)
    g = np.asarray(gammas, dtype=float)
    eye = np.eye(Hm.shape[0])
    rho = np.array([np.max(np.abs(1.0 - x * d)) for x in g])
    rho_e = np.array([np.max(np.abs(np.linalg.eigvals(eye - x * Hm))) for x in g])
    nrm = np.array([np.linalg.norm(eye - x * Hm, 2) for x in g])
    return Curves(g, {"rho": rho, "rho_eigvals": rho_e, "norm2": nrm})
