"""Certificates at large N: ``H`` given by its Markov parameters, never formed as a matrix.

For a linear time-invariant plant the lifted ``H`` is the lower-triangular Toeplitz matrix of its
Markov parameters ``h`` (its first column).  :class:`smcilc.optim.data.VerificationData` takes ``H`` as the
1-D array ``h`` and every check then works on O(N) data:

* products ``H v``, ``H' v``, ``|H| v`` by convolution (:class:`ToeplitzLinearOperator`; computed here
  with ``scipy.signal.convolve``, independently of the ILC master's own operator);
* Theorem 1: ``rho(I - gamma H) = |1 - gamma h_0|`` from the diagonal, exact for a lower-triangular
  Toeplitz ``H``; the second computation is an upper bound on the powers, ``||(I - gamma H)^k||_2 <=
  b(p_k)``, where ``p_k`` (the first column of the power) is the truncated ``k``-fold convolution of the
  first column ``a`` of ``I - gamma H`` and ``b(p) = min(||p||_1, sup |P| + slack)`` (the symbol ``P`` of
  ``p`` on a grid of ``M`` points, plus ``(pi / M) sum_t t |p_t|`` for what lies between them);
* monotone convergence (19): ``||I - gamma H||_2`` by a sparse singular-value solver
  (``scipy.sparse.linalg.svds``, LOBPCG, on a :class:`~scipy.sparse.linalg.LinearOperator`, started from a
  windowed sinusoid at the symbol's peak frequency), which gives a lower bound, with the frequency-domain
  bound ``sup_w |1 - gamma G(e^jw)|`` beside it as the upper bound; the verdict is decided when both lie
  on the same side of 1;
* the transient growth from the same upper bound ``b(p_k)`` at every power (so it is an upper bound;
  :func:`smcilc.optim.growth.toeplitz_growth`);
* the predicted-RMS problem with CasADi on the O(N) vectors ``H s`` and ``H theta_hat0``
  (:class:`StructuredPredictedRmsProblem`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import LinearOperator, svds

from smcilc.optim.problem import PredictedRmsProblem, law_coefficient

__all__ = ["ConvolutionPowers", "StructuredPredictedRmsProblem", "ToeplitzLinearOperator", "as_lifted",
           "is_structured", "lifted_abs", "lifted_diagonal", "lifted_max_abs", "norm_bounds",
           "predicted_rms_problem", "symbol_peak"]

_LOST = 1e-250
_SVDS_ITERATIONS = 40


class ToeplitzLinearOperator(LinearOperator):
    """The lower-triangular Toeplitz ``H`` of Markov parameters ``h`` as a LinearOperator.

    Parameters
    ----------
    markov : array_like
        ``h_0, ..., h_(N-1)`` (finite, non-empty).
    """

    def __init__(self, markov: ArrayLike) -> None:
        h = np.array(markov, dtype=float).reshape(-1)
        if h.size == 0 or not np.all(np.isfinite(h)):
            raise ValueError(f"Markov parameters must be a finite non-empty vector, got shape {np.shape(markov)}")
        h.setflags(write=False)
        self.markov = h
        super().__init__(np.dtype(float), (h.size, h.size))

    def _matvec(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.signal.convolve(self.markov, np.ravel(x))[: self.shape[0]]

    def _rmatvec(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.signal.convolve(np.ravel(x)[::-1], self.markov)[: self.shape[0]][::-1].copy()

    def _matmat(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.signal.convolve(self.markov[:, None], X)[: self.shape[0]]

    def _rmatmat(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        return scipy.signal.convolve(X[::-1], self.markov[:, None])[: self.shape[0]][::-1].copy()

    def _adjoint(self) -> LinearOperator:
        return LinearOperator(self.shape, matvec=self._rmatvec, rmatvec=self._matvec, matmat=self._rmatmat,
                              rmatmat=self._matmat, dtype=float)

    @property
    def N(self) -> int:
        """Trial length."""
        return int(self.shape[0])


def as_lifted(H: Any) -> Any:
    """``H`` for the checks: a 1-D array (Markov parameters) becomes a :class:`ToeplitzLinearOperator`, a matrix
    is validated (:func:`smcilc.optim.problem.validate_lifted_matrix`)."""
    from smcilc.optim.problem import validate_lifted_matrix

    if is_structured(H):
        return H
    if np.ndim(H) == 1:
        return ToeplitzLinearOperator(H)
    return validate_lifted_matrix(H)


def is_structured(H: Any) -> bool:
    """True when ``H`` is given by its Markov parameters."""
    return isinstance(H, ToeplitzLinearOperator)


def lifted_diagonal(H: Any) -> NDArray[np.float64]:
    """The diagonal of ``H`` (dense or structured)."""
    return np.full(H.N, H.markov[0]) if is_structured(H) else np.diag(np.asarray(H, dtype=float))


def lifted_max_abs(H: Any) -> float:
    """``max |H_ij|``."""
    return float(np.max(np.abs(H.markov if is_structured(H) else np.asarray(H, dtype=float))))


def lifted_abs(H: Any) -> Any:
    """``|H|`` element-wise (a structured ``H`` stays structured)."""
    return ToeplitzLinearOperator(np.abs(H.markov)) if is_structured(H) else np.abs(H)


def _grid(n: int) -> int:
    return int(2 ** max(12, math.ceil(math.log2(16 * n))))


def symbol_peak(p: NDArray[np.float64], m: int | None = None) -> tuple[float, float, float]:
    """``(max |P| on the grid, grid slack, w at the max)`` of the symbol ``P(w) = sum_t p_t e^(-j t w)``.

    ``sup_w |P| <= max + slack`` with ``slack = (pi / m) sum_t t |p_t|`` (the symbol's Lipschitz
    constant times half the grid spacing).
    """
    m = _grid(p.size) if m is None else m
    mags = np.abs(np.fft.rfft(p, m))
    i = int(np.argmax(mags))
    slack = math.pi / m * float(np.sum(np.arange(p.size) * np.abs(p)))
    return float(mags[i]), slack, 2.0 * math.pi * i / m


def _power_bound(p: NDArray[np.float64]) -> float:
    """``b(p) = min(||p||_1, sup |P| + slack) >= ||T_N(p)||_2`` (module docstring)."""
    peak, slack, _ = symbol_peak(p)
    return min(float(np.sum(np.abs(p))), peak + slack)


def norm_bounds(H: ToeplitzLinearOperator, gamma: float) -> dict[str, float]:
    """Bounds on ``||I - gamma H||_2``: ``lower`` (svds/LOBPCG Ritz value), ``upper`` (symbol + slack).

    Returns
    -------
    dict
        ``lower``, ``upper``, ``symbol_peak``, ``grid_slack``, ``peak_w`` (rad/sample).
    """
    n = H.N
    a = -gamma * H.markov
    a[0] += 1.0
    peak, slack, w = symbol_peak(a)
    upper = min(float(np.sum(np.abs(a))), peak + slack)
    if n < 3:  # svds needs k < N: a 1 x 1 or 2 x 2 matrix directly
        lower = float(np.linalg.norm(np.eye(n) - gamma * np.tril(
            np.array([[H.markov[i - j] if i >= j else 0.0 for j in range(n)] for i in range(n)])), 2))
    else:
        eye_minus = LinearOperator(H.shape, matvec=lambda x: np.ravel(x) - gamma * H.matvec(np.ravel(x)),
                                   rmatvec=lambda x: np.ravel(x) - gamma * H.rmatvec(np.ravel(x)), dtype=float)
        t = np.arange(n)
        v0 = np.sin(np.pi * (t + 0.5) / n) * np.cos(w * t)  # close to the top singular vector for large N
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # LOBPCG warns when it stops at maxiter: its Ritz value is still a bound
            lower = float(svds(eye_minus, k=1, solver="lobpcg", v0=v0, maxiter=_SVDS_ITERATIONS,
                               return_singular_vectors=False)[0])
    return {"lower": min(lower, upper), "upper": upper, "symbol_peak": peak, "grid_slack": slack, "peak_w": w}


@dataclass
class ConvolutionPowers:
    """First columns of the powers of ``A = I - gamma H`` (lower-triangular Toeplitz), log-scaled.

    ``p_(2^j) = q_j exp(s_j)`` with ``||q_j||_1 = 1`` by repeated squaring (truncated convolution);
    other powers by binary powering.  ``log_bound(k) = log b(p_k)`` bounds ``log ||A^k||_2`` above.

    Parameters
    ----------
    first_column : numpy.ndarray
        ``a``, the first column of ``A``.
    max_doublings : int
        Largest ``j`` formed.
    """

    first_column: NDArray[np.float64]
    max_doublings: int = 48
    squares: list[tuple[NDArray[np.float64], float]] = field(default_factory=list, init=False)
    lost: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.first_column = np.asarray(self.first_column, dtype=float)
        self.squares.append(_normalised_l1(self.first_column, 0.0))
        self._bounds: dict[int, float] = {}

    @property
    def N(self) -> int:
        """Trial length."""
        return int(self.first_column.size)

    def _square(self, j: int) -> tuple[NDArray[np.float64], float] | None:
        while len(self.squares) <= j:
            if self.lost or len(self.squares) > self.max_doublings:
                return None
            q, s = self.squares[-1]
            if s == -math.inf:
                self.squares.append((q, s))
                continue
            if abs(q[0]) < _LOST and self.first_column[0] != 0.0:
                self.lost = True
                return None
            self.squares.append(_normalised_l1(scipy.signal.convolve(q, q)[: self.N], 2.0 * s))
        return self.squares[j]

    def power(self, k: int) -> tuple[NDArray[np.float64], float] | None:
        """``(q, s)`` with ``p_k = q exp(s)``, ``||q||_1 = 1``; None if not computable."""
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        out: tuple[NDArray[np.float64], float] | None = None
        for j in range(k.bit_length()):
            if not (k >> j) & 1:
                continue
            sq = self._square(j)
            if sq is None:
                return None
            if sq[1] == -math.inf:
                return sq
            out = sq if out is None else _normalised_l1(scipy.signal.convolve(out[0], sq[0])[: self.N],
                                                         out[1] + sq[1])
            if out[1] == -math.inf:
                return out
        return out

    def log_bound(self, k: int) -> float | None:
        """``log b(p_k)`` (an upper bound of ``log ||A^k||_2``); None if not computable."""
        if k not in self._bounds:
            pw = self.power(k)
            if pw is None:
                return None
            q, s = pw
            self._bounds[k] = -math.inf if s == -math.inf else s + math.log(max(_power_bound(q), 1e-300))
        return self._bounds[k]

    def first_contracting_power(self) -> tuple[int | None, int]:
        """Smallest ``K = 2^j`` with ``b(p_K) < 1`` (so ``||A^K||_2 < 1``), and the largest ``K`` examined."""
        j = 0
        while True:
            lb = self.log_bound(2**j)
            if lb is None:
                return None, 2 ** max(len(self.squares) - 1, 0)
            if lb < 0.0:
                return 2**j, 2**j
            j += 1


def _normalised_l1(p: NDArray[np.float64], scale: float) -> tuple[NDArray[np.float64], float]:
    n = float(np.sum(np.abs(p)))
    if n == 0.0:
        return np.zeros_like(p), -math.inf
    if not math.isfinite(n):
        raise FloatingPointError("convolution power overflowed despite normalisation")
    out = p / n
    out[np.abs(out) < 1e-300] = 0.0
    return out, scale + math.log(n)


@dataclass
class StructuredPredictedRmsProblem(PredictedRmsProblem):
    """The predicted-RMS problem of Theorem 3 with CasADi on O(N) vectors.

    Same interface as :class:`smcilc.optim.problem.PredictedRmsProblem`; ``H`` is a
    :class:`ToeplitzLinearOperator`.  The law's update is evaluated on ``e0`` with numpy
    (its coefficient ``s`` of ``gamma``, :func:`smcilc.optim.problem.law_coefficient`), ``m = H s`` and
    ``b = H theta_hat0`` by convolution, and CasADi states ``du = gamma s + l theta_hat(e)`` and
    ``e1_hat = e + theta_hat(e) - gamma m - l b``, evaluated at ``e = e0`` like the dense problem.
    """

    def __post_init__(self) -> None:
        if not is_structured(self.H):
            raise ValueError("StructuredPredictedRmsProblem needs H as a ToeplitzLinearOperator")
        self.N = self.H.N
        self._check_settings()
        self._build()

    def _build(self) -> None:
        n = self.N
        shape = law_coefficient(self.e0, self.law, self.alpha, self.rho, self.mode)
        m, b = self.H.matvec(shape), self.H.matvec(self.theta_hat0)
        self.gamma_sym = ca.SX.sym("gamma")
        self.l_sym = ca.SX.sym("l")
        self.x = self.gamma_sym if self.one_gain else ca.vertcat(self.gamma_sym, self.l_sym)
        self.e = ca.SX.sym("e", n)
        theta_hat = ca.DM(self.K) * self.e - ca.DM(self.z0) if self.K is not None else ca.SX.zeros(n)
        l_term = 0 if self.one_gain else self.l_sym
        self.du = self.gamma_sym * ca.DM(shape) + l_term * theta_hat
        self.e1_hat = self.e + theta_hat - self.gamma_sym * ca.DM(m) - l_term * ca.DM(b)  # (34), O(N)
        self.J = ca.dot(self.e1_hat, self.e1_hat) / n
        self.grad = ca.gradient(self.J, self.x)
        self.hess, _ = ca.hessian(self.J, self.x)
        self._f = ca.Function("predicted_rms", [self.x, self.e], [self.J, self.grad, self.hess, self.e1_hat, self.du],
                              ["x", "e"], ["J", "grad", "hess", "e1_hat", "du"])


def predicted_rms_problem(H: Any, e0: ArrayLike, **settings: Any) -> PredictedRmsProblem:
    """The predicted-RMS problem for a dense or a structured ``H`` (keyword settings as the classes take)."""
    cls = StructuredPredictedRmsProblem if is_structured(H) else PredictedRmsProblem
    return cls(H, e0, **settings)
