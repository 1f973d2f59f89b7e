"""ILC laws for real plants: Q-filtered ILC and model-inverse ILC, ``u_{k+1} = Q (u_k + L e_k)``.

Both keep ``u_k`` (:attr:`IlcLaw.u <smcilc.cosim.ilc.laws.IlcLaw.u>`, checkpointed with the law's state) and
return ``du_k = u_{k+1} - u_k``.  Their filters are :class:`~smcilc.cosim.ilc.fir.Fir` records applied exactly
as recorded (direct convolution, FFT above the threshold); their design rules are in
:mod:`smcilc.cosim.ilc.filter_design`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.fir import Fir
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator, as_lifted_operator
from smcilc.cosim.ilc.normal_equations import NormalEquations
from smcilc.cosim.ilc.observer import DisturbanceObserver

__all__ = ["ModelInverseIlc", "QFilterIlc"]


class QFilterIlc(IlcLaw):
    """Q-filtered ILC ``u_{k+1} = Q (u_k + L e_k)`` with finite convolution filters Q and L.

    ``Q`` is typically a zero-phase low-pass (:func:`~smcilc.cosim.ilc.fir.zero_phase_lowpass`), ``L`` a
    gain with a lead (``gamma q^m``) or a truncated model inverse
    (:func:`~smcilc.cosim.ilc.fir.causal_inverse`).  The lifted vectors are aligned on the relative degree
    d (``e(t + d)`` updates ``u(t)``), so ``L = gamma`` at centre 0 is already ``gamma q^d``.

    Parameters
    ----------
    n : int
        Trial length N.
    q_filter, l_filter : Fir
        Q and L.
    design : dict, optional
        How Q and L were designed (recorded in :meth:`parameters`).
    observer, l
        See :class:`~smcilc.cosim.ilc.laws.IlcLaw`.
    """

    name = "qfilter"
    trial_state = ("u",)

    def __init__(self, n: int, q_filter: Fir, l_filter: Fir, design: dict | None = None, *,
                 observer: DisturbanceObserver | None = None,
                 l: float = 0.0) -> None:  # noqa: E741 - the paper's compensation gain
        super().__init__(observer=observer, l=l)
        self.n = int(n)
        self.q_filter, self.l_filter = q_filter, l_filter
        self._q, self._l = q_filter.operator(self.n), l_filter.operator(self.n)
        self.design = dict(design or {})
        self.u = np.zeros(self.n)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        if e.shape != (self.n,):
            raise ValueError(f"e must have length {self.n}, got {e.shape}")
        return self._q.apply(self.u + self._l.apply(e)) - self.u, "linear"

    def _gains(self) -> dict:
        return {"n_samples": self.n, "design": self.design}

    def trial_map(self) -> dict:
        return {"form": "filter", "Q": self.q_filter.to_dict(), "L": self.l_filter.to_dict()}


class ModelInverseIlc(IlcLaw):
    """Model-inverse ILC ``u_{k+1} = Q (u_k + beta (H^T H + eps I)^{-1} H^T e_k)``.

    A regularised inverse of the identified operator with learning rate ``beta``: with ``Q = 1`` the error
    map ``I - beta H H^T (H H^T + eps I)^{-1}`` is symmetric with eigenvalues ``1 - beta s^2 / (s^2 + eps)``
    over the singular values ``s`` of H, monotone for ``0 < beta < 2``.  The normal equations are solved by
    :class:`~smcilc.cosim.ilc.normal_equations.NormalEquations` (Cholesky, or CG with FFT products).

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
    learning_rate : float
        ``0 < beta < 2``.
    regularisation : float
        ``eps > 0`` (absolute, in the units of ``H^T H``).
    q_filter : Fir, optional
        Q (default 1).
    design : dict, optional
        How the law was designed (recorded in :meth:`parameters`).
    solver : {"auto", "cholesky", "cg"}
    observer, l
        See :class:`~smcilc.cosim.ilc.laws.IlcLaw`.
    """

    name = "model_inverse"
    trial_state = ("u", "cg_iterations")

    def __init__(self, H: LiftedOperator | ArrayLike, learning_rate: float, regularisation: float,
                 q_filter: Fir | None = None, design: dict | None = None, *, solver: str = "auto",
                 observer: DisturbanceObserver | None = None,
                 l: float = 0.0) -> None:  # noqa: E741 - the paper's compensation gain
        super().__init__(observer=observer, l=l)
        h = as_lifted_operator(H)
        if not (math.isfinite(float(learning_rate)) and 0.0 < float(learning_rate) < 2.0):
            raise ValueError(f"learning_rate must satisfy 0 < beta < 2, got {learning_rate}")
        if not (math.isfinite(float(regularisation)) and float(regularisation) > 0.0):
            raise ValueError(f"regularisation must be a finite number > 0, got {regularisation}")
        self.learning_rate, self.regularisation = float(learning_rate), float(regularisation)
        self.n = h.n
        self._H = h
        self.q_filter = q_filter or Fir.identity()
        self._q = self.q_filter.operator(h.n)
        self._equations = NormalEquations(h, 1.0, self.regularisation, solver, "model-inverse ILC")
        self.solver = self._equations.solver
        self.design = dict(design or {})
        self.cg_iterations: list[int] = []
        self.u = np.zeros(h.n)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        if e.shape != (self.n,):
            raise ValueError(f"e must have length {self.n}, got {e.shape}")
        x, iterations = self._equations.solve(self._H.rmatvec(e))
        if self.solver == "cg":
            self.cg_iterations.append(iterations)
        step = self.learning_rate * x
        if self.q_filter.is_identity:
            return step, "linear"
        return self._q.apply(self.u + step) - self.u, "linear"

    def _gains(self) -> dict:
        out = {"learning_rate": self.learning_rate, "regularisation": self.regularisation, "n_samples": self.n,
               "solver": self.solver, "design": self.design}
        if self.solver == "cg":
            out["cg_max_iterations"] = max(self.cg_iterations, default=0)
        return out

    def trial_map(self) -> dict:
        return {"form": "model_inverse", "learning_rate": self.learning_rate, "regularisation": self.regularisation,
                "Q": self.q_filter.to_dict()}
