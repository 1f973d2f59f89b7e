"""Design rules of the Q-filtered law, and what every linear law's map does on the lifted model.

**Q-filtered ILC** ``u_{k+1} = Q (u_k + L e_k)`` on an N-sample trial (``e_k = e_0 - H u_k``) has the trial map
``u_{k+1} = M u_k + Q L e_0`` with ``M = Q (I - L H)`` (the certificate's ``M = U - K H``, CONTRACT-18): the input
approaches its limit monotonically in l2 iff ``||M||_2 < 1``, and the symbol of ``M`` is ``Q (1 - L G)``.
:func:`design_qfilter`:

1. evaluates the identified symbol ``G(e^{jw})`` (:func:`~smcilc.cosim.ilc.symbol.plant_symbol`: the tail of
   the Markov parameters extended by their fitted recurrence where it is stable);
2. for each learning-filter shape -- ``L = gamma q^m`` (a lead of m samples beyond the relative degree,
   which the aligned lifted vectors already contain: m = 0 is ``gamma q^d``) and ``L = gamma h^{-1}``
   truncated to n taps (:func:`~smcilc.cosim.ilc.fir.causal_inverse`) -- and for each Q cutoff from 1 (no
   filter) down, picks the gain minimising ``max_w |Q (1 - gamma L G)|``, and keeps the highest cutoff
   (the widest band that learns) with a maximum at most ``1 - SYMBOL_MARGIN``;
3. predicts each shape's design on the lifted model (trials to the target) and ranks them: learns, then
   fewest trials, then lowest final error, then widest band;
4. takes the first in that order whose trial map is monotone on the finite trial: ``||M||_2 < 1`` exactly
   (dense, N <= :data:`FINITE_CHECK_MAX_N`), else estimated by power iteration with FFT products (a lower
   bound: the record says so) -- the zero-padded edges of a non-causal Q or L can make ``||M||_2`` exceed
   the symbol's maximum -- and reports the converged error floor that Q != 1 leaves (the fixed point
   ``u* = Q (u* + L (e_0 - H u*))``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from smcilc.cosim.ilc.filtered_laws import ModelInverseIlc, QFilterIlc
from smcilc.cosim.ilc.fir import Fir, causal_inverse, zero_phase_lowpass
from smcilc.cosim.ilc.lifted import LiftedOperator, rms
from smcilc.cosim.ilc.symbol import plant_symbol

__all__ = [
    "FINITE_CHECK_MAX_N",
    "DesignError",
    "Prediction",
    "QFilterDesign",
    "QFilterSettings",
    "design_model_inverse",
    "design_qfilter",
    "explicit_qfilter",
    "trial_map_norm",
    "filter_floor",
    "golden_minimum",
    "predict",
    "symbol_grid",
]

FINITE_CHECK_MAX_N = 400
"""Up to this N the error map's 2-norm is computed exactly (dense SVD); above it the symbol rule decides."""
SYMBOL_MARGIN = 1e-3
"""A design is accepted when ``max_w |Q (1 - L G)| <= 1 - SYMBOL_MARGIN``."""
LEADS = (0, 1, 2, 4, 8, 16)
"""Leads m (samples beyond the relative degree) tried for ``L = gamma q^m``."""
INVERSE_TAPS = (2, 4, 8, 16, 32)
"""Lengths tried for the truncated model inverse ``L = gamma h^{-1}``."""
CUTOFF_RATIO = 0.8
MIN_CUTOFF = 0.01
DIVERGED = 1e6


class DesignError(ValueError):
    """No design of the requested law meets its rule on this plant (the message says how close it came)."""


