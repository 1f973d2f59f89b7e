"""ILC update laws in lifted form: ``u_{k+1} = u_k + du_k``.

Every law implements :class:`IlcLaw`: :meth:`IlcLaw.update` is called once per trial
``k`` with ``e_k = y_d - y_k`` and returns an :class:`Update` holding ``du_k``.
A law may carry a :class:`~smcilc.cosim.ilc.observer.DisturbanceObserver` and a compensation gain
``l``; then ``theta_hat_k = observer.estimate(e_k)``, ``du_k += l theta_hat_k`` and
``observer.advance(du_k)`` (paper eqs. (9), (14)-(16)).

Every law records in :meth:`IlcLaw.parameters` its ``trial_map``: the trial-to-trial update in a form anyone
can rebuild without this code (``{"form": "filter", "Q": ..., "L": ...}`` for ``u_{k+1} = Q (u_k + L e_k)``,
``"model_inverse"``, ``"norm_optimal"``; the nonlinear laws record their linear phase with
``"nonlinear": true``).  The Q-filtered and model-inverse laws are in :mod:`smcilc.cosim.ilc.filtered_laws`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.gains import (
    Direction,
    armstrong_direction,
    check_alpha,
    p_direction,
    smc_direction,
)
from smcilc.cosim.ilc.lifted import LiftedOperator, as_lifted_operator, energy
from smcilc.cosim.ilc.normal_equations import CG_RTOL, CHOLESKY_MAX_N, NORMAL_SOLVERS, NormalEquations
from smcilc.cosim.ilc.observer import DisturbanceObserver

__all__ = [
    "CHOLESKY_MAX_N",
    "ArmstrongIlc",
    "IlcLaw",
    "NormOptimalIlc",
    "PIlc",
    "SmcIlc",
    "Update",
    "p_type_map",
]

SWITCHING_RULES = ("boundary_layer", "lyapunov")


@dataclass(frozen=True)
class Update:
    """One trial's learning update.

    Attributes
    ----------
    du : numpy.ndarray, shape (N,)
        Input correction ``du_k``; ``u_{k+1} = u_k + du``.
    phase : str
        ``"reaching"``, ``"sliding"``, ``"mixed"`` (SMC with fixed ``rho``, both phases
        present in one trial) or ``"linear"`` for laws without phases.
    theta_hat : numpy.ndarray or None
        Observer estimate ``theta_hat_k`` used, None without observer.
    """

    du: np.ndarray
    phase: str
    theta_hat: np.ndarray | None


class IlcLaw:
    """Base class of the ILC laws.

    Parameters
    ----------
    observer : DisturbanceObserver, optional
        Disturbance observer (paper eq. (9)).
    l : float, default 0.0
        Compensation gain multiplying ``theta_hat_k``; must be 0 without observer.

    Notes
    -----
    Subclasses implement ``_correction(e) -> (du, phase)`` and ``_gains() -> dict``, and name in
    :attr:`trial_state` every attribute that changes from trial to trial.
    A law whose update needs ``u_k`` (Q-filtered, model-inverse, norm-optimal with an input weight) sets
    :attr:`u` to the zero input of trial 0 and names ``"u"`` in :attr:`trial_state`; :meth:`update` then
    keeps ``u_{k+1} = u_k + du_k`` exactly as the campaign does.
    """

    name: str = "ilc"
    #: Attributes that change from trial to trial; :meth:`state` and :meth:`restore` carry them (and the
    #: observer's ``z``) across a checkpoint, so that a resumed campaign continues bit for bit.
    trial_state: tuple[str, ...] = ()
    #: ``u_k``, for the laws whose update needs it (else None).
    u: np.ndarray | None = None
    #: How ``law.kind = "auto"`` chose this law (``{"chosen": kind, "reason": ...}``), else None.
    auto: dict | None = None

    def __init__(
        self,
        *,
        observer: DisturbanceObserver | None = None,
        l: float = 0.0,  # noqa: E741 - the paper's compensation gain
    ) -> None:
        lc = float(l)
        if not math.isfinite(lc):
            raise ValueError(f"compensation gain l must be finite, got {l}")
        if observer is None and lc != 0.0:
            raise ValueError("compensation gain l is non-zero but no observer was given")
        self.observer = observer
        self.l = lc

    def update(self, e: ArrayLike) -> Update:
        """Return the update ``du_k`` for trial ``k`` from its error ``e_k``.

        Parameters
        ----------
        e : array_like, shape (N,)
            Tracking error ``e_k = y_d - y_k`` (samples 1..N).

        Returns
        -------
        Update
        """
        err = np.asarray(e, dtype=float)
        if err.ndim != 1:
            raise ValueError(f"e must be one-dimensional, got shape {err.shape}")
        du, phase = self._correction(err)
        theta_hat = None
        if self.observer is not None:
            theta_hat = self.observer.estimate(err)
            du = du + self.l * theta_hat
            self.observer.advance(du)
        if self.u is not None:
            self.u = self.u + du  # as the campaign adds it: the law's u_k is the campaign's, bit for bit
        return Update(du=du, phase=phase, theta_hat=theta_hat)

    def state(self) -> dict:
        """What changes from trial to trial (numbers, lists, arrays; copies), e.g. for a checkpoint."""
        out = {name: copy.deepcopy(getattr(self, name)) for name in self.trial_state}
        if self.observer is not None:
            out["observer_z"] = self.observer.state()
        return out

    def restore(self, state: dict) -> None:
        """Continue from a :meth:`state` taken between two trials."""
        for name in self.trial_state:
            setattr(self, name, copy.deepcopy(state[name]))
        if self.observer is not None:
            self.observer.restore(state["observer_z"])

    def parameters(self) -> dict:
        """JSON-able dictionary of every gain and parameter of the law."""
        params = {"law": self.name, **self._gains(), "l": self.l}
        params["observer"] = None if self.observer is None else self.observer.parameters()
        params["trial_map"] = self.trial_map()
        if self.auto is not None:
            params["auto"] = dict(self.auto)
        return params

    def trial_map(self) -> dict:
        """The trial-to-trial update as plain data (the ``trial_map`` record of :meth:`parameters`)."""
        raise NotImplementedError

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        raise NotImplementedError

    def _gains(self) -> dict:
        raise NotImplementedError


def p_type_map(gamma: float, nonlinear: bool = False) -> dict:
    """``{"form": "filter", "Q": 1, "L": gamma}``: ``u_{k+1} = u_k + gamma e_k`` (``nonlinear``: a linear phase)."""
    out = {"form": "filter", "Q": {"taps": [1.0], "center": 0}, "L": {"taps": [float(gamma)], "center": 0}}
    if nonlinear:
        out["nonlinear"] = True
    return out


def _finite_gain(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value}")
    return v


class PIlc(IlcLaw):
    """P-type (linear) ILC ``du_k = gamma e_k`` (the paper's LILC).

    ``u(t, k+1) = u(t, k) + k1 e(t+1, k)`` with ``k1 = gamma``.

    Parameters
    ----------
    gamma : float
        Learning gain.
    observer, l
        See :class:`IlcLaw`.
    """

    name = "p"

    def __init__(
        self,
        gamma: float,
        *,
        observer: DisturbanceObserver | None = None,
        l: float = 0.0,  # noqa: E741 - the paper's compensation gain
    ) -> None:
        super().__init__(observer=observer, l=l)
        self.gamma = _finite_gain(gamma, "gamma")
        self.direction: Direction = p_direction()

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        return self.gamma * e, "linear"

    def _gains(self) -> dict:
        return {"gamma": self.gamma}

    def trial_map(self) -> dict:
        return p_type_map(self.gamma)


class ArmstrongIlc(IlcLaw):
    """Fast learning law after Armstrong et al. [3] -- a **reconstruction**.

    ``du_k = gamma Sig^alpha(e_k)``, ``sig^alpha(e) = |e|^alpha sgn(e)``.

    The text of the paper's reference [3] could not be obtained. This law is our
    reconstruction from the paper's description (SMC-like shaping of the error
    vector in the update term), not the published algorithm; results obtained with
    it must be labelled as such.

    Parameters
    ----------
    gamma : float
        Learning gain.
    alpha : float
        Exponent, ``0 < alpha < 1``.
    observer, l
        See :class:`IlcLaw`.
    """

    name = "armstrong"

    def __init__(
        self,
        gamma: float,
        alpha: float,
        *,
        observer: DisturbanceObserver | None = None,
        l: float = 0.0,  # noqa: E741 - the paper's compensation gain
    ) -> None:
        super().__init__(observer=observer, l=l)
        self.gamma = _finite_gain(gamma, "gamma")
        self.alpha = check_alpha(alpha)
        self.direction: Direction = armstrong_direction(self.alpha)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        return self.gamma * self.direction(e), "linear"

    def _gains(self) -> dict:
        return {"gamma": self.gamma, "alpha": self.alpha, "reconstruction": True}

    def trial_map(self) -> dict:
        return p_type_map(self.gamma, nonlinear=True)  # the linear phase gamma e of gamma Sig^alpha(e)


class SmcIlc(IlcLaw):
    """SMC-based ILC of the paper, eqs. (13)-(15), per sample in lifted form.

    Reaching term ``gamma tanh(|e|^q) sig^alpha(e)`` (``q = 1 - alpha``), sliding term
    ``gamma e``; plus ``l theta_hat`` when an observer is attached.

    Parameters
    ----------
    gamma : float
        Learning gain.
    alpha : float
        Exponent, ``0 < alpha < 1``.
    rho : float, optional
        Boundary-layer size (required, > 0, for ``switching="boundary_layer"``; must
        be None for ``"lyapunov"``).
    switching : {"boundary_layer", "lyapunov"}
        ``"boundary_layer"``: per sample, reaching where ``|e_k[i]| >= rho`` and sliding
        where ``|e_k[i]| < rho`` (phase ``"reaching"``, ``"sliding"`` or ``"mixed"``).
        ``"lyapunov"`` (Remark 7): the whole trial is in one phase; see Notes.
    observer, l
        See :class:`IlcLaw`.

    Attributes
    ----------
    delta_v : float
        Last Lyapunov difference ``dV(k-1) = ||e_k||^2 - ||e_{k-1}||^2`` (nan at
        ``k = 0``); updated under both switching rules so a runner can log it.

    Notes
    -----
    Lyapunov switching is our reading of Remark 7: trial 0 is reaching; at trial
    ``k >= 1`` the law knows ``dV(k-1)`` and stays reaching while ``dV < 0``; the first
    time ``dV >= 0`` it switches to sliding and **latches** there for all later trials
    (the paper does not say whether the switch is reversible).
    """

    name = "smc"
    trial_state = ("delta_v", "_last_v", "_latched_sliding")

    def __init__(
        self,
        gamma: float,
        alpha: float,
        rho: float | None = None,
        switching: str = "boundary_layer",
        *,
        observer: DisturbanceObserver | None = None,
        l: float = 0.0,  # noqa: E741 - the paper's compensation gain
    ) -> None:
        super().__init__(observer=observer, l=l)
        self.gamma = _finite_gain(gamma, "gamma")
        self.alpha = check_alpha(alpha)
        if switching not in SWITCHING_RULES:
            raise ValueError(f"switching must be one of {SWITCHING_RULES}, got {switching!r}")
        if switching == "boundary_layer":
            if rho is None or not float(rho) > 0.0 or not math.isfinite(float(rho)):
                raise ValueError(f"rho must be a finite number > 0 for boundary_layer switching, got {rho}")
            rho = float(rho)
        elif rho is not None:
            raise ValueError("rho is not used with switching='lyapunov'; pass rho=None")
        self.rho = rho
        self.switching = switching
        self.direction: Direction = smc_direction(self.alpha)
        self.delta_v = math.nan
        self._last_v: float | None = None
        self._latched_sliding = False

    def _track_lyapunov(self, e: np.ndarray) -> None:
        v = energy(e)
        self.delta_v = math.nan if self._last_v is None else v - self._last_v
        self._last_v = v
        if self.delta_v >= 0.0:  # nan compares False: trial 0 stays reaching
            self._latched_sliding = True

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        self._track_lyapunov(e)
        reaching_du = self.gamma * self.direction(e)
        sliding_du = self.gamma * e
        if self.switching == "lyapunov":
            if self._latched_sliding:
                return sliding_du, "sliding"
            return reaching_du, "reaching"
        outside = np.abs(e) >= self.rho
        if outside.all():
            phase = "reaching"
        elif not outside.any():
            phase = "sliding"
        else:
            phase = "mixed"
        return np.where(outside, reaching_du, sliding_du), phase

    def _gains(self) -> dict:
        return {
            "gamma": self.gamma,
            "alpha": self.alpha,
            "rho": self.rho,
            "switching": self.switching,
        }

    def trial_map(self) -> dict:
        return p_type_map(self.gamma, nonlinear=True)  # the sliding phase gamma e


NORM_OPTIMAL_SOLVERS = NORMAL_SOLVERS


class NormOptimalIlc(IlcLaw):
    """Lifted norm-optimal ILC with error weight ``q``, input-change weight ``r`` and input weight ``s``.

    ``u_{k+1}`` minimises ``q ||e_{k+1}||^2 + r ||u_{k+1} - u_k||^2 + s ||u_{k+1}||^2`` for the nominal
    prediction ``e_{k+1} = e_k - H (u_{k+1} - u_k)``::

        du = (q H^T H + (r + s) I)^{-1} (q H^T e_k - s u_k)

    (``s = 0``: ``du = (H^T Q H + R)^{-1} H^T Q e_k`` with ``Q = q I``, ``R = r I``).  The error map is
    ``e_{k+1} = r (q H H^T + (r + s) I)^{-1} e_k + c``: symmetric, norm below 1, monotone by construction;
    ``s > 0`` trades a converged error floor for robustness.  The normal equations are solved by
    :class:`~smcilc.cosim.ilc.normal_equations.NormalEquations` (Cholesky up to
    :data:`~smcilc.cosim.ilc.normal_equations.CHOLESKY_MAX_N`, else preconditioned CG, O(N log N) per
    iteration for a Toeplitz H).

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Lifted plant matrix.
    q_weight : float
        Error weight ``q > 0``.
    r_weight : float
        Input-change weight ``r > 0``.
    s_weight : float, default 0.0
        Input weight ``s >= 0``.
    solver : {"auto", "cholesky", "cg"}
        ``"auto"``: Cholesky for N <= ``CHOLESKY_MAX_N``, else CG.
    observer, l
        See :class:`IlcLaw`.

    Attributes
    ----------
    cg_iterations : list of int
        CG iterations of each update (empty with Cholesky).
    """

    name = "norm_optimal"
    trial_state = ("cg_iterations",)

    def __init__(
        self,
        H: LiftedOperator | ArrayLike,
        q_weight: float,
        r_weight: float,
        s_weight: float = 0.0,
        *,
        solver: str = "auto",
        observer: DisturbanceObserver | None = None,
        l: float = 0.0,  # noqa: E741 - the paper's compensation gain
    ) -> None:
        super().__init__(observer=observer, l=l)
        h = as_lifted_operator(H)
        for name, value in (("q_weight", q_weight), ("r_weight", r_weight)):
            if not (math.isfinite(float(value)) and float(value) > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not (math.isfinite(float(s_weight)) and float(s_weight) >= 0.0):
            raise ValueError(f"s_weight must be a finite number >= 0, got {s_weight}")
        self.q_weight = float(q_weight)
        self.r_weight = float(r_weight)
        self.s_weight = float(s_weight)
        self.n = h.n
        self.cg_iterations: list[int] = []
        self._H = h
        self._equations = NormalEquations(h, self.q_weight, self.r_weight + self.s_weight, solver,
                                          "norm-optimal ILC")
        self.solver = self._equations.solver
        if self.solver == "cholesky":
            self._gain_rhs = self.q_weight * self._equations.dense.T
        if self.s_weight > 0.0:
            self.u = np.zeros(h.n)
            self.trial_state = ("cg_iterations", "u")

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        if e.shape != (self.n,):
            raise ValueError(f"e must have length {self.n}, got {e.shape}")
        rhs = self._gain_rhs @ e if self.solver == "cholesky" else self.q_weight * self._H.rmatvec(e)
        if self.s_weight > 0.0:
            rhs = rhs - self.s_weight * self.u
        du, iterations = self._equations.solve(rhs)
        if self.solver == "cg":
            self.cg_iterations.append(iterations)
        return du, "linear"

    def _gains(self) -> dict:
        out = {"q_weight": self.q_weight, "r_weight": self.r_weight, "n_samples": self.n, "solver": self.solver}
        if self.s_weight > 0.0:
            out["s_weight"] = self.s_weight
        if self.solver == "cg":
            out["cg_rtol"] = CG_RTOL
            out["cg_max_iterations"] = max(self.cg_iterations, default=0)
        return out

    def trial_map(self) -> dict:
        return {"form": "norm_optimal", "q_weight": self.q_weight, "r_weight": self.r_weight,
                "s_weight": self.s_weight}
