"""Lifted (super-vector) form of a SISO discrete-time LTI plant.

Conventions (paper eqs. (4)-(7)) for a trial of ``N`` samples:

- ``u_k = [u(0), ..., u(N-1)]`` and ``tau_k = [tau(0), ..., tau(N-1)]``;
- ``y_k = [y(1), ..., y(N)]`` and ``e_k = y_d - y_k``;
- ``y_k = H u_k + omega_k`` with ``omega_k = H0 x0 + Htau tau_k``, where ``H`` is the
  lower-triangular Toeplitz matrix of the Markov parameters ``h_i = C A^i Bu``
  (``H[i, j] = h_{i-j}`` for ``i >= j``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

__all__ = [
    "free_response_matrix",
    "lifted_matrix",
    "markov_parameters",
    "rms",
    "simulate_lifted",
]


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
    return scipy.linalg.toeplitz(h, np.zeros_like(h))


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


def rms(e: ArrayLike) -> float:
    """Root mean square ``sqrt(mean(e**2))`` of an error trajectory."""
    arr = np.asarray(e, dtype=float)
    if arr.size == 0:
        raise ValueError("rms of an empty array is undefined")
    return float(np.sqrt(np.mean(arr**2)))
