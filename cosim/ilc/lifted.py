"""Lifted (super-vector) form of a discrete-time LTI plant (SISO; block-lifted with several channels).

Conventions (paper eqs. (4)-(7)) for a trial of ``N`` samples:

- ``u_k = [u(0), ..., u(N-1)]`` and ``tau_k = [tau(0), ..., tau(N-1)]``;
- ``y_k = [y(1), ..., y(N)]`` and ``e_k = y_d - y_k``;
- ``y_k = H u_k + omega_k`` with ``omega_k = H0 x0 + Htau tau_k``, where ``H`` is the
  lower-triangular Toeplitz matrix of the Markov parameters ``h_i = C A^i Bu``
  (``H[i, j] = h_{i-j}`` for ``i >= j``).

``H`` is held as a :class:`LiftedOperator`: :class:`ToeplitzOperator` keeps only the
first column (O(N) memory; ``H v`` and ``H^T v`` by convolution, FFT-based in
O(N log N) for long trials) and is what a linear time-invariant plant gets;
:class:`DenseOperator` keeps the N x N matrix, for time-varying or nonlinear plants,
up to :func:`dense_limit_bytes` (``DENSE_LIMIT_BYTES`` by default, or
``$SMCILC_DENSE_MAX_MB``), beyond which an :class:`~smcilc.cosim.errors.InputError` names N
and the memory needed.  A plant with m inputs and p outputs has an (N p) x (N m) ``H``:
:class:`BlockToeplitzOperator` (its N Markov blocks, O(N m p)) or a rectangular :class:`DenseOperator`.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.errors import InputError

if TYPE_CHECKING:
    from scipy.sparse.linalg import LinearOperator

# scipy is imported where it is used: a short campaign (direct convolution) never loads it, which keeps the
# start of the FMU's worker process short (measured in benchmarks/README.md, "Worker start")

__all__ = [
    "DENSE_LIMIT_BYTES",
    "BlockToeplitzOperator",
    "DenseOperator",
    "LiftedOperator",
    "ToeplitzOperator",
    "as_lifted_operator",
    "block_lifted_matrix",
    "check_dense_memory",
    "dense_limit_bytes",
    "energy",
    "format_bytes",
    "free_response_matrix",
    "lifted_matrix",
    "markov_parameters",
    "rms",
    "simulate_lifted",
]

DENSE_LIMIT_BYTES = 2**30
"""Default ceiling (1 GiB) on one dense N x N float64 matrix, i.e. N <= 11585."""

DIRECT_CONVOLUTION_MAX_N = 512
"""Toeplitz products use direct convolution up to this N and FFT convolution above it."""


def _state_matrix(A: ArrayLike) -> np.ndarray:
    a = np.asarray(A, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"A must be a square matrix, got shape {a.shape}")
    return a


def _vector(v: ArrayLike, nx: int, name: str) -> np.ndarray:
    """Return a SISO input/output matrix (shape (nx,), (nx, 1) or (1, nx)) as 1-D."""
    arr = np.asarray(v, dtype=float)
    if arr.size != nx or (arr.ndim == 2 and 1 not in arr.shape) or arr.ndim > 2:
        raise ValueError(f"{name} must hold {nx} entries as a vector (SISO), got shape {arr.shape}")
    return arr.reshape(nx)


def markov_parameters(A: ArrayLike, B: ArrayLike, C: ArrayLike, n: int) -> np.ndarray:
    """Markov parameters ``h_i = C A^i B`` of a SISO plant.

    Parameters
    ----------
    A : array_like, shape (nx, nx)
        State matrix.
    B : array_like, shape (nx,) or (nx, 1)
        Input (or disturbance) matrix.
    C : array_like, shape (nx,) or (1, nx)
        Output matrix.
    n : int
        Number of parameters to return.

    Returns
    -------
    numpy.ndarray, shape (n,)
        ``h_0, ..., h_{n-1}``.
    """
    a = _state_matrix(A)
    nx = a.shape[0]
    b = _vector(B, nx, "B")
    c = _vector(C, nx, "C")
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    markov = np.empty(n)
    v = b.copy()
    for i in range(n):
        markov[i] = c @ v
        v = a @ v
    return markov


def lifted_matrix(markov: ArrayLike) -> np.ndarray:
    """Lower-triangular Toeplitz matrix of Markov parameters.

    Parameters
    ----------
    markov : array_like, shape (N,)
        ``h_0, ..., h_{N-1}``.

    Returns
    -------
    numpy.ndarray, shape (N, N)
        ``H`` with ``H[i, j] = h_{i-j}`` for ``i >= j`` and zero above the diagonal.
    """
    h = np.asarray(markov, dtype=float)
    if h.ndim != 1:
        raise ValueError(f"markov must be one-dimensional, got shape {h.shape}")
    import scipy.linalg

    return scipy.linalg.toeplitz(h, np.zeros_like(h))


def dense_limit_bytes() -> int:
    """The ceiling on one dense N x N matrix: ``$SMCILC_DENSE_MAX_MB`` MiB if set, else 1 GiB.

    Raises
    ------
    InputError
        If the environment variable is not a positive number.
    """
    text = os.environ.get("SMCILC_DENSE_MAX_MB")
    if text is None:
        return DENSE_LIMIT_BYTES
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"environment variable SMCILC_DENSE_MAX_MB: expected a positive number of MiB, got {text!r}")
    return int(value * 2**20)


def format_bytes(nbytes: float) -> str:
    """``nbytes`` as B, KiB, MiB or GiB with one decimal."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.1f} {unit}"
    return f"{int(nbytes)} B"


