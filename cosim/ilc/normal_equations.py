"""The regularised normal equations ``(q H^T H + c I) x = b`` of the norm-optimal and model-inverse laws.

Two solvers: ``"cholesky"`` factorises the dense normal matrix once (O(N^2) memory, O(N^2) per solve);
``"cg"`` is matrix-free conjugate gradients with only ``H v`` and ``H^T v`` (O(N log N) per iteration for a
Toeplitz H), preconditioned by T. Chan's optimal circulant approximation of H, stopping at a relative
residual of :data:`CG_RTOL`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from smcilc.cosim.ilc.lifted import DIRECT_CONVOLUTION_MAX_N, LiftedOperator, ToeplitzOperator

if TYPE_CHECKING:
    from scipy.sparse.linalg import LinearOperator

__all__ = ["CG_MAXITER", "CG_RTOL", "CHOLESKY_MAX_N", "NORMAL_SOLVERS", "NormalEquations"]

NORMAL_SOLVERS = ("auto", "cholesky", "cg")
CHOLESKY_MAX_N = 1000
"""``solver = "auto"`` factorises the N x N normal matrix up to this N and solves matrix-free above it."""
CG_RTOL = 1e-12
"""Relative residual at which the conjugate-gradient solve of the normal equations stops."""
CG_MAXITER = 5000


NEGLIGIBLE_TAIL = 2.0**-60
"""CG's products with a Toeplitz H drop the Markov parameters whose absolute sum is below this fraction of all
of theirs (below the rounding of any product): a decaying plant's FFTs get shorter (N + its effective length)."""


def _normal_product(H: ToeplitzOperator, q: float, c: float):
    """``v -> q H^T H v + c v`` by real FFTs of length >= N + m - 1, m the Markov parameters' effective length.

    The first N samples of ``h * v`` and of the matching correlation need no more than that length when
    ``h_i = 0`` for ``i >= m``; the parameters dropped sum to at most :data:`NEGLIGIBLE_TAIL` of ``sum |h_i|``.
    """
    import scipy.fft

    h, n = H.markov, H.n
    tail = np.cumsum(np.abs(h)[::-1])[::-1]  # tail[i] = sum_{j >= i} |h_j|
    kept = np.flatnonzero(tail > NEGLIGIBLE_TAIL * tail[0])
    m = int(kept[-1]) + 1 if kept.size else 1
    length = scipy.fft.next_fast_len(n + m - 1, real=True)
    h_hat = scipy.fft.rfft(h[:m], length)
    h_conj = np.conj(h_hat)

    def product(v: np.ndarray) -> np.ndarray:
        v = np.ravel(v)
        hv = scipy.fft.irfft(h_hat * scipy.fft.rfft(v, length), length)[:n]
        return q * scipy.fft.irfft(h_conj * scipy.fft.rfft(hv, length), length)[:n] + c * v

    return product, m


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


class NormalEquations:
    """Solve ``(q H^T H + c I) x = b`` repeatedly for one ``H``.

    Parameters
    ----------
    H : LiftedOperator
    q, c : float
        ``q > 0``, ``c > 0``.
    solver : {"auto", "cholesky", "cg"}
        ``"auto"``: Cholesky for N <= :data:`CHOLESKY_MAX_N`, else CG.
    what : str
        The law, named in the error when CG does not converge.

    Attributes
    ----------
    solver : str
        The solver used.
    dense : ndarray or None
        ``H`` as a dense matrix (Cholesky only).
    effective_length : int
        Markov parameters used by CG's products with a Toeplitz H (N unless the tail is negligible).
    """

    def __init__(self, H: LiftedOperator, q: float, c: float, solver: str = "auto", what: str = "ILC") -> None:
        if solver not in NORMAL_SOLVERS:
            raise ValueError(f"solver must be one of {NORMAL_SOLVERS}, got {solver!r}")
        for name, value in (("q", q), ("c", c)):
            if not (math.isfinite(float(value)) and float(value) > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        self.q, self.c, self.what = float(q), float(c), what
        self.n = H.n
        self.solver = solver if solver != "auto" else ("cholesky" if H.n <= CHOLESKY_MAX_N else "cg")
        self._H = H
        self.dense = None
        self.effective_length = H.n
        import scipy.linalg  # here, not at the top: most campaigns never load scipy (see smcilc.cosim.ilc.lifted)
        from scipy.sparse.linalg import LinearOperator

        if self.solver == "cholesky":
            self.dense = H.toarray()
            normal = self.q * (self.dense.T @ self.dense) + self.c * np.eye(H.n)
            self._factor = scipy.linalg.cho_factor(normal)
        else:
            qq, cc = self.q, self.c

            def normal(v: np.ndarray) -> np.ndarray:
                v = np.ravel(v)
                return qq * H.rmatvec(H.matvec(v)) + cc * v

            if isinstance(H, ToeplitzOperator) and H.n > DIRECT_CONVOLUTION_MAX_N:
                normal, self.effective_length = _normal_product(H, qq, cc)
            self._normal = LinearOperator(H.shape, matvec=normal, dtype=float)
            self._preconditioner = (_circulant_preconditioner(H.markov, qq, cc) if isinstance(H, ToeplitzOperator)
                                    else None)

    def solve(self, b: np.ndarray) -> tuple[np.ndarray, int]:
        """``x`` and the CG iterations taken (0 with Cholesky).

        Raises
        ------
        RuntimeError
            CG did not reach :data:`CG_RTOL` in :data:`CG_MAXITER` iterations.
        """
        if self.solver == "cholesky":
            import scipy.linalg

            return scipy.linalg.cho_solve(self._factor, b), 0
        count = [0]

        def tick(_x) -> None:
            count[0] += 1

        from scipy.sparse.linalg import cg

        x, info = cg(self._normal, b, rtol=CG_RTOL, atol=0.0, maxiter=CG_MAXITER, M=self._preconditioner,
                     callback=tick)
        if info != 0:
            residual = float(np.linalg.norm(self._normal.matvec(x) - b) / max(np.linalg.norm(b), 1e-300))
            raise RuntimeError(f"{self.what}: conjugate gradients did not reach relative residual {CG_RTOL:g} in "
                               f"{CG_MAXITER} iterations (reached {residual:.3g}); raise the regularisation")
        return x, count[0]
