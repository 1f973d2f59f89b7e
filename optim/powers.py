"""Norms of the powers ``(I - gamma H)^k`` (or of any trial map): contraction and the Gelfand estimate.

Computed by repeated squaring with a running log-scale (``A^(2^j) = M_j exp(s_j)``,
``||M_j||_2 = 1``), so neither overflow nor underflow limits the number of trials; powers
that are not powers of two are products of the stored squares (binary powering).

Nothing here reads the diagonal of ``A``: for a lower-triangular ``A`` the results are
tied to it only through the rigorous relations used by :func:`smcilc.optim.theorem_checks.check_theorem1`,
``rho(A)^k <= ||A^k||_2 <= sum_(j<N) C(k, j) rho^(k-j) ||L||_2^j`` (``L`` the strictly lower
part), which fail when ``A`` is not triangular.  The transient growth (every integer power) is
:mod:`smcilc.optim.growth`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

__all__ = ["MatrixPowers", "log_triangular_power_bound", "norm2", "triangular_relations"]

_LOST_DIAGONAL = 1e-250  # below this (relative to ||M_j|| = 1) the diagonal is about to underflow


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
    scale = float(np.max(np.abs(M))) if M.size else 0.0
    if scale == 0.0 or not math.isfinite(scale):
        return scale
    S = M / scale  # entries of order 1: the Gram matrix neither overflows nor loses the small ones
    G = S @ S.T
    G = 0.5 * (G + G.T)
    n = G.shape[0]
    top = None
    if n >= 64:  # only the largest eigenvalue (bisection, LAPACK ?syevx): several times cheaper than all of them
        try:
            top = float(scipy.linalg.eigvalsh(G, subset_by_index=[n - 1, n - 1], driver="evx")[0])
        except np.linalg.LinAlgError:
            top = None  # ?syevx gave up: all eigenvalues instead
    if top is None:
        top = float(np.linalg.eigvalsh(G)[-1])
    return scale * float(math.sqrt(max(top, 0.0)))


@dataclass
class MatrixPowers:
    """Log-scaled powers of a square matrix ``A``.

    Parameters
    ----------
    A : numpy.ndarray
        Square matrix.
    max_doublings : int
        Largest ``j`` for which ``A^(2^j)`` is formed.
    watch_diagonal : bool
        Stop squaring when the diagonal of a power is about to underflow (a triangular ``A``, whose
        spectrum is its diagonal); False for a matrix whose diagonal says nothing about its spectrum.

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
    watch_diagonal: bool = True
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
            if self.watch_diagonal and np.max(np.abs(np.diag(M))) < _LOST_DIAGONAL and np.any(np.diag(self.A)):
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


def triangular_relations(powers: MatrixPowers, rho: float, norm_strict: float, rtol: float, name: str = "A",
                         lower_side: bool = True) -> tuple[list[str], int | None]:
    """Check ``rho^k <= ||A^k||_2 <= B_k`` on the powers of two formed; ``(relations broken, first K with B_K < 1)``.

    ``A`` is (unitarily similar to) a triangular matrix whose diagonal has largest modulus ``rho`` and whose
    strictly triangular part has norm ``norm_strict`` (:func:`log_triangular_power_bound`).  ``lower_side``
    False skips ``rho^k <= ||A^k||`` and the vanishing test (a computed Schur form's ``rho`` may sit above the
    powers' by rounding).  The returned ``K`` (``None`` when ``rho >= 1`` or beyond ``2^399``) is where the
    bound alone proves contraction.
    """
    n = powers.A.shape[0]
    broken: list[str] = []
    log_rho = math.log(rho) if rho > 0 else -math.inf
    for j in range(len(powers.squares)):
        k, ln = 2**j, powers.squares[j][1]
        if ln == -math.inf:
            if rho > 0 and lower_side:
                broken.append(f"||{name}^{k}|| = 0 although the diagonal gives rho = {rho:.6g} > 0")
            break
        if lower_side and ln < k * log_rho - rtol * (1.0 + abs(k * log_rho)):
            broken.append(f"||{name}^{k}||^(1/{k}) = {math.exp(ln / k):.6g} < rho = {rho:.6g}")
        bound = log_triangular_power_bound(k, rho, norm_strict, n)
        if ln > bound + rtol * (1.0 + abs(bound)):
            broken.append(f"||{name}^{k}|| exceeds the triangular bound (log {ln:.6g} > {bound:.6g})")
    k_bound = None
    if rho < 1.0:
        k_bound = next((2**j for j in range(400) if log_triangular_power_bound(2**j, rho, norm_strict, n) < 0.0), None)
    return broken, k_bound
