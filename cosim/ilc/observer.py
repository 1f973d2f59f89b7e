"""Disturbance observer of the paper, eq. (9), in lifted form.

``theta_hat_k = K e_k - z_k`` and ``z_{k+1} = z_k + K (-H du_k + theta_hat_k)``,
with ``K = diag(k_1, ..., k_N)`` and ``|1 - k_i| < 1`` (i.e. ``0 < k_i < 2``).
``theta_hat_k`` estimates ``theta_k = omega_k - omega_{k+1}``, the trial-to-trial change
of the lumped disturbance.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.lifted import LiftedOperator, as_lifted_operator

__all__ = ["DisturbanceObserver"]


class DisturbanceObserver:
    """Trial-domain disturbance observer (paper eq. (9)).

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Lifted plant matrix (only ``H @ du`` is used: O(N log N) for a Toeplitz operator).
    gains : float or array_like, shape (N,)
        Diagonal of ``K``; a scalar is used for every sample. Each gain must satisfy
        ``|1 - k_i| < 1``.
    z0 : array_like, shape (N,), optional
        Initial observer state ``z_0`` (zeros by default; the paper leaves it unstated).

    Raises
    ------
    ValueError
        If a gain violates ``|1 - k_i| < 1`` (the message names it) or shapes mismatch.

    Notes
    -----
    Call :meth:`estimate` with ``e_k`` and then :meth:`advance` with the applied
    ``du_k``, once per trial.
    """

    def __init__(self, H: LiftedOperator | ArrayLike, gains: float | ArrayLike, z0: ArrayLike | None = None) -> None:
        h = as_lifted_operator(H)
        n = h.n
        k = np.asarray(gains, dtype=float)
        if k.ndim == 0:
            k = np.full(n, float(k))
        if k.shape != (n,):
            raise ValueError(f"observer gains must be a scalar or length {n}, got shape {k.shape}")
        bad = np.flatnonzero(~(np.abs(1.0 - k) < 1.0))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"observer gain k[{i}] = {float(k[i])!r} violates |1 - k_i| < 1 (need 0 < k_i < 2)")
        z = np.zeros(n) if z0 is None else np.array(z0, dtype=float)
        if z.shape != (n,):
            raise ValueError(f"z0 must have length {n}, got shape {z.shape}")
        self._H = h
        self._k = k
        self._z0 = z.copy()
        self._z = z
        self._theta_hat: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        """Trial length ``N``."""
        return self._k.size

    @property
    def gains(self) -> np.ndarray:
        """Diagonal of ``K`` (copy)."""
        return self._k.copy()

    def estimate(self, e: ArrayLike) -> np.ndarray:
        """Return ``theta_hat_k = K e_k - z_k`` and keep it for :meth:`advance`.

        Parameters
        ----------
        e : array_like, shape (N,)
            Tracking error ``e_k`` of the trial just run.

        Returns
        -------
        numpy.ndarray, shape (N,)
            Estimate ``theta_hat_k``.
        """
        err = np.asarray(e, dtype=float)
        if err.shape != self._k.shape:
            raise ValueError(f"e must have length {self.n_samples}, got shape {err.shape}")
        self._theta_hat = self._k * err - self._z
        return self._theta_hat.copy()

    def advance(self, du: ArrayLike) -> None:
        """Update ``z_{k+1} = z_k + K (-H du_k + theta_hat_k)``.

        Parameters
        ----------
        du : array_like, shape (N,)
            Input correction ``du_k`` applied for the next trial.

        Raises
        ------
        RuntimeError
            If :meth:`estimate` was not called for this trial.
        """
        if self._theta_hat is None:
            raise RuntimeError("DisturbanceObserver.advance called before estimate for this trial")
        d = np.asarray(du, dtype=float)
        if d.shape != self._k.shape:
            raise ValueError(f"du must have length {self.n_samples}, got shape {d.shape}")
        self._z = self._z + self._k * (-self._H.matvec(d) + self._theta_hat)
        self._theta_hat = None

    def state(self) -> np.ndarray:
        """Current observer state ``z_k`` (copy)."""
        return self._z.copy()

    def restore(self, z: ArrayLike) -> None:
        """Continue from a :meth:`state` taken between two trials (e.g. from a checkpoint)."""
        state = np.array(z, dtype=float)
        if state.shape != self._k.shape:
            raise ValueError(f"z must have length {self.n_samples}, got shape {state.shape}")
        self._z, self._theta_hat = state, None

    def parameters(self) -> dict:
        """JSON-able observer settings (gains and initial state)."""
        return {"gains": self._k.tolist(), "z0": self._z0.tolist()}