def check_dense_memory(n: int, why: str, remedy: str = "", outputs: int = 1, inputs: int = 1) -> None:
    """Refuse a dense (N p) x (N m) float64 matrix above :func:`dense_limit_bytes`.

    Parameters
    ----------
    n : int
        Trial length N.
    why : str
        Why a dense matrix is needed (ends up in the message).
    remedy : str
        A further way out, appended to the message.
    outputs, inputs : int
        p and m of a plant with several channels (1 for a SISO plant: an N x N matrix).

    Raises
    ------
    InputError
        Naming N, the memory needed and the ceiling.
    """
    rows, columns = n * outputs, n * inputs
    need, limit = 8 * rows * columns, dense_limit_bytes()
    if need > limit:
        channels = "" if outputs == inputs == 1 else f" ({outputs} outputs x {inputs} inputs)"
        raise InputError(
            f"N = {n}: {why} needs a dense {rows} x {columns} matrix{channels} of {format_bytes(need)}, above the "
            f"ceiling of {format_bytes(limit)}; "
            f"raise it with SMCILC_DENSE_MAX_MB{', ' if remedy else ' or '}shorten the horizon"
            + (f", or {remedy}" if remedy else ""))


class LiftedOperator:
    """The lifted plant matrix ``H`` (N x N, lower triangular) as an operator.

    ``H @ v`` (or :meth:`matvec`) and :meth:`rmatvec` (``H^T v``) are all that the laws, the
    observer and the gain design use; :meth:`toarray` (and ``numpy.asarray(H)``) builds the
    dense matrix, refused above :func:`dense_limit_bytes`.

    A plant with m inputs and p outputs has an (N p) x (N m) block lower-triangular ``H`` acting on lifted
    vectors stacked sample by sample (time-major): ``v[t m + j] = u_j(t)``, ``y[t p + i] = y_i(t)``, i.e.
    ``u.reshape(-1)`` of a (N, m) array; block (t, s) is the p x m Markov block ``G_{t-s}``.

    Attributes
    ----------
    kind : str
        ``"toeplitz"``, ``"block_toeplitz"`` or ``"dense"``.
    n : int
        Trial length N.
    inputs, outputs : int
        m and p (1 for a SISO plant).
    """

    kind: str = ""
    n: int = 0
    inputs: int = 1
    outputs: int = 1

    @property
    def shape(self) -> tuple[int, int]:
        """``(N p, N m)``: ``(N, N)`` for a SISO plant."""
        return (self.n * self.outputs, self.n * self.inputs)

    @property
    def dtype(self) -> np.dtype:
        """Always float64."""
        return np.dtype(np.float64)

    def _vector(self, v: ArrayLike, size: int | None = None) -> np.ndarray:
        arr = np.asarray(v, dtype=float)
        size = self.n if size is None else size
        if arr.shape != (size,):
            raise ValueError(f"H is {self.shape[0]} x {self.shape[1]}; cannot apply it to shape {arr.shape}")
        return arr

    def matvec(self, v: ArrayLike) -> np.ndarray:
        """``H v`` for a lifted input of length N m."""
        return self._matvec(self._vector(v, self.shape[1]))

    def rmatvec(self, v: ArrayLike) -> np.ndarray:
        """``H^T v`` for a lifted output of length N p."""
        return self._rmatvec(self._vector(v, self.shape[0]))

    def __matmul__(self, v: ArrayLike) -> np.ndarray:
        return self.matvec(v)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        arr = self.toarray()
        return arr if dtype is None else arr.astype(dtype, copy=False)

    def aslinearoperator(self) -> LinearOperator:
        """A :class:`scipy.sparse.linalg.LinearOperator` with the same products (for scipy solvers)."""
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator(self.shape, matvec=self._matvec, rmatvec=self._rmatvec, dtype=float)

    def summary(self) -> dict:
        """JSON-able description: kind, N and the bytes held."""
        return {"kind": self.kind, "N": self.n, "bytes": int(self.nbytes)}

    # implemented by the subclasses
    nbytes: int = 0

    def _matvec(self, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _rmatvec(self, v: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def diagonal(self) -> np.ndarray:
        """The diagonal of ``H`` (length N)."""
        raise NotImplementedError

    def max_abs(self) -> float:
        """``max |H[i, j]|``."""
        raise NotImplementedError

    def first_column(self) -> np.ndarray:
        """``H[:, 0]``: the Markov parameters ``h_0..h_{N-1}`` of a time-invariant plant."""
        raise NotImplementedError

    def toarray(self) -> np.ndarray:
        """The dense N x N matrix (refused above :func:`dense_limit_bytes`)."""
        raise NotImplementedError


class ToeplitzOperator(LiftedOperator):
    """Lower-triangular Toeplitz ``H`` kept as its first column (the Markov parameters).

    ``H v`` is the first N samples of the convolution ``h * v`` and ``H^T v`` the matching
    correlation: by direct summation for N <= :data:`DIRECT_CONVOLUTION_MAX_N`, else by real FFTs
    of length >= 2N - 1 (O(N log N) time, O(N) memory: the transform of ``h`` is computed once).

    Parameters
    ----------
    markov : array_like, shape (N,)
        ``h_0, ..., h_{N-1}``.
    """

    kind = "toeplitz"

    def __init__(self, markov: ArrayLike) -> None:
        h = np.array(markov, dtype=float)
        if h.ndim != 1 or h.size == 0:
            raise ValueError(f"markov must be a non-empty one-dimensional array, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("markov parameters must be finite")
        h.setflags(write=False)
        self.markov = h
        self.n = h.size
        self._fft_len = 0
        self._h_hat = None
        if self.n > DIRECT_CONVOLUTION_MAX_N:
            import scipy.fft

            self._fft_len = scipy.fft.next_fast_len(2 * self.n - 1, real=True)
            self._h_hat = scipy.fft.rfft(h, self._fft_len)
        self.nbytes = h.nbytes + (0 if self._h_hat is None else self._h_hat.nbytes)

    def _matvec(self, v: np.ndarray) -> np.ndarray:
        if self._h_hat is None:
            return np.convolve(self.markov, v)[: self.n]
        import scipy.fft as fft

        return fft.irfft(self._h_hat * fft.rfft(v, self._fft_len), self._fft_len)[: self.n]

    def _rmatvec(self, v: np.ndarray) -> np.ndarray:
        if self._h_hat is None:
            return np.convolve(self.markov, v[::-1])[: self.n][::-1].copy()
        import scipy.fft as fft

        return fft.irfft(np.conj(self._h_hat) * fft.rfft(v, self._fft_len), self._fft_len)[: self.n]

    def diagonal(self) -> np.ndarray:
        return np.full(self.n, self.markov[0])

    def max_abs(self) -> float:
        return float(np.max(np.abs(self.markov)))

    def first_column(self) -> np.ndarray:
        return self.markov.copy()

    def toarray(self) -> np.ndarray:
        check_dense_memory(self.n, "a dense copy of the Toeplitz H")
        return lifted_matrix(self.markov)


class DenseOperator(LiftedOperator):
    """``H`` held as a dense N x N matrix (time-varying or nonlinear plants), or (N p) x (N m) with channels.

    Parameters
    ----------
    H : array_like, shape (N p, N m)
        The lifted matrix (square for a SISO plant).
    copy : bool, default True
        Copy ``H``; False keeps a read-only view of a float64 array (the caller must not change it).
    inputs, outputs : int
        m and p of a plant with several channels (see :class:`LiftedOperator` for the stacking).
    """

    kind = "dense"

    def __init__(self, H: ArrayLike, copy: bool = True, inputs: int = 1, outputs: int = 1) -> None:
        h = np.array(H, dtype=float) if copy else np.asarray(H, dtype=float).view()
        n = h.shape[0] // outputs if h.ndim == 2 else 0
        if h.ndim != 2 or h.size == 0 or h.shape != (n * outputs, n * inputs):
            what = "square matrix" if inputs == outputs == 1 else f"(N {outputs}) x (N {inputs}) matrix"
            raise ValueError(f"H must be a non-empty {what}, got shape {h.shape}")
        h.setflags(write=False)  # on the copy or on a view: the caller's array stays writable
        self.matrix = h
        self.n, self.inputs, self.outputs = n, int(inputs), int(outputs)
        self.nbytes = h.nbytes

    def _matvec(self, v: np.ndarray) -> np.ndarray:
        return self.matrix @ v

    def _rmatvec(self, v: np.ndarray) -> np.ndarray:
        return self.matrix.T @ v

    def diagonal(self) -> np.ndarray:
        return np.diag(self.matrix).copy()

    def max_abs(self) -> float:
        return float(np.max(np.abs(self.matrix)))

    def first_column(self) -> np.ndarray:
        if self.inputs == self.outputs == 1:
            return self.matrix[:, 0].copy()
        return self.matrix[:, : self.inputs].reshape(self.n, self.outputs, self.inputs).copy()

    def toarray(self) -> np.ndarray:
        return self.matrix


class BlockToeplitzOperator(LiftedOperator):
    """Block lower-triangular Toeplitz ``H`` of a plant with m inputs and p outputs, kept as its Markov blocks.

    ``markov[k]`` is the p x m block ``G_k`` (``markov[k, i, j]``: output i's response at sample k to an impulse
    on input j), O(N m p) memory.  ``H v`` is a sum of p m convolutions: direct for N <=
    :data:`DIRECT_CONVOLUTION_MAX_N`, else by real FFTs of length >= 2N - 1 (the transforms of the blocks computed
    once, products frequency by frequency), O(N m p log N).  Lifted vectors are time-major (see
    :class:`LiftedOperator`).

    Parameters
    ----------
    markov : array_like, shape (N, p, m)
        ``G_0, ..., G_{N-1}``.
    """

    kind = "block_toeplitz"

    def __init__(self, markov: ArrayLike) -> None:
        g = np.array(markov, dtype=float)
        if g.ndim != 3 or g.size == 0:
            raise ValueError(f"markov must be a non-empty array of shape (N, p, m), got shape {g.shape}")
        if not np.all(np.isfinite(g)):
            raise ValueError("markov parameters must be finite")
        g.setflags(write=False)
        self.markov = g
        self.n, self.outputs, self.inputs = g.shape
        self._fft_len = 0
        self._g_hat = None
        if self.n > DIRECT_CONVOLUTION_MAX_N:
            import scipy.fft

            self._fft_len = scipy.fft.next_fast_len(2 * self.n - 1, real=True)
            self._g_hat = scipy.fft.rfft(g, self._fft_len, axis=0)
        self.nbytes = g.nbytes + (0 if self._g_hat is None else self._g_hat.nbytes)

    def _matvec(self, v: np.ndarray) -> np.ndarray:
        n, p, m = self.markov.shape
        x = v.reshape(n, m)
        if self._g_hat is None:
            y = np.zeros((n, p))
            for i in range(p):
                for j in range(m):
                    y[:, i] += np.convolve(self.markov[:, i, j], x[:, j])[:n]
            return y.reshape(-1)
        import scipy.fft as fft

        x_hat = fft.rfft(x, self._fft_len, axis=0)
        return fft.irfft(np.einsum("fij,fj->fi", self._g_hat, x_hat), self._fft_len, axis=0)[:n].reshape(-1)

    def _rmatvec(self, v: np.ndarray) -> np.ndarray:
        n, p, m = self.markov.shape
        w = v.reshape(n, p)
        if self._g_hat is None:
            x = np.zeros((n, m))
            for i in range(p):
                for j in range(m):
                    x[:, j] += np.convolve(self.markov[:, i, j], w[::-1, i])[:n][::-1]
            return x.reshape(-1)
        import scipy.fft as fft

        w_hat = fft.rfft(w, self._fft_len, axis=0)
        return fft.irfft(np.einsum("fij,fi->fj", np.conj(self._g_hat), w_hat), self._fft_len, axis=0)[:n].reshape(-1)

    def block(self, i: int, j: int) -> ToeplitzOperator:
        """The SISO channel pair input j -> output i: a :class:`ToeplitzOperator` of ``markov[:, i, j]``."""
        return ToeplitzOperator(self.markov[:, i, j])

    def diagonal(self) -> np.ndarray:
        raise NotImplementedError("a block-lifted H has p x m diagonal blocks: markov[0]")

    def max_abs(self) -> float:
        return float(np.max(np.abs(self.markov)))

    def first_column(self) -> np.ndarray:
        """The Markov blocks ``G_0 .. G_{N-1}``, shape (N, p, m) (the first block column)."""
        return self.markov.copy()

    def toarray(self) -> np.ndarray:
        n, p, m = self.markov.shape
        check_dense_memory(n, "a dense copy of the block-Toeplitz H", outputs=p, inputs=m)
        return block_lifted_matrix(self.markov)


def block_lifted_matrix(markov: ArrayLike) -> np.ndarray:
    """The (N p) x (N m) block lower-triangular Toeplitz matrix of Markov blocks (time-major stacking).

    Parameters
    ----------
    markov : array_like, shape (N, p, m)
        ``G_0, ..., G_{N-1}``.

    Returns
    -------
    numpy.ndarray, shape (N p, N m)
        Block (t, s) is ``G_{t-s}`` for ``t >= s`` and zero above the block diagonal.
    """
    g = np.asarray(markov, dtype=float)
    n, p, m = g.shape
    out = np.zeros((n, p, n, m))
    for k in range(n):
        t = np.arange(k, n)
        out[t, :, t - k, :] = g[k]
    return out.reshape(n * p, n * m)


def as_lifted_operator(H: ArrayLike | LiftedOperator) -> LiftedOperator:
    """``H`` as a :class:`LiftedOperator`: operators pass through, arrays become a :class:`DenseOperator` view."""
    return H if isinstance(H, LiftedOperator) else DenseOperator(H, copy=False)


def free_response_matrix(A: ArrayLike, C: ArrayLike, N: int) -> np.ndarray:
    """Free-response matrix ``H0`` mapping ``x0`` to ``y(1..N)``.

    Parameters
    ----------
    A : array_like, shape (nx, nx)
        State matrix.
    C : array_like, shape (nx,) or (1, nx)
        Output matrix.
    N : int
        Number of samples in a trial.

    Returns
    -------
    numpy.ndarray, shape (N, nx)
        Rows ``C A^1, ..., C A^N``.
    """
    a = _state_matrix(A)
    nx = a.shape[0]
    row = _vector(C, nx, "C")
    h0 = np.empty((N, nx))
    for i in range(N):
        row = row @ a
        h0[i] = row
    return h0


def simulate_lifted(
    A: ArrayLike,
    Bu: ArrayLike,
    Btau: ArrayLike,
    C: ArrayLike,
    x0: ArrayLike,
    u: ArrayLike,
    tau: ArrayLike | None = None,
) -> np.ndarray:
    """Simulate one trial by time-domain recursion (independent reference).

    ``x(t+1) = A x(t) + Bu u(t) + Btau tau(t)``, ``y(t+1) = C x(t+1)``,
    ``t = 0..N-1``, ``x(0) = x0``.

    Parameters
    ----------
    A, Bu, Btau, C : array_like
        Plant matrices (SISO; ``Bu``, ``Btau``, ``C`` as vectors).
    x0 : array_like, shape (nx,)
        Initial state.
    u : array_like, shape (N,)
        Input samples ``u(0..N-1)``.
    tau : array_like, shape (N,), optional
        Disturbance samples ``tau(0..N-1)``; zero when omitted.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Output samples ``y(1..N)``.
    """
    a = _state_matrix(A)
    nx = a.shape[0]
    bu = _vector(Bu, nx, "Bu")
    btau = _vector(Btau, nx, "Btau")
    c = _vector(C, nx, "C")
    x = _vector(x0, nx, "x0").copy()
    u = np.asarray(u, dtype=float)
    if u.ndim != 1:
        raise ValueError(f"u must be one-dimensional, got shape {u.shape}")
    tau = np.zeros_like(u) if tau is None else np.asarray(tau, dtype=float)
    if tau.shape != u.shape:
        raise ValueError(f"tau must have shape {u.shape}, got {tau.shape}")
    y = np.empty_like(u)
    for t in range(u.size):
        x = a @ x + bu * u[t] + btau * tau[t]
        y[t] = c @ x
    return y


BLAS_DOT_MAX_N = 10_000
""":func:`energy` uses the BLAS dot product up to this length (where OpenBLAS's ddot is single-threaded)."""


def energy(e: np.ndarray) -> float:
    """``||e||^2 = e . e`` of a 1-D float array, the Lyapunov function of the ILC laws.

    Up to :data:`BLAS_DOT_MAX_N` samples by the BLAS dot product; above it by ``numpy.einsum``
    (single-threaded): a longer BLAS dot product wakes BLAS worker threads, which on a loaded
    machine cost milliseconds per call (measured: 9.8 ms instead of 0.3 ms at N = 10^5).
    """
    if e.size <= BLAS_DOT_MAX_N:
        return float(e @ e)
    return float(np.einsum("i,i->", e, e))


def rms(e: ArrayLike) -> float:
    """Root mean square ``sqrt(mean(e**2))`` of an error trajectory."""
    arr = np.asarray(e, dtype=float)
    if arr.size == 0:
        raise ValueError("rms of an empty array is undefined")
    return float(np.sqrt(np.mean(arr**2)))
