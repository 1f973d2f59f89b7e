"""ILC update laws in lifted form: ``u_{k+1} = u_k + du_k``.

Every law implements :class:`IlcLaw`: :meth:`IlcLaw.update` is called once per trial
``k`` with ``e_k = y_d - y_k`` and returns an :class:`Update` holding ``du_k``.
A law may carry a :class:`~smcilc.cosim.ilc.observer.DisturbanceObserver` and a compensation gain
``l``; then ``theta_hat_k = observer.estimate(e_k)``, ``du_k += l theta_hat_k`` and
``observer.advance(du_k)`` (paper eqs. (9), (14)-(16)).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.gains import (
    Direction,
    armstrong_direction,
    check_alpha,
    p_direction,
    smc_direction,
)
from smcilc.cosim.ilc.lifted import LiftedOperator, ToeplitzOperator, as_lifted_operator, energy
from smcilc.cosim.ilc.observer import DisturbanceObserver

if TYPE_CHECKING:
    from scipy.sparse.linalg import LinearOperator

__all__ = [
    "ArmstrongIlc",
    "IlcLaw",
    "NormOptimalIlc",
    "PIlc",
    "SmcIlc",
    "Update",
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
    """

    name: str = "ilc"
    #: Attributes that change from trial to trial; :meth:`state` and :meth:`restore` carry them (and the
    #: observer's ``z``) across a checkpoint, so that a resumed campaign continues bit for bit.
    trial_state: tuple[str, ...] = ()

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
        return params

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        raise NotImplementedError

    def _gains(self) -> dict:
        raise NotImplementedError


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


NORM_OPTIMAL_SOLVERS = ("auto", "cholesky", "cg")
CHOLESKY_MAX_N = 1000
"""``solver = "auto"`` factorises the N x N normal matrix up to this N and solves matrix-free above it."""
CG_RTOL = 1e-12
"""Relative residual at which the conjugate-gradient solve of the normal equations stops."""
CG_MAXITER = 5000


def _circulant_preconditioner(markov: np.ndarray, q: float, r: float) -> LinearOperator:
    """``(q C^T C + r I)^{-1}`` for T. Chan's optimal circulant ``C`` of a lower-triangular Toeplitz ``H``.

    ``C`` is the circulant nearest to ``H`` in the Frobenius norm, ``c_k = (N - k) h_k / N``; it is
    diagonalised by a length-N FFT, so the inverse costs two transforms.  Unlike Strang's circulant
    (the central diagonals) it stays a good approximation when ``h`` does not decay (an integrating
    plant): measured on the positioning stage at N = 20000, 14 CG iterations instead of more than 3000.
    """
    import scipy.fft
    from scipy.sparse.linalg import LinearOperator

    n = markov.size
    c = (n - np.arange(n)) / n * markov
    weight = 1.0 / (q * np.abs(scipy.fft.rfft(c)) ** 2 + r)

    def apply(v: np.ndarray) -> np.ndarray:
        return scipy.fft.irfft(weight * scipy.fft.rfft(np.ravel(v)), n)

    return LinearOperator((n, n), matvec=apply, dtype=float)


class NormOptimalIlc(IlcLaw):
    """Lifted norm-optimal ILC with ``Q = q I`` and ``R = r I``.

    Minimises ``||e_{k+1}||_Q^2 + ||du||_R^2`` for the nominal prediction
    ``e_{k+1} = e_k - H du``: ``du = (H^T Q H + R)^{-1} H^T Q e_k``.

    Two solvers: ``"cholesky"`` factorises the dense normal matrix once in the constructor
    (O(N^2) memory, O(N^2) per trial); ``"cg"`` is matrix-free, conjugate gradients on
    ``(q H^T H + r I) du = q H^T e`` with only ``H v`` and ``H^T v`` (O(N log N) per iteration
    for a Toeplitz H, preconditioned by T. Chan's optimal circulant approximation of H), stopping at a
    relative residual of :data:`CG_RTOL`.

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Lifted plant matrix.
    q_weight : float
        Error weight ``q > 0``.
    r_weight : float
        Input-change weight ``r > 0``.
    solver : {"auto", "cholesky", "cg"}
        ``"auto"``: Cholesky for N <= :data:`CHOLESKY_MAX_N`, else CG.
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
        if solver not in NORM_OPTIMAL_SOLVERS:
            raise ValueError(f"solver must be one of {NORM_OPTIMAL_SOLVERS}, got {solver!r}")
        self.q_weight = float(q_weight)
        self.r_weight = float(r_weight)
        self.n = h.n
        self.solver = solver if solver != "auto" else ("cholesky" if h.n <= CHOLESKY_MAX_N else "cg")
        self.cg_iterations: list[int] = []
        self._H = h
        import scipy.linalg  # here, not at the top: most campaigns never load scipy (see smcilc.cosim.ilc.lifted)
        from scipy.sparse.linalg import LinearOperator

        if self.solver == "cholesky":
            dense = h.toarray()
            self._gain_rhs = self.q_weight * dense.T
            normal = self.q_weight * (dense.T @ dense) + self.r_weight * np.eye(h.n)
            self._factor = scipy.linalg.cho_factor(normal)
        else:
            q, r = self.q_weight, self.r_weight

            def normal(v: np.ndarray) -> np.ndarray:
                v = np.ravel(v)
                return q * h.rmatvec(h.matvec(v)) + r * v

            self._normal = LinearOperator(h.shape, matvec=normal, dtype=float)
            self._preconditioner = (_circulant_preconditioner(h.markov, q, r) if isinstance(h, ToeplitzOperator)
                                    else None)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        if e.shape != (self.n,):
            raise ValueError(f"e must have length {self.n}, got {e.shape}")
        if self.solver == "cholesky":
            import scipy.linalg

            return scipy.linalg.cho_solve(self._factor, self._gain_rhs @ e), "linear"
        rhs = self.q_weight * self._H.rmatvec(e)
        count = [0]

        def tick(_x) -> None:
            count[0] += 1

        from scipy.sparse.linalg import cg

        du, info = cg(self._normal, rhs, rtol=CG_RTOL, atol=0.0, maxiter=CG_MAXITER, M=self._preconditioner,
                      callback=tick)
        if info != 0:
            residual = float(np.linalg.norm(self._normal.matvec(du) - rhs) / max(np.linalg.norm(rhs), 1e-300))
            raise RuntimeError(f"norm-optimal ILC: conjugate gradients did not reach relative residual {CG_RTOL:g} in "
                               f"{CG_MAXITER} iterations (reached {residual:.3g}); raise r_weight")
        self.cg_iterations.append(count[0])
        return du, "linear"

    def _gains(self) -> dict:
        out = {"q_weight": self.q_weight, "r_weight": self.r_weight, "n_samples": self.n, "solver": self.solver}
        if self.solver == "cg":
            out["cg_rtol"] = CG_RTOL
            out["cg_max_iterations"] = max(self.cg_iterations, default=0)
        return out
