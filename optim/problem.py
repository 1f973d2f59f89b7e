"""Symbolic one-step predicted-RMS problem of Theorem 3, stated in CasADi.

The problem is built from plain numpy data (the lifted matrix ``H``, the
trial-0 error ``e0``, the observer gains ``K`` and its initial state ``z0``)
and states, in CasADi ``SX`` symbols ``gamma`` and ``l``:

* the SMC-ILC correction of the paper, eqs. (13)-(15)/(20), **per sample**::

      du_i = gamma * tanh(|e_i|**q) * sig_alpha(e_i) + l * theta_hat_i   (reaching)
      du_i = gamma * e_i + l * theta_hat_i               (sliding, |e_i| < rho)

  with ``q = 1 - alpha`` and ``sig_alpha(e) = |e|**alpha * sgn(e)``; the phase of
  every sample is decided by the data ``e0`` and is therefore fixed (not
  symbolic);
* the observer estimate of eq. (9)/(35), ``theta_hat0 = K e0 - z0``;
* the predicted error of trial 1, eq. (34), ``e1_hat = e0 - H du0 + theta_hat0``;
* the objective ``J = ||e1_hat||**2 / N`` (predicted mean square; the RMS is
  ``sqrt(J)``).

The problem is **not** built from the paper's vectors ``a, b, c`` of (32); those
live in :mod:`optim.checks`, which compares them with this problem.

Index convention: ``e0[i]`` is ``e(i+1, 0)`` (lifted outputs are ``y(1..N)``), and
it drives ``du[i] = du(i, 0)``, as in (14)-(15).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "PhaseMode",
    "PredictedRmsProblem",
    "ProblemSolution",
    "as_gain_vector",
    "reaching_term",
    "validate_lifted_matrix",
]

PhaseMode = Literal["reaching", "boundary_layer"]

_NLP_OPTIONS: dict[str, object] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-12,
    "print_time": False,
}


def validate_lifted_matrix(H: ArrayLike, atol: float = 0.0) -> NDArray[np.float64]:
    """Return ``H`` as a float array after checking it is square lower-triangular.

    Parameters
    ----------
    H : array_like
        Lifted plant matrix, shape ``(N, N)``.
    atol : float, optional
        Largest absolute value tolerated above the diagonal.

    Returns
    -------
    numpy.ndarray
        ``H`` as ``float64``.

    Raises
    ------
    ValueError
        If ``H`` is not square, not finite, or not lower-triangular.
    """
    Hm = np.array(H, dtype=float)
    if Hm.ndim != 2 or Hm.shape[0] != Hm.shape[1] or Hm.shape[0] == 0:
        raise ValueError(f"H must be a non-empty square matrix, got shape {Hm.shape}")
    if not np.all(np.isfinite(Hm)):
        raise ValueError("H must be finite")
    upper = np.triu(Hm, 1)
    if np.any(np.abs(upper) > atol):
        raise ValueError(
            "H must be lower-triangular (lifted Markov parameters); "
            f"largest entry above the diagonal is {np.abs(upper).max():.3g}"
        )
    return Hm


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


def reaching_term(e: ArrayLike, alpha: float) -> NDArray[np.float64]:
    """Numeric ``tanh(|e|**q) * sig_alpha(e)`` with ``q = 1 - alpha``, eq. (14).

    Parameters
    ----------
    e : array_like
        Error samples.
    alpha : float
        Exponent, ``0 < alpha < 1``.

    Returns
    -------
    numpy.ndarray
        Element-wise reaching-law shape, same shape as ``e``.
    """
    ea = np.asarray(e, dtype=float)
    q = 1.0 - alpha
    return np.tanh(np.abs(ea) ** q) * np.abs(ea) ** alpha * np.sign(ea)


@dataclass(frozen=True)
class ProblemSolution:
    """Solution of the predicted-RMS problem.

    Attributes
    ----------
    gamma, l : float
        Optimal learning and disturbance-compensation gains, from the exact
        linear stationarity system.  ``l`` is ``nan`` in the one-gain case.
    J : float
        Objective ``||e1_hat||**2 / N`` at the optimum (mean square).
    rms : float
        ``sqrt(J)``.
    gradient : numpy.ndarray
        Symbolic gradient evaluated at the optimum (should vanish).
    hessian : numpy.ndarray
        Hessian of ``J`` (constant: ``J`` is quadratic).
    eigenvalues : numpy.ndarray
        Eigenvalues of ``hessian`` in ascending order.
    Pi : float
        Determinant of the Gram matrix of (39), ``a'a b'b - (a'b)**2``; recovered
        from the Hessian as ``det(hessian) * N**2 / 4`` (``a'a * 1`` for one gain is
        not a determinant, so ``Pi`` is 0 in the one-gain case).
    stationarity_matrix, stationarity_rhs : numpy.ndarray
        ``M`` and ``r`` of the stationarity system ``M x = r`` extracted with
        ``casadi.jacobian`` of the gradient.
    stationarity_linear : bool
        ``True`` if CasADi confirms ``M`` does not depend on the gains.
    nlp_gamma, nlp_l, nlp_J : float
        Independent ipopt solution (``nlp_l`` is ``nan`` for one gain).
    nlp_status : str
        ipopt ``return_status``.
    nlp_success : bool
        ipopt success flag.
    nlp_iterations : int
        ipopt iteration count.
    one_gain : bool
        ``True`` when ``theta_hat0`` is identically zero and ``l`` is absent.
    """

    gamma: float
    l: float  # noqa: E741
    J: float
    rms: float
    gradient: NDArray[np.float64]
    hessian: NDArray[np.float64]
    eigenvalues: NDArray[np.float64]
    Pi: float
    stationarity_matrix: NDArray[np.float64]
    stationarity_rhs: NDArray[np.float64]
    stationarity_linear: bool
    nlp_gamma: float
    nlp_l: float
    nlp_J: float
    nlp_status: str
    nlp_success: bool
    nlp_iterations: int
    one_gain: bool


@dataclass
class PredictedRmsProblem:
    """One-step predicted-RMS problem of Theorem 3, stated symbolically.

    Parameters
    ----------
    H : array_like
        Lifted lower-triangular (Toeplitz) matrix of Markov parameters, ``(N, N)``.
    e0 : array_like
        Tracking error of trial 0, ``e0[i] = e(i+1, 0)``, length ``N``.
    K : array_like
        Observer gains, scalar, length-``N`` vector or diagonal matrix.
    z0 : array_like
        Observer initial state, scalar or length ``N``.  ``z0 = K e0`` (or no
        observer) gives ``theta_hat0 = 0`` and the one-gain problem.
    alpha : float
        Exponent of ``sig_alpha``, ``0 < alpha < 1``; ``q = 1 - alpha``.
    rho : float or None
        Boundary-layer size of (13).  Required for ``mode="boundary_layer"``.
    mode : {"reaching", "boundary_layer"}
        ``"reaching"``: reaching law (14) at every sample, as Theorem 3 assumes.
        ``"boundary_layer"``: per-sample switch of (13), sliding law (15) where
        ``|e0[i]| < rho``.
    one_gain : bool or None, optional
        Force (``True``/``False``) or auto-detect (``None``: one gain iff
        ``theta_hat0`` has no non-zero entry) the one-gain problem in ``gamma``.

    Attributes
    ----------
    N : int
        Trial length.
    theta_hat0 : numpy.ndarray
        ``K e0 - z0``.
    sliding : numpy.ndarray of bool
        Samples in the boundary layer (sliding law).
    shape : numpy.ndarray
        Per-sample coefficient of ``gamma`` in ``du0``: reaching term or ``e0``.
    x : casadi.SX
        Decision symbols ``[gamma]`` or ``[gamma, l]``.
    e : casadi.SX
        Symbolic error parameter (evaluated at ``e0``).
    du, e1_hat, J : casadi.SX
        Symbolic update, predicted error and objective.
    """

    H: ArrayLike
    e0: ArrayLike
    K: ArrayLike
    z0: ArrayLike
    alpha: float
    rho: float | None = None
    mode: PhaseMode = "reaching"
    one_gain: bool | None = None
    # derived
    N: int = field(init=False)
    theta_hat0: NDArray[np.float64] = field(init=False, repr=False)
    sliding: NDArray[np.bool_] = field(init=False, repr=False)
    shape: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.H = validate_lifted_matrix(self.H)
        n = self.H.shape[0]
        self.N = n
        e0 = np.array(self.e0, dtype=float).reshape(-1)
        if e0.shape != (n,) or not np.all(np.isfinite(e0)):
            raise ValueError(f"e0 must be a finite vector of length {n}, got shape {e0.shape}")
        self.e0 = e0
        self.K = as_gain_vector(self.K, n)
        z0 = np.broadcast_to(np.array(self.z0, dtype=float), (n,)).copy()
        self.z0 = z0
        if not 0.0 < float(self.alpha) < 1.0:
            raise ValueError(f"alpha must satisfy 0 < alpha < 1, got {self.alpha}")
        self.alpha = float(self.alpha)
        if self.mode not in ("reaching", "boundary_layer"):
            raise ValueError(f"mode must be 'reaching' or 'boundary_layer', got {self.mode!r}")
        if self.mode == "boundary_layer":
            if self.rho is None or not float(self.rho) > 0.0:
                raise ValueError("mode='boundary_layer' needs rho > 0")
            self.sliding = np.abs(e0) < float(self.rho)
        else:
            self.sliding = np.zeros(n, dtype=bool)
        self.theta_hat0 = self.K * e0 - z0
        if self.one_gain is None:
            self.one_gain = not bool(np.any(self.theta_hat0))
        self.shape = np.where(self.sliding, e0, reaching_term(e0, self.alpha))
        self._build()

    # ------------------------------------------------------------------ symbols
    def _build(self) -> None:
        n = self.N
        q = 1.0 - self.alpha
        self.gamma_sym = ca.SX.sym("gamma")
        self.l_sym = ca.SX.sym("l")
        self.x = self.gamma_sym if self.one_gain else ca.vertcat(self.gamma_sym, self.l_sym)
        self.e = ca.SX.sym("e", n)
        k = ca.DM(self.K)
        theta_hat = k * self.e - ca.DM(self.z0)  # observer (9)/(35)
        self.theta_hat_sym = theta_hat
        l_term = 0 if self.one_gain else self.l_sym
        terms = []
        for i in range(n):
            ei = self.e[i]
            if self.sliding[i]:
                corr = self.gamma_sym * ei  # (15)
            else:
                sig = ca.fabs(ei) ** self.alpha * ca.sign(ei)
                corr = self.gamma_sym * ca.tanh(ca.fabs(ei) ** q) * sig  # (14)
            terms.append(corr + l_term * theta_hat[i])
        self.du = ca.vertcat(*terms)
        self.e1_hat = self.e - ca.mtimes(ca.DM(self.H), self.du) + theta_hat  # (34)
        self.J = ca.dot(self.e1_hat, self.e1_hat) / n
        self.grad = ca.gradient(self.J, self.x)
        self.hess, _ = ca.hessian(self.J, self.x)
        self.stat_matrix = ca.jacobian(self.grad, self.x)
        self._f = ca.Function(
            "predicted_rms",
            [self.x, self.e],
            [self.J, self.grad, self.hess, self.stat_matrix, self.e1_hat, self.du],
            ["x", "e"],
            ["J", "grad", "hess", "M", "e1_hat", "du"],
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
            ``J`` (float), ``grad``, ``hess``, ``M``, ``e1_hat``, ``du`` as arrays.
        """
        out = self._f(x=self._x(gamma, l), e=self.e0)
        res: dict[str, NDArray[np.float64]] = {
            key: np.array(val.full(), dtype=float) for key, val in out.items()
        }
        res["J"] = float(res["J"].item())
        res["grad"] = res["grad"].reshape(-1)
        res["e1_hat"] = res["e1_hat"].reshape(-1)
        res["du"] = res["du"].reshape(-1)
        return res

    def objective(self, gamma: float, l: float | None = None) -> float:  # noqa: E741
        """Return ``J(gamma, l) = ||e1_hat||**2 / N``.

        Parameters
        ----------
        gamma : float
            Learning gain.
        l : float or None
            Disturbance gain (``None`` means 0).

        Returns
        -------
        float
            Predicted mean-square error of trial 1.
        """
        return float(self.evaluate(gamma, l)["J"])

    def delta_v_coefficients(self, l: float | None = None) -> NDArray[np.float64]:  # noqa: E741
        """Coefficients ``[A, B, C]`` of ``dV(0; gamma) = A gamma**2 + B gamma + C``.

        ``dV(0) = ||e1_hat(gamma, l)||**2 - ||e0||**2`` for fixed ``l`` (eqs.
        (26)-(27) with the observer prediction in place of the unknown
        ``theta_0``).  The coefficients are taken symbolically: ``C`` is the value
        at ``gamma = 0``, ``B`` the first and ``2 A`` the second derivative in
        ``gamma``.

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
    def solve(self, x0: ArrayLike | None = None) -> ProblemSolution:
        """Solve exactly (linear stationarity system) and independently by ipopt.

        Parameters
        ----------
        x0 : array_like, optional
            ipopt initial guess (default zeros).

        Returns
        -------
        ProblemSolution
            Exact optimum plus the NLP result and diagnostics.

        Raises
        ------
        numpy.linalg.LinAlgError
            If the stationarity matrix is singular.
        """
        nx = self.n_gains
        zero = np.zeros(nx)
        at0 = self._f(x=zero, e=self.e0)
        M = np.array(at0["M"].full(), dtype=float)
        rhs = -np.array(at0["grad"].full(), dtype=float).reshape(-1)
        linear = not ca.depends_on(self.stat_matrix, self.x)
        xs = np.linalg.solve(M, rhs)
        gamma = float(xs[0])
        lval = float(xs[1]) if nx == 2 else float("nan")
        opt = self._f(x=xs, e=self.e0)
        J = float(opt["J"])
        grad = np.array(opt["grad"].full(), dtype=float).reshape(-1)
        hess = np.array(opt["hess"].full(), dtype=float)
        eig = np.linalg.eigvalsh(hess)
        Pi = float(np.linalg.det(hess)) * self.N**2 / 4.0 if nx == 2 else 0.0

        nlp = {"x": self.x, "f": self.J, "p": self.e}
        solver = ca.nlpsol("S", "ipopt", nlp, dict(_NLP_OPTIONS))
        guess = zero if x0 is None else np.broadcast_to(np.asarray(x0, float), (nx,))
        res = solver(x0=guess, p=self.e0)
        stats = solver.stats()
        xn = np.array(res["x"].full(), dtype=float).reshape(-1)
        return ProblemSolution(
            gamma=gamma,
            l=lval,
            J=J,
            rms=float(np.sqrt(max(J, 0.0))),
            gradient=grad,
            hessian=hess,
            eigenvalues=eig,
            Pi=Pi,
            stationarity_matrix=M,
            stationarity_rhs=rhs,
            stationarity_linear=bool(linear),
            nlp_gamma=float(xn[0]),
            nlp_l=float(xn[1]) if nx == 2 else float("nan"),
            nlp_J=float(res["f"]),
            nlp_status=str(stats.get("return_status", "")),
            nlp_success=bool(stats.get("success", False)),
            nlp_iterations=int(stats.get("iter_count", -1)),
            one_gain=bool(self.one_gain),
        )