def golden_minimum(f: Callable[[float], float], lo: float, hi: float, iterations: int = 50) -> tuple[float, float]:
    """``(x, f(x))`` at the minimum of a unimodal ``f`` on ``[lo, hi]`` by golden-section search."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = f(d)
    return (c, fc) if fc <= fd else (d, fd)


def symbol_grid(n: int) -> int:
    """Frequency points of the design grid for an N-sample trial (between 1024 and 8192)."""
    return int(min(8192, max(1024, 8 * n)))


@dataclass(frozen=True)
class Prediction:
    """A law run on the lifted model from ``e_0`` (``u_0 = 0``): ``e_k = e_0 - H u_k``.

    Attributes
    ----------
    trials : int or None
        First k with ``RMS(e_k) <= target RMS(e_0)``; None when not reached within the trials run.
    target : float
    final_relative, peak_relative : float
        ``RMS(e_K) / RMS(e_0)`` after the last trial run, and the largest ratio seen.
    trials_run : int
    """

    trials: int | None
    target: float
    final_relative: float
    peak_relative: float
    trials_run: int

    def to_dict(self) -> dict:
        """JSON-able record."""
        return asdict(self)


def predict(law, H: LiftedOperator, e0: np.ndarray, max_trials: int, target: float) -> Prediction:
    """Run a fresh ``law`` (no observer) on the lifted model until ``RMS(e_k) <= target RMS(e_0)``.

    Stops after ``max_trials`` updates, or when the RMS exceeds ``1e6`` times the initial one.
    """
    r0 = rms(e0)
    e, u = np.array(e0, dtype=float), 0.0  # u takes the law's input shape (N m with several channels)
    peak = 1.0
    ratio = 1.0
    for k in range(max_trials + 1):
        ratio = rms(e) / r0 if r0 > 0 else 0.0
        peak = max(peak, ratio) if math.isfinite(ratio) else math.inf
        if ratio <= target:
            return Prediction(k, target, ratio, peak, k)
        if k == max_trials or not math.isfinite(ratio) or ratio > DIVERGED:
            return Prediction(None, target, ratio, peak, k)
        u = u + law.update(e).du
        e = e0 - H @ u
    raise AssertionError("unreachable")


def _dense(H: LiftedOperator) -> np.ndarray:
    return np.asarray(H.toarray(), dtype=float)


def _transpose(f: Fir) -> Fir:
    """The adjoint of a finite convolution: taps reversed, centre mirrored."""
    return Fir(tuple(reversed(f.taps)), len(f.taps) - 1 - f.center)


POWER_ITERATIONS = 20


def trial_map_norm(H: LiftedOperator, q_filter: Fir, l_filter: Fir) -> tuple[float, str]:
    """``||Q (I - L H)||_2``, the 2-norm of the Q-filtered law's trial map, and how it was obtained.

    Exact (dense SVD) up to :data:`FINITE_CHECK_MAX_N`; above it :data:`POWER_ITERATIONS` power iterations
    on ``M^T M`` with FFT products (a lower bound of the norm, converging from below).
    """
    n = H.n
    if n <= FINITE_CHECK_MAX_N:
        h = _dense(H)
        m = q_filter.matrix(n) @ (np.eye(n) - l_filter.matrix(n) @ h)
        return float(np.linalg.norm(m, 2)), f"exact ||Q (I - L H)||_2 of the {n}-sample trial"
    q, lf, qt, lt = (f.operator(n) for f in (q_filter, l_filter, _transpose(q_filter), _transpose(l_filter)))
    v = np.random.default_rng(0).standard_normal(n)
    v /= np.linalg.norm(v)
    value = 0.0
    for _ in range(POWER_ITERATIONS):
        mv = q.apply(v - lf.apply(H @ v))
        value = float(np.linalg.norm(mv))
        w = qt.apply(mv)
        w = w - H.rmatvec(lt.apply(w))
        size = float(np.linalg.norm(w))
        if size == 0.0 or not math.isfinite(size):
            break
        v = w / size
    return value, f"||Q (I - L H)||_2 estimated by {POWER_ITERATIONS} power iterations (a lower bound), N = {n}"


def filter_floor(H: LiftedOperator, q_filter: Fir, l_filter: Fir, e0: np.ndarray) -> tuple[float, str]:
    """``RMS(e*) / RMS(e_0)`` at the fixed point ``u* = Q (u* + L (e_0 - H u*))``, and how it was computed.

    Exact (dense solve) up to :data:`FINITE_CHECK_MAX_N`; above it GMRES on ``(I - Q (I - L H)) u* = Q L e_0``
    with FFT products, preconditioned by the inverse of the circulant approximation ``1 - Q (1 - L G)`` (the
    trial's edges, where the floor lives, are what GMRES adds to it).
    """
    n = H.n
    r0 = rms(e0)
    if q_filter.is_identity:
        return 0.0, "Q = 1: the fixed point tracks exactly (u* = H^{-1} e_0)"
    if n <= FINITE_CHECK_MAX_N:
        h = _dense(H)
        q = q_filter.matrix(n)
        u = np.linalg.solve(np.eye(n) - q @ (np.eye(n) - l_filter.matrix(n) @ h), q @ (l_filter.matrix(n) @ e0))
        return rms(e0 - h @ u) / r0, "fixed point of the lifted map, dense solve"
    import scipy.fft
    from scipy.sparse.linalg import LinearOperator, gmres

    length = scipy.fft.next_fast_len(2 * n, real=True)
    w = 2.0 * math.pi * np.arange(length // 2 + 1) / length

    def symbol(f: Fir) -> np.ndarray:  # sum_i c_i e^{jw(j - i)} at w = 2 pi k / length
        return np.exp(1j * w * f.center) * scipy.fft.rfft(np.asarray(f.taps), length)

    qw, lw = symbol(q_filter), symbol(l_filter)
    inverse = 1.0 / (1.0 - qw * (1.0 - lw * scipy.fft.rfft(H.first_column(), length)))
    qo, lo = q_filter.operator(n), l_filter.operator(n)

    def apply(v: np.ndarray) -> np.ndarray:  # (I - Q (I - L H)) v
        v = np.ravel(v)
        return v - qo.apply(v - lo.apply(H @ v))

    def precondition(v: np.ndarray) -> np.ndarray:  # the circulant approximation's inverse
        return scipy.fft.irfft(inverse * scipy.fft.rfft(np.ravel(v), length), length)[:n]

    op = LinearOperator((n, n), matvec=apply, dtype=float)
    pre = LinearOperator((n, n), matvec=precondition, dtype=float)
    u, info = gmres(op, qo.apply(lo.apply(e0)), rtol=1e-10, atol=0.0, restart=30, maxiter=20, M=pre)
    how = "fixed point of the lifted map, GMRES preconditioned by its circulant approximation"
    return rms(e0 - H @ u) / r0, how + ("" if info == 0 else " (not converged to 1e-10)")


@dataclass(frozen=True)
class QFilterSettings:
    """What the scenario fixes of a Q-filtered design (None: designed).

    Attributes
    ----------
    learning_filter : {"auto", "lead", "inverse"}
    lead : int or None
        Lead m of ``L = gamma q^m``.
    inverse_taps : int or None
        Taps of the truncated inverse.
    learning_gain : float or None
        ``gamma``.
    q_order : int
        Butterworth order of one pass.
    q_cutoff : float or None
        Fraction of Nyquist (1: no Q filter).
    """

    learning_filter: str = "auto"
    lead: int | None = None
    inverse_taps: int | None = None
    learning_gain: float | None = None
    q_order: int = 2
    q_cutoff: float | None = None


@dataclass(frozen=True)
class QFilterDesign:
    """A Q-filtered design and what it does on the identified model.

    Attributes
    ----------
    q_filter, l_filter : Fir
    shape : str
        ``"lead m"`` or ``"inverse n taps"``.
    gain : float
    q_cutoff : float
    symbol_sup : float
        ``max_w |Q (1 - L G)|`` on the design grid.
    symbol_how : str
    trial_map_norm : float
        ``||M||_2 = ||Q (I - L H)||_2`` of the finite trial (exact, or a power-iteration estimate).
    monotone_check : str
    floor : float
        Converged ``RMS(e*) / RMS(e_0)``.
    floor_how : str
    prediction : Prediction
    rejected : tuple of str
        Why other shapes lost.
    """

    q_filter: Fir
    l_filter: Fir
    shape: str
    gain: float
    q_cutoff: float
    q_order: int
    symbol_sup: float
    symbol_how: str
    trial_map_norm: float
    monotone_check: str
    floor: float
    floor_how: str
    prediction: Prediction
    rejected: tuple[str, ...] = field(default=())

    @property
    def learns(self) -> bool:
        """The prediction reached its target."""
        return self.prediction.trials is not None

    def to_dict(self) -> dict:
        """JSON-able record (the filters as ``{"taps", "center"}``)."""
        return {"Q": self.q_filter.to_dict(), "L": self.l_filter.to_dict(), "shape": self.shape, "gain": self.gain,
                "q_cutoff": self.q_cutoff, "q_order": self.q_order, "symbol_sup": self.symbol_sup,
                "symbol": self.symbol_how, "trial_map_norm": self.trial_map_norm,
                "monotone_check": self.monotone_check, "floor_relative": self.floor, "floor": self.floor_how,
                "prediction": self.prediction.to_dict(), "rejected": list(self.rejected)}


def _shapes(markov: np.ndarray, settings: QFilterSettings) -> list[tuple[str, Fir]]:
    n = markov.size
    shapes: list[tuple[str, Fir]] = []
    if settings.learning_filter in ("auto", "lead"):
        leads = [settings.lead] if settings.lead is not None else [m for m in LEADS if m < n]
        shapes += [(f"lead {m}", Fir((1.0,), m)) for m in leads]
    if settings.learning_filter in ("auto", "inverse"):
        counts = [settings.inverse_taps] if settings.inverse_taps is not None else [c for c in INVERSE_TAPS if c <= n]
        for count in counts:
            try:
                shapes.append((f"inverse {count} taps", causal_inverse(markov, count)))
            except ValueError:
                continue  # the inverse overflows: not a usable filter
    return shapes


def _cutoffs(settings: QFilterSettings, n: int) -> list[float]:
    if settings.q_cutoff is not None:
        return [settings.q_cutoff]
    out, c = [1.0], CUTOFF_RATIO
    while c >= max(MIN_CUTOFF, 2.0 / n):
        out.append(c)
        c *= CUTOFF_RATIO
    return out


def _best_gain(qw: np.ndarray, p: np.ndarray, fixed: float | None) -> tuple[float, float]:
    """The gain minimising ``max |Q (1 - gamma P)|`` (convex in gamma), or the fixed one, and that maximum."""
    def sup(gamma: float) -> float:
        return float(np.max(np.abs(qw * (1.0 - gamma * p))))

    if fixed is not None:
        return fixed, sup(fixed)
    passband = np.abs(qw) >= 0.5
    scale = float(np.max(np.abs(p[passband]))) if np.any(passband) else 0.0
    if not scale > 0.0 or not math.isfinite(scale):
        return 0.0, sup(0.0)
    return golden_minimum(sup, -3.0 / scale, 3.0 / scale)


def design_qfilter(H: LiftedOperator, e0: np.ndarray, settings: QFilterSettings, max_trials: int,
                   target: float) -> QFilterDesign:
    """Design Q and L by the rule of the module docstring.

    Parameters
    ----------
    H : LiftedOperator
        Identified lifted plant.
    e0 : ndarray
        Error of trial 0 (``u_0 = 0``).
    settings : QFilterSettings
    max_trials, target : int, float
        The prediction's budget and relative RMS target.

    Raises
    ------
    DesignError
        When no shape and cutoff meet the rule (the message gives the closest).
    """
    n = H.n
    markov = H.first_column()
    sym = plant_symbol(markov, symbol_grid(n))
    n_freq, g = sym.w.size, sym.values
    q_filters = {}
    for cutoff in _cutoffs(settings, n):
        q = zero_phase_lowpass(settings.q_order, cutoff, n)
        q_filters[cutoff] = (q, q.symbol_on_grid(n_freq).real)
    proposals = []  # (shape, unit, cutoff, gain, sup): the widest band each shape meets the symbol rule in
    notes: list[str] = []
    closest: tuple[float, str] = (math.inf, "")
    for shape, unit in _shapes(markov, settings):
        p = unit.symbol_on_grid(n_freq) * g
        for cutoff, (_q, qw) in q_filters.items():
            gain, sup = _best_gain(qw, p, settings.learning_gain)
            closest = min(closest, (sup, f"{shape}, cutoff {cutoff:.3g}: max |Q(1 - LG)| = {sup:.6g}"))
            if sup <= 1.0 - SYMBOL_MARGIN and gain != 0.0:
                proposals.append((shape, unit.scaled(gain), cutoff, gain, sup))
                break
        else:
            notes.append(f"{shape}: no cutoff meets the symbol rule")
    predicted = [(prop, predict(QFilterIlc(n, q_filters[prop[2]][0], prop[1]), H, e0, max_trials, target))
                 for prop in proposals]
    predicted.sort(key=lambda item: (item[1].trials is None, item[1].trials or 0, item[1].final_relative,
                                     -item[0][2]))
    for i, ((shape, lf, cutoff, gain, sup), pred) in enumerate(predicted):
        q = q_filters[cutoff][0]
        norm, check = trial_map_norm(H, q, lf)
        if not norm < 1.0:
            notes.append(f"{shape}, cutoff {cutoff:.3g}: ||Q (I - L H)||_2 = {norm:.6g} on the finite trial "
                         f"(symbol {sup:.6g})")
            closest = min(closest, (norm, notes[-1]))
            continue
        floor, floor_how = filter_floor(H, q, lf, e0)
        rejected = tuple(notes + [f"{s}: cutoff {c:.3g}, " + (f"{pr.trials} trials" if pr.trials is not None
                                                              else "does not reach the target")
                                  + f" (relative RMS {pr.final_relative:.3g} after {pr.trials_run})"
                                  for (s, _, c, _, _), pr in predicted[i + 1:]])
        return QFilterDesign(q, lf, shape, gain, cutoff, settings.q_order, sup, sym.how, norm, check, floor,
                             floor_how, pred, rejected)
    raise DesignError(f"no Q-filtered design is monotone on this plant: closest was {closest[1]}")


def explicit_qfilter(H: LiftedOperator, e0: np.ndarray, settings: QFilterSettings, max_trials: int,
                     target: float) -> QFilterDesign:
    """A Q-filtered law fixed by the scenario (shape, gain and cutoff given): evaluated, run as given.

    The record says whether it meets the symbol rule and is monotone on the finite trial; nothing is refused
    (as a gain given as a number is run as given).
    """
    n = H.n
    markov = H.first_column()
    sym = plant_symbol(markov, symbol_grid(n))
    (shape, unit), = _shapes(markov, settings)
    q = zero_phase_lowpass(settings.q_order, settings.q_cutoff, n)
    lf = unit.scaled(settings.learning_gain)
    sup = float(np.max(np.abs(q.symbol_on_grid(sym.w.size).real * (1.0 - lf.symbol_on_grid(sym.w.size) * sym.values))))
    norm, check = trial_map_norm(H, q, lf)
    floor, floor_how = filter_floor(H, q, lf, e0) if norm < 1.0 else (math.nan, "not monotone: no floor computed")
    pred = predict(QFilterIlc(n, q, lf), H, e0, max_trials, target)
    return QFilterDesign(q, lf, shape, settings.learning_gain, settings.q_cutoff, settings.q_order, sup, sym.how,
                         norm, check if norm < 1.0 else f"NOT monotone, run as given: {check}", floor, floor_how, pred)


def design_model_inverse(H: LiftedOperator, e0: np.ndarray, learning_rate: float, regularisation: float,
                         how: str, q_order: int, q_cutoff: float, max_trials: int, target: float) -> dict:
    """The record of a model-inverse law ``u_{k+1} = Q (u_k + beta (H^T H + eps I)^{-1} H^T e_k)``.

    With ``Q = 1`` the trial map ``I - beta (H^T H + eps I)^{-1} H^T H`` is symmetric with eigenvalues in
    ``(1 - beta, 1)``: monotone for ``0 < beta < 2``, no floor.  With ``Q != 1`` its 2-norm and the floor of
    its fixed point are computed exactly up to :data:`FINITE_CHECK_MAX_N`; above it the record says the
    norm was not checked and gives the prediction's last error as the floor.
    """
    q = zero_phase_lowpass(q_order, q_cutoff, H.n)
    law = ModelInverseIlc(H, learning_rate, regularisation, q)
    pred = predict(law, H, e0, max_trials, target)
    record = {"learning_rate": learning_rate, "regularisation": regularisation, "rule": how, "Q": q.to_dict(),
              "q_cutoff": q_cutoff, "q_order": q_order, "prediction": pred.to_dict()}
    if q.is_identity:
        record.update(trial_map_norm=None, monotone_check="Q = 1: symmetric trial map, eigenvalues "
                      f"1 - beta s^2 / (s^2 + eps) in ({1.0 - learning_rate:.6g}, 1): monotone", floor_relative=0.0)
        return record
    n = H.n
    if n <= FINITE_CHECK_MAX_N:
        h = _dense(H)
        step = np.linalg.solve(h.T @ h + regularisation * np.eye(n), h.T @ h)
        qm = q.matrix(n)
        m = qm @ (np.eye(n) - learning_rate * step)
        norm = float(np.linalg.norm(m, 2))
        u = np.linalg.solve(np.eye(n) - m, qm @ (learning_rate * np.linalg.solve(h.T @ h + regularisation * np.eye(n),
                                                                                h.T @ e0)))
        record.update(trial_map_norm=norm, monotone_check=f"exact ||M||_2 of the {n}-sample trial = {norm:.6g}",
                      floor_relative=rms(e0 - h @ u) / rms(e0))
    else:
        record.update(trial_map_norm=None, monotone_check=f"Q != 1 at N = {n} > {FINITE_CHECK_MAX_N}: not checked",
                      floor_relative=pred.final_relative)
    return record
