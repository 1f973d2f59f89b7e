"""Finite convolution filters on lifted signals: the Q and L filters of the ILC laws.

A filter is its taps ``c_0, ..., c_{m-1}`` and a centre ``j``: ``(F x)(t) = sum_i c_i x(t + j - i)`` with
``x`` zero outside ``0..N-1`` (``j = 0`` is causal, ``j > 0`` reads ``j`` samples ahead; a zero-phase filter
has symmetric taps and ``j = (m - 1) / 2``).  This is the record ``{"taps": [...], "center": j}`` of a law's
``trial_map`` (the campaign applies exactly the recorded taps), and its symbol is
``F(e^{jw}) = sum_i c_i e^{jw(j - i)}``.

:func:`zero_phase_lowpass` designs the Q filter (a Butterworth low-pass run forward and backward, applied
as the symmetric FIR it is), :func:`causal_inverse` the model-inverse learning filter from the Markov
parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.lifted import DIRECT_CONVOLUTION_MAX_N

__all__ = ["FFT_MIN_TAPS", "Q_TRUNCATION", "Fir", "FirOperator", "causal_inverse", "dtft_on_grid", "frequency_grid",
           "zero_phase_lowpass"]

FFT_MIN_TAPS = 32
"""A filter is applied by FFT when it has at least this many taps and N > ``DIRECT_CONVOLUTION_MAX_N``."""
Q_TRUNCATION = 1e-9
"""The forward-backward impulse response is cut where it stays below this fraction of its peak."""
MAX_Q_ORDER = 8


@dataclass(frozen=True)
class Fir:
    """A finite convolution ``(F x)(t) = sum_i c_i x(t + j - i)`` (zero outside the trial).

    Attributes
    ----------
    taps : tuple of float
        ``c_0, ..., c_{m-1}``.
    center : int
        ``j``: the tap ``c_j`` multiplies ``x(t)``.
    """

    taps: tuple[float, ...]
    center: int

    def __post_init__(self) -> None:
        taps = tuple(float(c) for c in self.taps)
        if not taps or not all(math.isfinite(c) for c in taps):
            raise ValueError(f"filter taps must be a non-empty list of finite numbers, got {self.taps!r}")
        if int(self.center) != self.center:
            raise ValueError(f"filter center must be an integer, got {self.center!r}")
        object.__setattr__(self, "taps", taps)
        object.__setattr__(self, "center", int(self.center))

    @classmethod
    def identity(cls) -> Fir:
        """``F x = x`` (``Q = 1``)."""
        return cls((1.0,), 0)

    @classmethod
    def from_dict(cls, record: dict) -> Fir:
        """The filter of a ``{"taps": [...], "center": j}`` record."""
        return cls(tuple(record["taps"]), record["center"])

    def to_dict(self) -> dict:
        """``{"taps": [...], "center": j}`` (the contract's record)."""
        return {"taps": list(self.taps), "center": self.center}

    @property
    def is_identity(self) -> bool:
        """The single tap 1 at centre 0."""
        return self.taps == (1.0,) and self.center == 0

    def scaled(self, gain: float) -> Fir:
        """``gain F``."""
        return Fir(tuple(gain * c for c in self.taps), self.center)

    def symbol(self, w: ArrayLike) -> np.ndarray:
        """``F(e^{jw}) = sum_i c_i e^{jw(j - i)}`` at the frequencies ``w`` (rad per sample)."""
        freq = np.asarray(w, dtype=float)
        shifts = self.center - np.arange(len(self.taps))
        return np.exp(1j * np.multiply.outer(freq, shifts)) @ np.asarray(self.taps)

    def symbol_on_grid(self, n_freq: int) -> np.ndarray:
        """:meth:`symbol` on :func:`frequency_grid` (one FFT)."""
        return dtft_on_grid(np.asarray(self.taps), np.arange(len(self.taps)) - self.center, n_freq)

    def matrix(self, n: int) -> np.ndarray:
        """The dense N x N matrix of the filter on an N-sample trial: ``F[t, s] = c_(t + j - s)``."""
        c = np.asarray(self.taps)
        d = np.subtract.outer(np.arange(n), np.arange(n)) + self.center
        inside = (d >= 0) & (d < c.size)
        return np.where(inside, c[np.clip(d, 0, c.size - 1)], 0.0)

    def operator(self, n: int) -> FirOperator:
        """The filter applied to N-sample trials (direct or FFT convolution)."""
        return FirOperator(self, n)


class FirOperator:
    """A :class:`Fir` on N-sample trials: ``apply(x)`` by direct convolution, or by FFT above the threshold.

    Direct when the filter has fewer than :data:`FFT_MIN_TAPS` taps or N <= ``DIRECT_CONVOLUTION_MAX_N``
    (O(N m)); else real FFTs of length >= N + m - 1 with the filter's transform computed once
    (O(N log N)).
    """

    def __init__(self, fir: Fir, n: int) -> None:
        self.fir, self.n = fir, int(n)
        self._taps = np.asarray(fir.taps)
        self._fft_len = 0
        if len(fir.taps) >= FFT_MIN_TAPS and self.n > DIRECT_CONVOLUTION_MAX_N:
            import scipy.fft

            self._fft_len = scipy.fft.next_fast_len(self.n + len(fir.taps) - 1, real=True)
            self._hat = scipy.fft.rfft(self._taps, self._fft_len)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``F x`` for one trial (length N)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"the filter acts on trials of {self.n} samples, got shape {x.shape}")
        if self.fir.is_identity:
            return x.copy()
        m = self._taps.size
        if self._fft_len:
            import scipy.fft as fft

            full = fft.irfft(self._hat * fft.rfft(x, self._fft_len), self._fft_len)[: self.n + m - 1]
        else:
            full = np.convolve(x, self._taps)  # full[s] = sum_i c_i x(s - i), s = 0..N+m-2
        # (F x)(t) = full[t + center] where 0 <= t + center <= N + m - 2, else 0
        out = np.zeros(self.n)
        lo, hi = max(0, -self.fir.center), min(self.n, self.n + m - 1 - self.fir.center)
        if lo < hi:
            out[lo:hi] = full[lo + self.fir.center: hi + self.fir.center]
        return out


