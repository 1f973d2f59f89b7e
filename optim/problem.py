"""Symbolic one-step predicted-RMS problem of Theorem 3, stated in CasADi from the law's own update.

The problem is built from plain numpy data (the lifted matrix ``H``, the
trial-0 error ``e0`` and, with an observer, its gains ``K`` and initial state
``z0``) and states, in CasADi ``SX`` symbols ``gamma`` and ``l``:

* the law's correction of trial 0, **per sample** (``law``):

  - ``"smc"``, eqs. (13)-(15)/(20): ``du_i = gamma tanh(|e_i|^q) sig^alpha(e_i) + l theta_hat_i``
    (reaching), or ``gamma e_i + l theta_hat_i`` where ``|e_i| < rho`` (``mode="boundary_layer"``);
  - ``"armstrong"`` (our reconstruction of [3]): ``du_i = gamma sig^alpha(e_i) + l theta_hat_i``;
  - ``"p"`` (P-type ILC): ``du_i = gamma e_i + l theta_hat_i``;

  with ``q = 1 - alpha`` and ``sig^alpha(e) = |e|^alpha sgn(e)``;
* the observer estimate of eq. (9)/(35), ``theta_hat0 = K e0 - z0`` (absent without an observer);
* the predicted error of trial 1, eq. (34), ``e1_hat = e0 - H du0 + theta_hat0``;
* the objective ``J = ||e1_hat||^2 / N`` (predicted mean square; the RMS is ``sqrt(J)``).

:meth:`PredictedRmsProblem.solve` minimises ``J`` with ipopt.  The problem is **not** built
from the paper's vectors ``a, b, c`` of (32): :mod:`smcilc.optim.gain_checks` evaluates those with
numpy and compares the closed form with this optimum.

Index convention: ``e0[i]`` is ``e(i+1, 0)`` (lifted outputs are ``y(1..N)``), and it drives
``du[i] = du(i, 0)``, as in (14)-(15).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "LAWS",
    "Law",
    "PhaseMode",
    "PredictedRmsProblem",
    "ProblemSolution",
    "as_gain_vector",
    "law_coefficient",
    "validate_lifted_matrix",
]

Law = Literal["smc", "armstrong", "p"]
PhaseMode = Literal["reaching", "boundary_layer"]
LAWS: tuple[str, ...] = ("smc", "armstrong", "p")

_NLP_OPTIONS: dict[str, object] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-14,
    "print_time": False,
}


def validate_lifted_matrix(H: ArrayLike) -> NDArray[np.float64]:
    """Return ``H`` as a float array after checking it is square and finite.

    ``H`` need not be exactly lower-triangular: the checks measure how far it is
    from causal (:mod:`smcilc.optim.theorem_checks`) instead of assuming it.

    Parameters
    ----------
    H : array_like
        Lifted plant matrix, shape ``(N, N)``.

    Returns
    -------
    numpy.ndarray
        ``H`` as ``float64``.

    Raises
    ------
    ValueError
        If ``H`` is not a non-empty finite square matrix.
    """
    Hm = np.array(H, dtype=float)
    if Hm.ndim != 2 or Hm.shape[0] != Hm.shape[1] or Hm.shape[0] == 0:
        raise ValueError(f"H must be a non-empty square matrix, got shape {Hm.shape}")
    if not np.all(np.isfinite(Hm)):
        raise ValueError("H must be finite")
    return Hm


def law_coefficient(e: ArrayLike, law: str, alpha: float | None, rho: float | None = None,
                    mode: str = "reaching") -> NDArray[np.float64]:
    """Per-sample coefficient ``s`` of ``gamma`` in the law's update of trial 0 (numpy).

    Parameters
    ----------
    e : array_like
        Error ``e0``.
    law : {"smc", "armstrong", "p"}
        The law.
    alpha : float or None
        Exponent (``smc``, ``armstrong``).
    rho : float or None
        Boundary layer (``mode="boundary_layer"``).
    mode : {"reaching", "boundary_layer"}
        ``smc``: reaching law at every sample, or the per-sample switch of (13).

    Returns
    -------
    numpy.ndarray
        ``tanh(|e|^q) sig^alpha(e)``, ``sig^alpha(e)`` or ``e`` (and ``e`` where ``|e| < rho``).
    """
    ev = np.asarray(e, dtype=float)
    if law == "p":
        return ev.copy()
    sig = np.abs(ev) ** alpha * np.sign(ev)
    s = sig if law == "armstrong" else np.tanh(np.abs(ev) ** (1.0 - alpha)) * sig
    if mode == "boundary_layer":
        s = np.where(np.abs(ev) < rho, ev, s)
    return s


def as_gain_vector(K: ArrayLike, n: int) -> NDArray[np.float64]:
    """Return observer gains ``K = diag(k)`` as a length-``n`` vector.

    Parameters
    ----------
    K : array_like
        Scalar, vector of length ``n`` or diagonal ``(n, n)`` matrix.
    n : int
        Trial length ``N``.

    Returns
    -------
    numpy.ndarray
        Vector ``k`` of length ``n``.

    Raises
    ------
    ValueError
        If ``K`` has the wrong shape or is a non-diagonal matrix.
    """
    Ka = np.array(K, dtype=float)
    if Ka.ndim == 0:
        return np.full(n, float(Ka))
    if Ka.ndim == 1 and Ka.shape == (n,):
        return Ka.copy()
    if Ka.ndim == 2 and Ka.shape == (n, n):
        if np.any(Ka - np.diag(np.diag(Ka))):
            raise ValueError("K must be diagonal, K = diag(k_1, ..., k_N)")
        return np.diag(Ka).copy()
    raise ValueError(f"K must be a scalar, a length-{n} vector or ({n},{n}); got {Ka.shape}")


@dataclass(frozen=True)
class ProblemSolution:
    """ipopt's minimiser of the predicted-RMS problem.

    Attributes
    ----------
    gamma, l : float
        Optimal learning and disturbance-compensation gains; ``l`` is ``nan`` in the
        one-gain case.
    J : float
        Objective ``||e1_hat||^2 / N`` at the optimum (mean square).
    rms : float
        ``sqrt(J)``.
    gradient : numpy.ndarray
        Symbolic gradient at the optimum.
    hessian : numpy.ndarray
        Symbolic Hessian of ``J`` (constant: ``J`` is quadratic in the gains).
    eigenvalues : numpy.ndarray
        Eigenvalues of ``hessian``, ascending.
    status : str
        ipopt ``return_status``.
    success : bool
        ipopt success flag.
    iterations : int
        ipopt iteration count.
    one_gain : bool
        ``True`` when there is no observer estimate (``theta_hat0 = 0``) and ``l`` is absent.
    """

    gamma: float
    l: float  # noqa: E741
    J: float
    rms: float
    gradient: NDArray[np.float64]
    hessian: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]
    status: str
    success: bool
    iterations: int
    one_gain: bool


@dataclass
class PredictedRmsProblem:
    """One-step predicted-RMS problem of Theorem 3, stated symbolically from the law's update.

    Parameters
    ----------
    H : array_like
        Lifted matrix of Markov parameters, ``(N, N)``.
    e0 : array_like
        Tracking error of trial 0, ``e0[i] = e(i+1, 0)``, length ``N``.
    law : {"smc", "armstrong", "p"}
        The update whose predicted error is minimised.
    alpha : float or None
        Exponent of ``sig^alpha``, ``0 < alpha < 1`` (``smc``, ``armstrong``; unused by ``p``).
    rho : float or None
        Boundary-layer size of (13); required for ``mode="boundary_layer"``.
    mode : {"reaching", "boundary_layer"}
        ``smc`` only. ``"reaching"``: reaching law (14) at every sample, as Theorem 3
        assumes (and as the Lyapunov rule of Remark 7 acts on trial 0);
        ``"boundary_layer"``: per-sample switch of (13).
    K, z0 : array_like or None
        Observer gains and initial state; ``None`` (both) for no observer.
        ``z0 = K e0`` gives ``theta_hat0 = 0`` and the one-gain problem.

    Attributes
    ----------
    N : int
        Trial length.
    theta_hat0 : numpy.ndarray
        ``K e0 - z0`` (zeros without an observer).
    one_gain : bool
        No observer estimate: ``l`` is absent.
    sliding : numpy.ndarray of bool
        Samples in the boundary layer (sliding law).
    """

    H: ArrayLike
    e0: ArrayLike
    law: Law = "smc"
    alpha: float | None = None
    rho: float | None = None
    mode: PhaseMode = "reaching"
    K: ArrayLike | None = None
    z0: ArrayLike | None = None
    N: int = field(init=False)
    theta_hat0: NDArray[np.float64] = field(init=False, repr=False)
    one_gain: bool = field(init=False)
    sliding: NDArray[np.bool_] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.H = validate_lifted_matrix(self.H)
        self.N = self.H.shape[0]
        self._check_settings()
        self._build()

    def _check_settings(self) -> None:
        """Validate ``e0`` and the law's settings; set ``theta_hat0``, ``one_gain``, ``sliding``."""
        n = self.N
        e0 = np.array(self.e0, dtype=float).reshape(-1)
        if e0.shape != (n,) or not np.all(np.isfinite(e0)):
            raise ValueError(f"e0 must be a finite vector of length {n}, got shape {e0.shape}")
        self.e0 = e0
        if self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.law in ("smc", "armstrong"):
            if self.alpha is None or not 0.0 < float(self.alpha) < 1.0:
                raise ValueError(f"alpha must satisfy 0 < alpha < 1 for law {self.law!r}, got {self.alpha}")
            self.alpha = float(self.alpha)
        if self.mode not in ("reaching", "boundary_layer"):
            raise ValueError(f"mode must be 'reaching' or 'boundary_layer', got {self.mode!r}")
        if self.mode == "boundary_layer":
            if self.law != "smc":
                raise ValueError("mode='boundary_layer' is a switching rule of the smc law only")
            if self.rho is None or not float(self.rho) > 0.0:
                raise ValueError("mode='boundary_layer' needs rho > 0")
            self.sliding = np.abs(e0) < float(self.rho)
        else:
            self.sliding = np.zeros(n, dtype=bool)
        if (self.K is None) != (self.z0 is None):
            raise ValueError("give both observer gains K and initial state z0, or neither (no observer)")
        if self.K is not None:
            self.K = as_gain_vector(self.K, n)
            self.z0 = np.broadcast_to(np.array(self.z0, dtype=float), (n,)).copy()
            self.theta_hat0 = self.K * e0 - self.z0
        else:
            self.theta_hat0 = np.zeros(n)
        self.one_gain = not bool(np.any(self.theta_hat0))

    # ------------------------------------------------------------------ symbols
    def _correction(self, ei: ca.SX, i: int) -> ca.SX:
        g = self.gamma_sym
        if self.law == "p" or self.sliding[i]:
            return g * ei  # (15), P-type
        sig = ca.fabs(ei) ** self.alpha * ca.sign(ei)
        if self.law == "armstrong":
            return g * sig
        return g * ca.tanh(ca.fabs(ei) ** (1.0 - self.alpha)) * sig  # (14)

    def _build(self) -> None:
        n = self.N
        self.gamma_sym = ca.SX.sym("gamma")
        self.l_sym = ca.SX.sym("l")
        self.x = self.gamma_sym if self.one_gain else ca.vertcat(self.gamma_sym, self.l_sym)
        self.e = ca.SX.sym("e", n)
        if self.K is not None:
            theta_hat = ca.DM(self.K) * self.e - ca.DM(self.z0)  # observer (9)/(35)
        else:
            theta_hat = ca.SX.zeros(n)
        l_term = 0 if self.one_gain else self.l_sym
        self.du = ca.vertcat(*[self._correction(self.e[i], i) + l_term * theta_hat[i] for i in range(n)])
        self.e1_hat = self.e - ca.mtimes(ca.DM(self.H), self.du) + theta_hat  # (34)
        self.J = ca.dot(self.e1_hat, self.e1_hat) / n
        self.grad = ca.gradient(self.J, self.x)
        self.hess, _ = ca.hessian(self.J, self.x)
        self._f = ca.Function(
            "predicted_rms",
            [self.x, self.e],
            [self.J, self.grad, self.hess, self.e1_hat, self.du],
            ["x", "e"],
            ["J", "grad", "hess", "e1_hat", "du"],
        )

    @property
    def n_gains(self) -> int:
        """Number of decision variables (1 or 2)."""
        return 1 if self.one_gain else 2

    def _x(self, gamma: float, l: float | None) -> list[float]:  # noqa: E741
        if self.one_gain:
            return [float(gamma)]
        return [float(gamma), float(0.0 if l is None else l)]

    def evaluate(self, gamma: float, l: float | None = None) -> dict[str, NDArray[np.float64]]:  # noqa: E741
        """Evaluate the symbolic problem at given gains.

        Parameters
        ----------
        gamma : float
            Learning gain.
        l : float or None
            Disturbance gain (ignored in the one-gain case; ``None`` means 0).

        Returns
        -------
        dict
            ``J`` (float), ``grad``, ``hess``, ``e1_hat``, ``du`` as arrays.
        """
        out = self._f(x=self._x(gamma, l), e=self.e0)
        res: dict[str, NDArray[np.float64]] = {key: np.array(val.full(), dtype=float) for key, val in out.items()}
        res["J"] = float(res["J"].item())
        for key in ("grad", "e1_hat", "du"):
            res[key] = res[key].reshape(-1)
        return res

    def objective(self, gamma: float, l: float | None = None) -> float:  # noqa: E741
        """Return ``J(gamma, l) = ||e1_hat||^2 / N`` (``l = None`` means 0)."""
        return float(self.evaluate(gamma, l)["J"])

    def delta_v_coefficients(self, l: float | None = None) -> NDArray[np.float64]:  # noqa: E741
        """Coefficients ``[A, B, C]`` of ``dV(0; gamma) = A gamma^2 + B gamma + C``.

        ``dV(0) = ||e1_hat(gamma, l)||^2 - ||e0||^2`` for fixed ``l`` (eqs. (26)-(27) with the
        observer prediction in place of the unknown ``theta_0``), taken symbolically: ``C`` is
        the value at ``gamma = 0``, ``B`` the first and ``2 A`` the second derivative.

        Parameters
        ----------
        l : float or None
            Fixed disturbance gain (``None`` or one-gain problem: 0).

        Returns
        -------
        numpy.ndarray
            ``[A, B, C]``.
        """
        lval = 0.0 if (self.one_gain or l is None) else float(l)
        expr = ca.dot(self.e1_hat, self.e1_hat) - ca.dot(self.e, self.e)
        if not self.one_gain:
            expr = ca.substitute(expr, self.l_sym, ca.SX(lval))
        d1 = ca.jacobian(expr, self.gamma_sym)
        d2 = ca.jacobian(d1, self.gamma_sym)
        f = ca.Function("dv_coeffs", [self.gamma_sym, self.e], [expr, d1, d2])
        c0, b0, a2 = f(0.0, self.e0)
        return np.array([float(a2) / 2.0, float(b0), float(c0)])

    # ------------------------------------------------------------------ solving
    def _nlp_options(self) -> dict[str, object]:
        """Options of the ipopt solve, with the objective scaled by ``1 / J(0, 0)``.

        At ipopt's tolerance of 1e-14 an unscaled ``J`` of order 1e2-1e4 can end in
        ``Search_Direction_Becomes_Too_Small`` at the optimum (measured: injection_nominal_smc at
        N = 60, injection_disturbed_smc_boundary with the O(N) problem), which the optimum check
        reads as a failed solve; scaling does not move the minimiser.
        """
        options: dict[str, object] = dict(_NLP_OPTIONS)
        j0 = float(self.evaluate(0.0, 0.0)["J"])
        if j0 > 0.0 and math.isfinite(j0):
            options["ipopt.obj_scaling_factor"] = 1.0 / j0
        return options

    def solve(self, x0: ArrayLike | None = None) -> ProblemSolution:
        """Minimise ``J`` with ipopt (CasADi ``nlpsol``) from ``x0`` (default zeros).

        Parameters
        ----------
        x0 : array_like, optional
            Initial guess.

        Returns
        -------
        ProblemSolution
            The minimiser and ipopt's diagnostics.
        """
        nx = self.n_gains
        solver = ca.nlpsol("S", "ipopt", {"x": self.x, "f": self.J, "p": self.e}, self._nlp_options())
        guess = np.zeros(nx) if x0 is None else np.broadcast_to(np.asarray(x0, float), (nx,))
        res = solver(x0=guess, p=self.e0)
        stats = solver.stats()
        xs = np.array(res["x"].full(), dtype=float).reshape(-1)
        at = self._f(x=xs, e=self.e0)
        J = float(at["J"])
        hess = np.array(at["hess"].full(), dtype=float)
        return ProblemSolution(
            gamma=float(xs[0]),
            l=float(xs[1]) if nx == 2 else float("nan"),
            J=J,
            rms=float(np.sqrt(max(J, 0.0))),
            gradient=np.array(at["grad"].full(), dtype=float).reshape(-1),
            hessian=hess,
            eigenvalues=np.linalg.eigvalsh(hess),
            status=str(stats.get("return_status", "")),
            success=bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", -1)),
            one_gain=bool(self.one_gain),
        )
