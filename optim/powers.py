"""Norms of the powers ``(I - gamma H)^k``: contraction, Gelfand estimate and transient growth.

Computed by repeated squaring with a running log-scale (``A^(2^j) = M_j exp(s_j)``,
``||M_j||_2 = 1``), so neither overflow nor underflow limits the number of trials; powers
that are not powers of two are products of the stored squares (binary powering).

Nothing here reads the diagonal of ``A``: for a lower-triangular ``A`` the results are
tied to it only through the rigorous relations used by :func:`smcilc.optim.theorem_checks.check_theorem1`,
``rho(A)^k <= ||A^k||_2 <= sum_(j<N) C(k, j) rho^(k-j) ||L||_2^j`` (``L`` the strictly lower
part), which fail when ``A`` is not triangular.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["MatrixPowers", "TransientGrowth", "golden_max", "log_triangular_power_bound", "norm2", "transient_growth"]

_LOST_DIAGONAL = 1e-250  # below this (relative to ||M_j|| = 1) the diagonal is about to underflow
_EXACT_WINDOW = 64  # transient growth: every k up to this is evaluated


def norm2(M: NDArray[np.float64]) -> float:
    """Spectral norm ``||M||_2`` of a square matrix.

    Computed as the square root of the largest eigenvalue of the symmetric ``M M'``, which is
    accurate to rounding for the largest singular value and several times cheaper than an SVD.

    Parameters
    ----------
    M : numpy.ndarray
        Square matrix.

    Returns
    -------
    float
    """
    G = M @ M.T
    return float(math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (G + G.T))[-1]), 0.0)))


@dataclass
class MatrixPowers:
    """Log-scaled powers of a square matrix ``A``.

    Parameters
    ----------
    A : numpy.ndarray
        Square matrix.
    max_doublings : int
        Largest ``j`` for which ``A^(2^j)`` is formed.

    Attributes
    ----------
    squares : list of (numpy.ndarray, float)
        ``(M_j, s_j)`` with ``A^(2^j) = M_j exp(s_j)`` and ``||M_j||_2 = 1`` (``M_j = 0``,
        ``s_j = -inf`` once a power vanishes exactly).
    lost : bool
        True when squaring stopped because the diagonal of ``M_j`` fell below 1e-250 (the
        spectrum of a triangular matrix would underflow); later powers are not formed.
    """

    A: NDArray[np.float64]
    max_doublings: int = 48
    squares: list[tuple[NDArray[np.float64], float]] = field(default_factory=list, init=False)
    lost: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.A = np.asarray(self.A, dtype=float)
        self.squares.append(_normalised(self.A, 0.0))

    def log_norm_power_of_two(self, j: int) -> float | None:
        """``log ||A^(2^j)||_2``; ``None`` if it cannot be formed (``lost`` or beyond the limit)."""
        while len(self.squares) <= j:
            if self.lost or len(self.squares) > self.max_doublings:
                return None
            M, s = self.squares[-1]
            if s == -math.inf:
                self.squares.append((M, s))
                continue
            if np.max(np.abs(np.diag(M))) < _LOST_DIAGONAL and np.any(np.diag(self.A)):
                self.lost = True
                return None
            self.squares.append(_normalised(M @ M, 2.0 * s))
        return self.squares[j][1]

    def log_norm(self, k: int) -> float | None:
        """``log ||A^k||_2`` for ``k >= 1`` by binary powering; ``None`` if not computable."""
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        P: NDArray[np.float64] | None = None
        scale = 0.0
        for j in range(k.bit_length()):
            if not (k >> j) & 1:
                continue
            if self.log_norm_power_of_two(j) is None:
                return None
            M, s = self.squares[j]
            if s == -math.inf:
                return -math.inf
            if P is None:
                P, scale = M, s
            else:
                P, scale = _normalised(P @ M, scale + s)
                if scale == -math.inf:
                    return -math.inf
        return scale

    def first_contracting_power(self) -> tuple[int | None, int]:
        """Smallest ``K = 2^j`` with ``||A^K||_2 < 1``, and the largest ``K`` examined.

        Returns
        -------
        tuple
            ``(K or None, K_examined)``.
        """
        j = 0
        while True:
            ln = self.log_norm_power_of_two(j)
            if ln is None:
                return None, 2 ** (len(self.squares) - 1)
            if ln < 0.0:
                return 2**j, 2**j
            j += 1


def _normalised(M: NDArray[np.float64], scale: float) -> tuple[NDArray[np.float64], float]:
    """``(M / ||M||_2, scale + log ||M||_2)``; entries below 1e-300 of the norm are flushed to 0.

    Flushing keeps the products out of subnormal arithmetic (orders of magnitude slower) at a
    relative change of 1e-300; the diagonal test of :class:`MatrixPowers` stops long before it
    could touch a triangular matrix's spectrum.
    """
    n = norm2(M) if np.all(np.isfinite(M)) else math.inf
    if n == 0.0:
        return np.zeros_like(M), -math.inf
    if not math.isfinite(n):
        raise FloatingPointError("matrix power overflowed despite normalisation")
    out = M / n
    out[np.abs(out) < 1e-300] = 0.0
    return out, scale + math.log(n)


def log_triangular_power_bound(k: int, rho: float, norm_lower: float, n: int) -> float:
    """``log sum_(j<min(n, k+1)) C(k, j) rho^(k-j) ||L||^j``: bound of ``||A^k||_2`` for triangular ``A``.

    ``A = D + L`` with ``D`` diagonal (``max|D| = rho``) and ``L`` strictly lower-triangular:
    every product of ``k`` factors with ``n`` or more ``L`` vanishes, and the ``C(k, j)``
    products with ``j`` factors ``L`` have norm at most ``rho^(k-j) ||L||^j``.

    Parameters
    ----------
    k : int
        Power.
    rho : float
        Largest modulus on the diagonal.
    norm_lower : float
        ``||L||_2``.
    n : int
        Matrix size.

    Returns
    -------
    float
        The logarithm of the bound (``-inf`` if it is 0).
    """
    terms = []
    for j in range(min(n, k + 1)):
        if rho == 0.0 and j < k:
            continue
        if norm_lower == 0.0 and j > 0:
            break
        t = math.lgamma(k + 1) - math.lgamma(j + 1) - math.lgamma(k - j + 1)
        t += (k - j) * math.log(rho) if k > j else 0.0
        t += j * math.log(norm_lower) if j else 0.0
        terms.append(t)
    if not terms:
        return -math.inf
    top = max(terms)
    return top + math.log(sum(math.exp(t - top) for t in terms))


@dataclass(frozen=True)
class TransientGrowth:
    """Worst amplification ``max_(k>=1) ||A^k||_2`` and where it peaks.

    Attributes
    ----------
    factor : float
        The maximum (``inf`` when the powers never contract: learning diverges).
    trial : int or None
        The ``k`` where it peaks (``None`` with ``factor = inf``).
    contracting_power : int or None
        First ``K = 2^j`` with ``||A^K|| < 1``; beyond ``K`` no power exceeds the maximum
        over ``k <= K`` (``||A^(k+K)|| <= ||A^K|| ||A^k||``).
    exact : bool
        True when every ``k <= K`` was evaluated; otherwise the peak was located on the powers
        of two and refined by golden-section search on the integers (assumes ``||A^k||`` is
        unimodal near its peak).
    lower_bound : bool
        True when the search could not reach a contracting power (``factor`` is then only the
        largest value seen).
    upper_bound : bool
        True when ``factor`` bounds the norms from above instead of evaluating them (a structured
        ``H`` at large N, :mod:`smcilc.optim.structured`).
    """

    factor: float
    trial: int | None
    contracting_power: int | None
    exact: bool
    lower_bound: bool
    upper_bound: bool = False

    def to_dict(self) -> dict:
        """JSON-able fields."""
        out = {"factor": self.factor, "trial": self.trial, "contracting_power": self.contracting_power,
               "exact": self.exact, "lower_bound": self.lower_bound}
        if self.upper_bound:
            out["upper_bound"] = True
        return out


def transient_growth(powers: MatrixPowers, diverges: bool) -> TransientGrowth:
    """Compute ``max_k ||A^k||_2`` (see :class:`TransientGrowth`).

    Parameters
    ----------
    powers : MatrixPowers
        Powers of ``A = I - gamma H``.
    diverges : bool
        The Theorem 1 verdict that the powers do not contract (``factor = inf`` then).

    Returns
    -------
    TransientGrowth
    """
    K, examined = powers.first_contracting_power()
    if diverges and K is None:
        return TransientGrowth(math.inf, None, None, False, False)
    top_k = examined if K is None else K
    window = min(top_k, _EXACT_WINDOW)
    memo: dict[int, float] = {}
    M, s = _normalised(powers.A, 0.0)  # successive products A^k for the exact window
    for k in range(1, window + 1):
        memo[k] = s
        if k < window:
            M, s = _normalised(M @ powers.A, s)

    def value(k: int) -> float:
        if k not in memo:
            ln = powers.log_norm(k)
            memo[k] = -math.inf if ln is None else ln
        return memo[k]

    best_k = max(range(1, window + 1), key=value)
    exact = top_k <= _EXACT_WINDOW
    if not exact:
        j_best = max(range(top_k.bit_length()), key=lambda j: value(2**j))
        if value(2**j_best) > value(best_k):
            lo, hi = max(window, 2 ** max(j_best - 1, 0)), min(top_k, 2 ** (j_best + 1))
            k_ref = golden_max(value, lo, hi)
            best_k = max((best_k, k_ref, 2**j_best), key=value)
    return TransientGrowth(math.exp(value(best_k)), best_k, K, exact, K is None)


def golden_max(f, lo: int, hi: int) -> int:
    """Integer maximiser of a unimodal ``f`` on ``[lo, hi]`` by golden-section search."""
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    while b - a > 3:
        c = int(round(b - invphi * (b - a)))
        d = int(round(a + invphi * (b - a)))
        if c == d:
            d = c + 1
        if f(c) >= f(d):
            b = d
        else:
            a = c
    return max(range(a, b + 1), key=f)
