"""The frequency response ``G(e^{jw})`` of a plant from its identified Markov parameters.

An N-sample trial identifies ``h_0..h_{N-1}`` only.  The symbol of those N terms is not the plant's: for
a slow pole the missing tail is large (the injection plant, pole 0.996, at N = 200: the N-term symbol's
``sup |1 - gamma G|`` is 1.1388 where the plant's gives 1.0067), and for an integrator the N-term symbol is
a Dirichlet kernel where the plant's is ``h / (1 - e^{-jw})``.  :func:`plant_symbol` therefore extends the
sequence by the shortest linear recurrence ``h_i = a_1 h_{i-1} + ... + a_p h_{i-p}`` that fits it (an LTI
plant's Markov parameters obey one of order n_x) when its roots are inside or on the unit circle, in closed
form: the tail beyond ``h_{N-1}`` has the transform ``C(z) / A(z)`` with ``A(z) = 1 - sum a_i z^-i`` and
``C`` from the last p terms, so ``G(z) = sum_{i<N} h_i z^-i + z^-N C(z) / A(z)`` (a root on the circle,
an integrator, makes G infinite at that frequency only; the grid is offset by half a step so that it
never lands on ``w = 0``).  Otherwise (a root outside, or no recurrence fits) it keeps the N terms and says
so.

Either way the symbol is of a sequence whose first N terms are the identified ones, so for a Toeplitz
section ``T_N`` of a law's map the maximum bounds the finite trial's operator norm (``||T_N(f)||_2 <=
sup |f|`` for every bounded symbol ``f`` with those coefficients): it is a design rule for the trial, and
with the tail it is also the plant's frequency response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.fir import dtft_on_grid, frequency_grid

__all__ = ["MAX_RECURRENCE_ORDER", "PlantSymbol", "plant_symbol"]

MAX_RECURRENCE_ORDER = 8
"""Largest order of the linear recurrence fitted to the Markov parameters."""
RECURRENCE_RTOL = 1e-6
"""A recurrence fits when its residual is below this fraction of the Markov parameters' norm."""
MAX_RADIUS = 1.0 + 1e-9
"""A fitted recurrence extends the tail only when its roots are inside this radius (on the circle: marginal)."""


@dataclass(frozen=True)
class PlantSymbol:
    """``G(e^{jw})`` on a grid ``w`` of ``[0, pi]``.

    Attributes
    ----------
    w : ndarray
        Frequencies (rad per sample) ``pi (k + 1/2) / n``, ``k = 0..n-1``: inside ``(0, pi)``.
    values : ndarray of complex
        ``G`` at ``w``.
    extended : bool
        True when the tail beyond the N identified terms was extended by a fitted stable recurrence.
    how : str
        One line: which sequence the symbol is of.
    order : int or None
        Order of the fitted recurrence.
    """

    w: np.ndarray
    values: np.ndarray
    extended: bool
    how: str
    order: int | None = None


def _fit_recurrence(h: np.ndarray) -> tuple[np.ndarray, int] | None:
    """The shortest ``h_i = a_1 h_{i-1} + ... + a_p h_{i-p}`` fitting ``h`` (least squares), or None."""
    scale = float(np.linalg.norm(h))
    if scale == 0.0:
        return None
    for p in range(1, MAX_RECURRENCE_ORDER + 1):
        rows = h.size - p
        if rows < 2 * p + 2:
            return None
        X = np.column_stack([h[p - k - 1: h.size - k - 1] for k in range(p)])
        a, *_ = np.linalg.lstsq(X, h[p:], rcond=None)
        if np.linalg.norm(X @ a - h[p:]) <= RECURRENCE_RTOL * scale:
            return a, p
    return None


def plant_symbol(markov: ArrayLike, n_freq: int = 2048, extend: bool = True) -> PlantSymbol:
    """``G(e^{jw}) = sum_i h_i e^{-jwi}`` on ``n_freq`` points of ``(0, pi)``, the tail extended when it fits.

    Parameters
    ----------
    markov : array_like, shape (N,)
        Identified Markov parameters (aligned: ``h_0`` is the first non-zero one).
    n_freq : int
        Grid points, ``w = pi (k + 1/2) / n_freq``.
    extend : bool
        Try to extend the tail (False: the N-term symbol).
    """
    h = np.asarray(markov, dtype=float)
    n = h.size
    w = frequency_grid(n_freq)
    zinv = np.exp(-1j * w)
    values = dtft_on_grid(h, np.arange(n), n_freq)
    how, order, extended = f"the {n} identified Markov parameters (N-term symbol)", None, False
    fit = _fit_recurrence(h) if extend else None
    if fit is not None:
        a, p = fit
        roots = np.roots(np.concatenate([[1.0], -a]))
        radius = float(np.max(np.abs(roots))) if roots.size else 0.0
        if radius <= MAX_RADIUS:
            # A(z) T(z) = C(z): c_k = sum_{i=k+1..p} a_i h_{N+k-i}, k = 0..p-1
            c = np.array([sum(a[i - 1] * h[n + k - i] for i in range(k + 1, p + 1)) for k in range(p)])
            tail = np.polynomial.polynomial.polyval(zinv, c) / np.polynomial.polynomial.polyval(
                zinv, np.concatenate([[1.0], -a]))
            values = values + np.exp(-1j * n * w) * tail
            extended, order = True, p
            kind = "on the unit circle (marginal)" if radius > 1.0 - 1e-9 else f"{radius:.6g}"
            how = (f"the {n} identified Markov parameters extended by their fitted order-{p} recurrence (largest root "
                   f"{kind})")
        else:
            how += f" (the fitted order-{p} recurrence has a root of modulus {radius:.6g}: no bounded tail)"
    return PlantSymbol(w=w, values=values, extended=extended, how=how, order=order)
