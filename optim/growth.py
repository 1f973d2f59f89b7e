"""Transient growth ``max_(k>=1) ||M^k||_2`` of a law's trial map, in log space, exact where affordable.

Every power ``k = 1, 2, ...`` is formed in turn -- by multiplication for a dense ``M``, by truncated
convolution of the first column for a lower-triangular Toeplitz ``M`` (:func:`toeplitz_growth`) --
scaled so that nothing overflows or underflows, until a power is proven to contract
(``||M^K||_2 < 1``: then no later power exceeds the largest one before ``K``, since
``||M^(K+j)|| <= ||M^K|| ||M^j||``) or a work budget is spent.  At each ``k`` a cheap lower bound
(``||M^k v||`` for a unit ``v`` carried along as a warm-started power iteration) and a cheap upper
bound (the Frobenius norm; the l1 norm of the first column for Toeplitz) bracket the norm.  The
expensive quantity -- the exact 2-norm (dense), the frequency-domain bound (Toeplitz) -- is computed
only at the powers whose cheap upper bound reaches the largest lower bound (branch and bound), so a
dense peak is the exact ``max_k ||M^k||_2`` over *every* integer ``k``, not only powers of two.

When the budget ends before a power contracts, the largest value seen (including the exact norms
of the powers of two, :class:`smcilc.optim.powers.MatrixPowers`) is a lower bound and
``||M^(qW + r)|| <= ||M^(qW)|| max_(r<=W) ||M^r||`` (``W`` the powers walked) an upper bound: the
answer is a bracket, never a guess.  Values are natural logarithms internally and ``log10`` in the
certificate, so a growth of ``1e500`` is reported, not an overflow.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smcilc.optim.powers import MatrixPowers, norm2

__all__ = ["TransientGrowth", "dense_growth", "describe_growth", "format_log10", "toeplitz_growth"]

WORK_BUDGET = 1.0e9
"""Floating-point operations the walk over the dense powers may spend (a fraction of a second on one core)."""
MAX_STEPS = 8192
"""At most this many powers are walked, whatever the matrix size (the Python loop's own cost)."""
_MIN_STEPS = 64
DIRECT_MAX_N = 2048
"""Up to this N the convolution powers of a Toeplitz map are direct, above it by FFT."""
_GRID_PRODUCTS = 4096  # upper bound past the walk: at most this many products of M^W
_MEMORY = 64e6  # bytes of stored candidate powers
_LN10 = math.log(10.0)


def format_log10(log10_value: float | None, digits: int = 4) -> str:
    """``1.234e+56``-style text of ``10 ** log10_value`` without overflow (``inf``, ``0`` at the ends)."""
    if log10_value is None or math.isnan(log10_value):
        return "n/a"
    if log10_value == math.inf:
        return "inf"
    if log10_value == -math.inf:
        return "0"
    if abs(log10_value) < 300:
        return f"{10.0 ** log10_value:.{digits}g}"
    exponent = math.floor(log10_value)
    return f"{10.0 ** (log10_value - exponent):.{digits - 1}f}e{exponent:+d}"


@dataclass(frozen=True)
class TransientGrowth:
    """The worst amplification ``max_k ||M^k||_2`` and where it peaks (logs: natural).

    Attributes
    ----------
    log_factor : float
        ``log`` of the reported value: the exact peak (``exact``), else the lower (``lower_bound``) or
        upper end (``upper_bound``) of a bracket; ``inf`` when the map diverges, ``-inf`` for ``M = 0``.
    trial : int or None
        The ``k`` where the reported value is attained.
    contracting_power : int or None
        A ``k`` with ``||M^k||_2 < 1`` (the first the walk proved; ``None``: none proven).
    exact : bool
        The reported value is ``max_k ||M^k||_2`` over every integer ``k``.
    lower_bound, upper_bound : bool
        The reported value is a lower / an upper bound of the peak; ``log_other`` is the other end.
    log_other : float or None
        The other end of the bracket (``None``: not bounded on that side).
    diverges : bool
        The powers grow without bound (``rho(M) >= 1``); ``log_factor = inf``.
    walked : int
        Powers formed one by one (every ``k <= walked`` was bracketed).
    within : TransientGrowth or None
        The same search restricted to ``k <= trials - 1``, the powers a campaign of ``trials`` trials
        applies (``None`` when not asked).
    """

    log_factor: float
    trial: int | None
    contracting_power: int | None
    exact: bool
    lower_bound: bool
    upper_bound: bool = False
    log_other: float | None = None
    diverges: bool = False
    walked: int = 0
    within: TransientGrowth | None = None
    trials: int | None = None

    @property
    def factor(self) -> float:
        """``exp(log_factor)`` (``inf`` beyond the float range)."""
        return math.exp(self.log_factor) if self.log_factor < 709.0 else math.inf

    @property
    def log10_factor(self) -> float:
        """``log10`` of the reported value."""
        return self.log_factor / _LN10

    def bound(self) -> float:
        """``log`` of an upper bound of the peak (``inf`` when unknown): what a co-simulation may reach."""
        if self.exact or self.upper_bound:
            return self.log_factor
        return self.log_other if self.log_other is not None else math.inf

    def to_dict(self) -> dict[str, Any]:
        """JSON-able fields (``factor`` is ``inf`` beyond the float range: read ``log10_factor``)."""
        out: dict[str, Any] = {
            "factor": self.factor, "log10_factor": self.log10_factor, "trial": self.trial,
            "contracting_power": self.contracting_power, "exact": self.exact, "lower_bound": self.lower_bound,
            "upper_bound": self.upper_bound, "diverges": self.diverges, "powers_walked": self.walked,
            "log10_other_bound": None if self.log_other is None else self.log_other / _LN10,
        }
        if self.within is not None:
            out["within_trials"] = {"trials": self.trials, **{k: v for k, v in self.within.to_dict().items()
                                                            if k not in ("within_trials", "diverges")}}
        return out


def describe_growth(d: dict[str, Any], symbol: str = "M") -> str:
    """One line for a :meth:`TransientGrowth.to_dict` record (CLI and report)."""
    if d.get("diverges"):
        return f"unbounded: ||{symbol}^k||_2 grows without bound (the learning diverges)"
    if d.get("trial") is None:
        return "not applicable"
    value = format_log10(d["log10_factor"])
    other = format_log10(d.get("log10_other_bound"))
    if d.get("exact"):
        text = f"max_k ||{symbol}^k||_2 = {value} at trial {d['trial']}"
    elif d.get("upper_bound"):
        text = (f"||{symbol}^k||_2 <= {value} for every k (largest bound at trial {d['trial']}"
                + ("" if d.get("log10_other_bound") is None else f"; the peak is at least {other}") + ")")
    else:
        text = (f"max_k ||{symbol}^k||_2 >= {value} (seen at trial {d['trial']}; "
                + ("not bounded above" if d.get("log10_other_bound") is None else f"at most {other}")
                + f"; powers walked one by one up to {d.get('powers_walked')})")
    w = d.get("within_trials")
    if w and w.get("trial") is not None and not (d.get("exact") and w.get("trial") == d["trial"]):
        text += (f"; within the campaign's {w['trials']} trials: {format_log10(w['log10_factor'])}"
                 f" at trial {w['trial']}" + ("" if w.get("exact") else " (bound)"))
    return text


class _Item:
    """One power stored for refinement: its payload and, once computed, its refined ``(lower, upper)``."""

    __slots__ = ("k", "payload", "refined")

    def __init__(self, k: int, payload: Any) -> None:
        self.k, self.payload, self.refined = k, payload, None


class _Peak:
    """Branch and bound for ``max_k ||M^k||_2`` over the powers it is shown (natural logs).

    ``refine`` gives a power's ``(lower, upper)`` tighter than the cheap pair it was shown with; ``mid``, when
    given, a cheaper upper bound between the two, used first to prune the powers ``refine`` must see.
    """

    def __init__(self, refine: Callable[[Any], tuple[float, float]], capacity: int, exact: bool,
                 mid: Callable[[Any], float] | None = None) -> None:
        self.refine, self.mid = refine, mid
        self.capacity = max(4, capacity)
        self.exact_refine = exact
        self.lower, self.lower_k = -math.inf, None
        self.top = -math.inf  # the largest cheap upper bound shown: bounds every power shown
        self.items: list[tuple[float, _Item]] = []
        self.dropped = -math.inf  # largest upper bound dropped for lack of room

    def wants(self, k: int, lower: float, upper: float) -> bool:
        """Record the cheap bounds of power ``k``; True if it may be the peak (keep it with :meth:`keep`)."""
        if lower > self.lower:
            self.lower, self.lower_k = lower, k
        self.top = max(self.top, upper)
        return upper >= self.lower

    def keep(self, upper: float, item: _Item) -> None:
        self.items.append((upper, item))
        if len(self.items) > 2 * self.capacity:
            self.items = [it for it in self.items if it[0] >= self.lower]
            if len(self.items) > self.capacity:
                self.items.sort(key=lambda it: it[0], reverse=True)
                self.dropped = max(self.dropped, self.items[self.capacity][0])
                del self.items[self.capacity:]

    def resolve(self) -> tuple[float, int | None, float, int | None, bool]:
        """``(log upper, k, log lower, k, exact)``: every norm shown is at most the upper bound."""
        items = [it for it in self.items if it[0] >= self.lower]
        if self.mid is not None:  # a tighter cheap bound first: most powers drop out before the expensive one
            items = [(self.mid(item.payload), item) for _, item in items]
            items = [it for it in items if it[0] >= self.lower]
        upper, upper_k = -math.inf, None
        lower, lower_k = self.lower, self.lower_k
        for coarse, item in sorted(items, key=lambda it: it[0], reverse=True):
            if coarse <= upper:
                break
            if item.refined is None:
                item.refined = self.refine(item.payload)
            lo, hi = item.refined
            if hi > upper:
                upper, upper_k = hi, item.k
            if lo > lower:
                lower, lower_k = lo, item.k
        if upper_k is None:  # nothing stored: every power shown vanished
            upper, upper_k = lower, lower_k
        exact = self.exact_refine and self.dropped <= upper
        return max(upper, self.dropped), upper_k, lower, lower_k, exact


def _show(trackers: list[_Peak | None], k: int, lower: float, upper: float, payload: Callable[[], Any]) -> _Item | None:
    """Show power ``k`` to every tracker; the payload is materialised once, for those that keep it."""
    keepers = [t for t in trackers if t is not None and t.wants(k, lower, upper)]
    if not keepers:
        return None
    item = _Item(k, payload())
    for t in keepers:
        t.keep(upper, item)
    return item


def _steps(cost_per_step: float, budget: float = WORK_BUDGET) -> int:
    return int(min(MAX_STEPS, max(_MIN_STEPS, budget / max(cost_per_step, 1.0))))


def _result(peak: _Peak, walked: int, K: int | None, contracted: bool, extra_upper: float | None,
            exact_values: bool) -> TransientGrowth:
    if not contracted and exact_values:  # a lower bound: the cheap lower bounds are all it can be (no refinement)
        return TransientGrowth(peak.lower, peak.lower_k, K, False, True, log_other=extra_upper, walked=walked)
    upper, upper_k, lower, lower_k, exact = peak.resolve()
    if contracted:
        if exact:
            return TransientGrowth(upper, upper_k, K, True, False, walked=walked)
        return TransientGrowth(upper, upper_k, K, False, False, upper_bound=True,
                               log_other=lower if lower > -math.inf else None, walked=walked)
    return TransientGrowth(upper, upper_k, K, False, False, upper_bound=extra_upper is not None,
                           log_other=extra_upper, walked=walked)


def _exact(payload: tuple[NDArray[np.float64], float]) -> tuple[float, float]:
    P, s = payload
    n = norm2(P)
    v = s + math.log(n) if n > 0.0 else -math.inf
    return v, v


@dataclass
class _Walk:
    """The outcome of :func:`_walk`: the trackers, the first power proven not to exceed 1, the last power formed."""

    peak: _Peak
    within: _Peak | None
    K: int | None
    walked: int
    last_power: tuple[NDArray[np.float64], float]


def _walk(first: NDArray[np.float64], step: Callable[[NDArray[np.float64]], NDArray[np.float64]],
          size: Callable[[NDArray[np.float64]], float], lower_of: Callable[[NDArray[np.float64]], float],
          refine: Callable[[Any], tuple[float, float]], exact: bool, capacity: int, steps: int,
          last: int | None, mid: Callable[[Any], float] | None = None) -> _Walk:
    """Form every power ``k = 1..steps`` (``P_k = step(P_(k-1))``, scaled to ``size(P_k) = 1``, a norm bounding
    the 2-norm above), show each to the trackers with its cheap bounds, and stop at the first power proven not
    to exceed 1: by its cheap bound, or by ``refine`` on a doubling schedule once the lower bound is below 1."""
    peak = _Peak(refine, capacity, exact, mid)
    within = _Peak(refine, capacity, exact, mid) if last is not None and last >= 1 else None
    P, s = first.copy(), 0.0
    K, walked, next_refine, gap = None, 0, 1, 1
    for k in range(1, steps + 1):
        if k > 1:
            P = step(P)
        f = size(P)
        walked = k
        if f == 0.0:  # this power and every later one vanish
            K = k
            break
        P /= f
        P[np.abs(P) < 1e-300] = 0.0
        s += math.log(f)
        lw = lower_of(P)
        lower = s + math.log(lw) if lw > 0.0 else -math.inf
        item = _show([peak, within if last is not None and k <= last else None], k, lower, s,
                     lambda P=P, s=s: (P.copy(), s))
        if s < 0.0:
            K = k
            break
        if lower < 0.0 and k >= next_refine:  # the norm may be below 1: prove it (doubling schedule)
            if item is None:
                item = _Item(k, (P, s))
            if item.refined is None:
                item.refined = refine(item.payload)
            if item.refined[1] < 0.0 or (exact and item.refined[1] <= 0.0):
                K = k
                break
            gap *= 2
            next_refine = k + gap
    return _Walk(peak, within, K, walked, (P, s))


def _confirmed(K: int | None, log_norm: Callable[[int], float | None] | None) -> int | None:
    """``K`` if an independent computation (the powers of two, by squaring) agrees that ``||A^K|| <= 1``.

    A long walk accumulates rounding that a large transient amplifies (an error of one ulp at the peak grows
    like the transient while the power itself decays); where the squares disagree, no contraction is claimed.
    """
    if K is None or log_norm is None:
        return K
    ln = log_norm(K)
    return K if ln is not None and ln <= 1e-9 else None


def _lower_toeplitz(A: NDArray[np.float64]) -> bool:
    """``A`` is exactly lower-triangular Toeplitz (every diagonal constant, nothing above the diagonal)."""
    if np.any(np.triu(A, 1)):
        return False
    n = A.shape[0]
    idx = np.subtract.outer(np.arange(n), np.arange(n))
    return bool(np.array_equal(A, np.where(idx >= 0, A[np.clip(idx, 0, n - 1), 0], 0.0)))


def dense_growth(A: NDArray[np.float64], trials: int | None = None, diverges: bool = False,
                 powers: MatrixPowers | None = None) -> TransientGrowth:
    """Transient growth of a dense square ``A`` (module docstring).

    The walk stops at the first power proven not to exceed 1 (Frobenius norm below 1, or the exact
    2-norm, computed on a doubling schedule once the power iteration sees the norm below 1): from there
    ``||A^(K+j)|| <= ||A^j||``, so the peak lies before ``K``.

    Parameters
    ----------
    A : numpy.ndarray
        The trial map.
    trials : int, optional
        Also bracket ``max_(k <= trials - 1) ||A^k||_2`` (:attr:`TransientGrowth.within`).
    diverges : bool
        The convergence verdict says ``rho(A) >= 1`` (then the peak is infinite).
    powers : MatrixPowers, optional
        The powers of two of ``A`` already formed (exact values past the walk).

    Returns
    -------
    TransientGrowth
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    if _lower_toeplitz(A):  # every LTI plant's P-type map: the powers by convolution, exact norms where they matter
        g = toeplitz_growth(A[:, 0].copy(), trials, diverges, exact=True,
                            log_norm=None if powers is None else powers.log_norm)
        if g.lower_bound and powers is not None:  # the exact powers of two past the walk raise the lower bound
            K2, _ = powers.first_contracting_power()
            top = len(powers.squares) if K2 is None else K2.bit_length()
            j = max(range(top), key=lambda i: powers.squares[i][1])
            if powers.squares[j][1] > g.log_factor:
                g = TransientGrowth(powers.squares[j][1], 2**j, K2, False, True, walked=g.walked, within=g.within,
                                    trials=g.trials)
        return g
    last = None if trials is None else trials - 1
    steps = _steps(2.0 * n**3 + 10.0 * n * n)
    steps = max(steps, min(last or 0, 4 * steps))  # the campaign's own powers, exactly where affordable
    if diverges:  # the peak is infinite: only the campaign's own powers are worth walking
        steps = max(1, min(steps, last or 1))
    v = np.random.default_rng(0).standard_normal(n)
    v /= np.linalg.norm(v)
    state = {"v": v}

    def lower_of(P: NDArray[np.float64]) -> float:  # ||P v|| for the unit v of a warm-started power iteration
        w = P @ state["v"]
        z = P.T @ w
        nz = float(np.linalg.norm(z))
        if nz > 0.0:
            state["v"] = z / nz
        return float(np.linalg.norm(w))

    wk = _walk(A, lambda P: P @ A, lambda P: float(np.linalg.norm(P)), lower_of, _exact, True,
               int(_MEMORY / (8.0 * n * n)), steps, last)
    peak, K, W = wk.peak, _confirmed(wk.K, None if powers is None else powers.log_norm), wk.walked
    P, s = wk.last_power
    settled, within_growth = _settled(wk, K, last, True, diverges, trials)
    if settled is not None:
        return settled
    # no power contracted within the walk: the exact norms of the powers of two extend the lower bound; a grid
    # of M^W bounds above
    K2 = None
    if powers is not None:
        K2, _ = powers.first_contracting_power()
        top = len(powers.squares) if K2 is None else K2.bit_length()
        for j in range(top):
            ln = powers.squares[j][1]
            _show([peak], 2**j, ln, ln, lambda ln=ln: (np.ones((1, 1)), ln))
    upper = None
    if K2 is not None and K2 // W <= _GRID_PRODUCTS:
        g_upper = peak.top  # bounds every power up to W (and the powers of two shown)
        AW, sW = P.copy(), s  # A^W = AW exp(sW), ||AW||_F = 1
        G, sg = AW.copy(), sW
        grid = -math.inf
        for _ in range(K2 // W):
            grid = max(grid, sg)  # ||G||_F = 1: the Frobenius norm bounds the 2-norm above
            G = G @ AW
            f = float(np.linalg.norm(G))
            if f == 0.0:
                break
            G /= f
            sg += sW + math.log(f)
        upper = max(0.0, g_upper) + max(0.0, grid)  # ||A^(qW+r)|| <= ||A^(qW)|| ||A^r||
    return _with(_result(peak, W, K2, False, upper, True), within_growth, trials)


def _settled(wk: _Walk, K: int | None, last: int, exact: bool, diverges: bool, trials: int | None
             ) -> tuple[TransientGrowth | None, TransientGrowth | None]:
    """``(growth, within the trials)`` of a walk: the growth when a power contracted (``K``) or the map diverges,
    else ``None`` (the caller bounds it further)."""
    within = None
    if wk.within is not None:
        within = _result(wk.within, min(wk.walked, last), K, K is not None or wk.walked >= last, None, exact)
    if K is not None:
        return _with(_result(wk.peak, wk.walked, K, True, None, exact), within, trials), within
    if diverges:
        return _with(TransientGrowth(math.inf, None, None, False, False, diverges=True, walked=wk.walked),
                     within, trials), within
    return None, within


def _with(g: TransientGrowth, within: TransientGrowth | None, trials: int | None) -> TransientGrowth:
    if within is None:
        return g
    return TransientGrowth(g.log_factor, g.trial, g.contracting_power, g.exact, g.lower_bound, g.upper_bound,
                           g.log_other, g.diverges, g.walked, within, trials)


def toeplitz_growth(a: NDArray[np.float64], trials: int | None = None, diverges: bool = False,
                    exact: bool = False, log_norm: Callable[[int], float | None] | None = None) -> TransientGrowth:
    """Transient growth of the lower-triangular Toeplitz ``A`` with first column ``a``.

    ``A^k`` is the lower-triangular Toeplitz matrix of ``p_k``, the ``k``-fold convolution of ``a``
    truncated to ``N`` samples, formed in turn by FFT (``O(N log N)`` a power).  Its norm lies between
    ``||A^k v||`` (a warm-started power iteration, by convolutions) and ``||p_k||_1``.  ``exact``: the 2-norm of
    the candidate powers is computed from the dense ``T_N(p_k)`` (a dense-size ``N``), so the peak is exact;
    otherwise they are refined by ``b(p_k) = min(||p_k||_1, sup |P_k| + slack)``
    (:func:`smcilc.optim.structured.symbol_peak`) and the result is an upper bound (``upper_bound``).
    Up to :data:`DIRECT_MAX_N` samples the convolutions are direct (rounding like a matrix product), above it by
    FFT; ``log_norm(k)`` (the powers of two, by squaring) confirms the contracting power the walk found.
    """
    from smcilc.optim.structured import symbol_peak

    a = np.asarray(a, dtype=float)
    n = a.size
    m = 1 << max(1, (2 * n - 1).bit_length())
    a_hat = np.fft.rfft(a, m)
    steps = _steps(n * n if n <= DIRECT_MAX_N else 30.0 * m * math.log2(m), budget=WORK_BUDGET)
    if diverges:
        steps = max(1, min(steps, (trials or 2) - 1))
    v = np.random.default_rng(0).standard_normal(n)
    state = {"v": v / np.linalg.norm(v), "calls": 0}

    def lower_of(q: NDArray[np.float64]) -> float:
        """``||q||_2`` (the first column), and every 4th power ``||T(q) v||`` of a warm-started power iteration."""
        state["calls"] += 1
        if state["calls"] % 4:
            return float(np.linalg.norm(q))
        q_hat = np.fft.rfft(q, m)
        w = np.fft.irfft(q_hat * np.fft.rfft(state["v"], m), m)[:n]
        z = np.fft.irfft(np.conj(q_hat) * np.fft.rfft(w, m), m)[:n]  # T(q)' w: a correlation
        nz = float(np.linalg.norm(z))
        if nz > 0.0:
            state["v"] = z / nz
        return max(float(np.linalg.norm(w)), float(np.linalg.norm(q)))

    def symbol_bound(payload: tuple[NDArray[np.float64], float]) -> float:
        q, s = payload
        top, slack, _ = symbol_peak(q)
        return s + math.log(max(min(1.0, top + slack), 1e-300))

    def refine(payload: tuple[NDArray[np.float64], float]) -> tuple[float, float]:
        q, s = payload
        if exact:
            idx = np.subtract.outer(np.arange(n), np.arange(n))
            return _exact((np.where(idx >= 0, q[np.clip(idx, 0, n - 1)], 0.0), s))
        top, slack, _ = symbol_peak(q)
        lo = s + math.log(max(float(np.linalg.norm(q)), 1e-300))
        return lo, s + math.log(max(min(1.0, top + slack), 1e-300))

    last = None if trials is None else trials - 1
    capacity = int(_MEMORY / (8.0 * n)) if not exact else int(_MEMORY / (8.0 * n * n))
    if n <= DIRECT_MAX_N:
        def step(q: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.convolve(q, a)[:n]
    else:
        def step(q: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.fft.irfft(np.fft.rfft(q, m) * a_hat, m)[:n]
    wk = _walk(a, step, lambda q: float(np.sum(np.abs(q))), lower_of, refine, exact, capacity, steps, last,
               mid=symbol_bound if exact else None)
    settled, within_growth = _settled(wk, _confirmed(wk.K, log_norm), last, exact, diverges, trials)
    if settled is not None:
        return settled
    peak = wk.peak
    return _with(TransientGrowth(peak.lower, peak.lower_k, None, False, True, walked=wk.walked), within_growth,
                 trials)