def frequency_grid(n_freq: int) -> np.ndarray:
    """``w_k = pi (k + 1/2) / n_freq``, ``k = 0..n_freq-1``: the design grid, inside ``(0, pi)``."""
    return math.pi * (np.arange(int(n_freq)) + 0.5) / int(n_freq)


def dtft_on_grid(values: np.ndarray, positions: np.ndarray, n_freq: int) -> np.ndarray:
    """``sum_i v_i e^{-j w_k m_i}`` on :func:`frequency_grid` for integer positions ``m_i``, by one FFT.

    With ``w_k = 2 pi (k + 1/2) / P`` (``P = 2 n_freq``) the sum is the length-P FFT of the sequence modulated
    by ``e^{-j pi m / P}`` and folded modulo P.
    """
    period = 2 * int(n_freq)
    m = np.asarray(positions, dtype=np.int64)
    folded = np.zeros(period, dtype=complex)
    np.add.at(folded, m % period, np.asarray(values, dtype=float) * np.exp(-1j * math.pi * m / period))
    return np.fft.fft(folded)[: int(n_freq)]


def zero_phase_lowpass(order: int, cutoff: float, max_half_width: int) -> Fir:
    """The zero-phase low-pass Q: a Butterworth filter run forward and backward, as the FIR it is.

    Filtering forward and backward with the digital Butterworth filter ``B`` of the given order and cutoff
    (bilinear transform, as scipy's ``butter(order, cutoff)``) convolves with the autocorrelation of its
    impulse response, whose symbol is ``|B(e^{jw})|^2 = 1 / (1 + (tan(w/2) / tan(w_c/2))^(2 order))`` (real,
    between 0 and 1, 1/2 at the cutoff ``w_c = pi cutoff``).  The taps are that symbol's inverse transform
    (an FFT long enough that the aliased tail is below :data:`Q_TRUNCATION`), kept up to where they stay
    below :data:`Q_TRUNCATION` of the centre tap (and within ``max_half_width``: longer taps never meet an
    N-sample trial), then scaled to sum to 1 so that a constant passes unchanged.

    Parameters
    ----------
    order : int
        Butterworth order of one pass, 1..8.
    cutoff : float
        Fraction of the Nyquist frequency, ``0 < cutoff <= 1``; 1 gives ``Q = 1``.
    max_half_width : int
        Largest half-width kept (the trial length N).
    """
    if isinstance(order, bool) or int(order) != order or not 1 <= int(order) <= MAX_Q_ORDER:
        raise ValueError(f"Q filter order must be an integer in 1..{MAX_Q_ORDER}, got {order!r}")
    if not (math.isfinite(cutoff) and 0.0 < cutoff <= 1.0):
        raise ValueError(f"Q filter cutoff must satisfy 0 < cutoff <= 1 (fraction of Nyquist), got {cutoff!r}")
    if cutoff == 1.0:
        return Fir.identity()
    n = int(order)
    # the slowest pole pair decays with damping sin(pi / (2 n)) at about w_c: 30 e-folds fit in half the FFT
    decay = 1.0 / (math.pi * cutoff * math.sin(math.pi / (2 * n)))
    length = 2 ** int(min(22, max(10, math.ceil(math.log2(max(60.0 * decay, 4.0 * max_half_width))))))
    w = 2.0 * math.pi * np.arange(length // 2 + 1) / length
    ratio = np.tan(np.minimum(w, math.pi * (1 - 1e-15)) / 2.0) / math.tan(math.pi * cutoff / 2.0)
    r = np.fft.irfft(1.0 / (1.0 + ratio ** (2 * n)), length)  # r[k] = r[-k]
    big = np.flatnonzero(np.abs(r[: length // 2]) > Q_TRUNCATION * abs(r[0]))
    half = min(int(big[-1]) if big.size else 0, max(int(max_half_width) - 1, 0))
    taps = np.concatenate([r[half:0:-1], r[: half + 1]])
    taps = taps / taps.sum()
    return Fir(tuple(taps), half)


def causal_inverse(markov: ArrayLike, n_taps: int) -> Fir:
    """The first ``n_taps`` coefficients of the causal inverse ``1 / h(q)`` of the Markov parameters.

    ``g_0 = 1 / h_0``, ``g_k = -(h_1 g_{k-1} + ... + h_k g_0) / h_0``: the first column of ``H^{-1}``
    (exactly ``H^{-1}`` for ``n_taps = N``).  A non-minimum-phase plant's inverse grows; a short
    truncation is the phase-lead learning filter of a model-inverse design.
    """
    h = np.asarray(markov, dtype=float)
    n = int(n_taps)
    if n < 1:
        raise ValueError(f"n_taps must be >= 1, got {n_taps!r}")
    if h.size == 0 or h[0] == 0.0:
        raise ValueError("the causal inverse needs a non-zero first Markov parameter")
    g = np.zeros(n)
    g[0] = 1.0 / h[0]
    for k in range(1, n):
        m = min(k, h.size - 1)
        g[k] = -float(h[1: m + 1] @ g[k - 1::-1][:m]) / h[0]
    if not np.all(np.isfinite(g)):
        raise ValueError(f"the causal inverse of the Markov parameters overflows within {n} taps")
    return Fir(tuple(g), 0)
