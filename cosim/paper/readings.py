"""Which readings of the paper reproduce its printed gains: a labelled scan, nothing tuned.

The paper prints gamma_opt = 511.78 (gantry, nominal), (198.87, -1435.87) (gantry, disturbed),
0.0201 and (0.0188, -0.0027) (injection moulding) but leaves open how they were computed.  Every
reading it admits is scanned, each with its own label:

``N``
    trial length: gantry 10, 11 or 12 (the text has u over t in [0, 10] and sums the RMS over
    t = 1..11), injection 199, 200 or 201 (y_d is defined on 0 <= t <= 200);
``y_d axis``
    ``t=1..N``: y_d(t) sampled with the outputs y(1..N) as in (4); ``t=0..N-1``: one sample
    earlier (the figures' time axis starts at 0);
``reaching``
    the gamma direction: ``tanh(|e|^q) sig^a(e)`` as printed in (14); ``sig^a(e)`` (no tanh,
    the Armstrong-type direction); ``tanh(|e|)^q sig^a(e)`` (the exponent read on tanh); ``e``
    (the linear phase, i.e. P-type; independent of alpha);
``z0`` (disturbed)
    ``0`` (theta_hat0 = K e0, the default), ``e0`` (theta_hat0 = (K - I) e0) or ``K e0 - theta0``
    (an observer that starts exact, theta_hat0 = theta0 measured by probe trials);
``e0_hat`` (disturbed)
    the ``c = e0_hat + theta_hat0`` of (32) with the measured e0 or the model's prediction
    ``y_d - omega`` (the nominal free response, no disturbance);
``l``
    compared with the printed l both as (32) prints it (Pi2/Pi) and with the law's sign (-Pi2/Pi).

For each reading the exponent ``alpha`` is scanned over (0, 1) and every interval of alpha on
which the designed value rounds to the printed one (within half a unit of its last printed digit)
is reported.  Disturbed gains use the scenario seed's draw of trial 0 (a draw is a reading too:
with two free parameters, alpha and the draw, two printed numbers can always be met, which would
prove nothing).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

from smcilc.cosim.ilc.gains import design_gains, sig
from smcilc.cosim.signals import Disturbance, expression_reference

# the paper's formulas, as expressions of the sample time t
REFERENCES = {
    "gantry": "0.06 * sin(2 * t - pi / 3)",
    "injection": "where(t <= 100, 200, where(t <= 120, 200 + 5 * (t - 100), 300))",
}
HORIZONS = {"gantry": (10, 11, 12), "injection": (199, 200, 201)}
AXES = ("t=1..N", "t=0..N-1")
REACHING = ("tanh(|e|^q) sig^a(e)", "sig^a(e)", "tanh(|e|)^q sig^a(e)", "e")
Z0_READINGS = ("0", "e0", "K e0 - theta0")
E0_READINGS = ("measured e0", "y_d - omega (model)")
PRINTED = {  # printed text: the tolerance is half a unit of the last printed digit
    "gantry_nominal": {"gamma": "511.78"},
    "gantry_disturbed": {"gamma": "198.87", "l": "-1435.87"},
    "injection_nominal": {"gamma": "0.0201"},
    "injection_disturbed": {"gamma": "0.0188", "l": "-0.0027"},
}
ALPHA_GRID = np.linspace(0.002, 0.998, 100)  # crossings between grid points are refined
K_PAPER = 0.2


def printed_value(text: str) -> tuple[float, float]:
    """``(value, tolerance)`` of a printed number: half a unit of its last digit."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return float(text), 0.5 * 10.0**-decimals


def direction(name: str, alpha: float) -> Callable[[np.ndarray], np.ndarray]:
    """The gamma direction of a reaching reading."""
    q = 1.0 - alpha
    return {
        REACHING[0]: lambda e: np.tanh(np.abs(e) ** q) * sig(e, alpha),
        REACHING[1]: lambda e: sig(e, alpha),
        REACHING[2]: lambda e: np.tanh(np.abs(e)) ** q * sig(e, alpha),
        REACHING[3]: lambda e: np.asarray(e, float).copy(),
    }[name]


def reference_on(example: str, n: int, axis: str) -> np.ndarray:
    """y_d at the outputs y(1..N) for a time-axis reading."""
    t = np.arange(1, n + 1, dtype=float) if axis == AXES[0] else np.arange(n, dtype=float)
    return expression_reference(REFERENCES[example], t)


def alpha_intervals(value: Callable[[float], float], target: float, tol: float,
                    grid: np.ndarray = ALPHA_GRID) -> list[list[float]]:
    """Intervals of alpha in the grid's range where ``|value(alpha) - target| <= tol``.

    Crossings of ``target`` are located on the grid and refined by Brent's method; each interval's
    ends are where the distance reaches ``tol`` (refined the same way).  A value independent of
    alpha gives the whole range or nothing.
    """
    vals = np.array([_safe(value, float(a)) for a in grid])
    if np.all(np.isfinite(vals)) and np.ptp(vals) <= 1e-12 * max(1.0, abs(target)):
        return [[float(grid[0]), float(grid[-1])]] if abs(vals[0] - target) <= tol else []
    out: list[list[float]] = []
    inside = np.isfinite(vals) & (np.abs(vals - target) <= tol)

    def dist(a: float) -> float:
        return abs(_safe(value, a) - target) - tol

    def edge(a_in: float, a_out: float) -> float:
        return float(scipy.optimize.brentq(dist, min(a_in, a_out), max(a_in, a_out), xtol=1e-10))

    for i in range(grid.size - 1):
        a, b, va, vb = float(grid[i]), float(grid[i + 1]), vals[i], vals[i + 1]
        if not (np.isfinite(va) and np.isfinite(vb)):
            continue
        if (va - target) * (vb - target) < 0:  # a crossing between grid points
            root = float(scipy.optimize.brentq(lambda x: _safe(value, x) - target, a, b, xtol=1e-12))
            lo = a if inside[i] else edge(root, a)
            hi = b if inside[i + 1] else edge(root, b)
            out.append([lo, hi])
        elif inside[i] and not inside[i + 1]:
            out.append([a, edge(a, b)])
        elif inside[i + 1] and not inside[i]:
            out.append([edge(b, a), b])
        elif inside[i] and inside[i + 1]:
            out.append([a, b])
    return _merge(out)


def _safe(f: Callable[[float], float], a: float) -> float:
    try:
        raw = f(a)
    except ValueError:  # a singular design at this alpha
        return math.nan
    if raw is None:  # no l: theta_hat0 = 0 in this reading
        return math.nan
    v = float(raw)
    return v if math.isfinite(v) else math.nan


def _merge(ivs: list[list[float]]) -> list[list[float]]:
    ivs = sorted(ivs)
    out: list[list[float]] = []
    for lo, hi in ivs:
        if out and lo <= out[-1][1] + 1e-12:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return out


def _intersect(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    out = []
    for lo1, hi1 in a:
        for lo2, hi2 in b:
            lo, hi = max(lo1, lo2), min(hi1, hi2)
            if lo <= hi:
                out.append([lo, hi])
    return out


@dataclass(frozen=True)
class TrialZero:
    """What a reading needs from the FMU for one trial length: H, the free response, the disturbed trial 0."""

    H: np.ndarray
    omega: np.ndarray
    y0_disturbed: np.ndarray
    theta0: np.ndarray


@dataclass
class ReadingRow:
    """One reading of one printed gain and the alpha intervals that reproduce it."""

    case: str
    N: int
    axis: str
    reaching: str
    z0: str | None = None
    e0_hat: str | None = None
    gamma_range: list[float] = field(default_factory=list)
    l_range: list[float] = field(default_factory=list)
    gamma_alpha: list[list[float]] = field(default_factory=list)
    l_law_alpha: list[list[float]] = field(default_factory=list)
    l_printed_alpha: list[list[float]] = field(default_factory=list)
    both_law_alpha: list[list[float]] = field(default_factory=list)
    both_printed_alpha: list[list[float]] = field(default_factory=list)

    @property
    def reproduces(self) -> bool:
        """The reading reproduces every printed number of its case (gamma and, if printed, l)."""
        return bool(self.gamma_alpha) if self.z0 is None else bool(self.both_law_alpha or self.both_printed_alpha)

    @property
    def is_default(self) -> bool:
        """The bundled scenarios' reading: N as stated, y_d with the outputs, (14) as printed, z0 = 0, measured e0."""
        return (self.N == HORIZONS[self.case.split("_")[0]][1] and self.axis == AXES[0] and self.reaching == REACHING[0]
                and self.z0 in (None, Z0_READINGS[0]) and self.e0_hat in (None, E0_READINGS[0]))

    def label(self) -> str:
        parts = [f"N = {self.N}", f"y_d at {self.axis}", self.reaching]
        if self.z0 is not None:
            parts += [f"z0 = {self.z0}", f"e0_hat = {self.e0_hat}"]
        return ", ".join(parts)


def scan_example(example: str, data: dict[int, TrialZero]) -> list[ReadingRow]:
    """Every reading of the example's printed gains (``data``: per trial length N)."""
    rows = []
    for n, axis, reach in itertools.product(HORIZONS[example], AXES, REACHING):
        tz, y_d = data[n], reference_on(example, n, axis)
        e_nom = y_d - tz.omega
        row = ReadingRow(f"{example}_nominal", n, axis, reach)
        g_target, g_tol = printed_value(PRINTED[row.case]["gamma"])

        @functools.cache
        def nominal_gamma(a: float, e=e_nom, H=tz.H, reach=reach) -> float:
            return design_gains(H, e, direction(reach, a)).gamma

        row.gamma_range = _range(nominal_gamma)
        row.gamma_alpha = alpha_intervals(nominal_gamma, g_target, g_tol)
        rows.append(row)
        e_dist = y_d - tz.y0_disturbed
        for z0, e0_hat in itertools.product(Z0_READINGS, E0_READINGS):
            theta_hat0 = {"0": K_PAPER * e_dist, "e0": (K_PAPER - 1.0) * e_dist,
                          "K e0 - theta0": tz.theta0}[z0]
            c_error = e_dist if e0_hat == E0_READINGS[0] else e_nom
            row = ReadingRow(f"{example}_disturbed", n, axis, reach, z0, e0_hat)
            g_target, g_tol = printed_value(PRINTED[row.case]["gamma"])
            l_target, l_tol = printed_value(PRINTED[row.case]["l"])

            @functools.cache
            def gains(a: float, H=tz.H, e=e_dist, c=c_error, th=theta_hat0, reach=reach):
                f = direction(reach, a)(e)  # the update acts on the measured e0; c uses e0_hat
                return design_gains(H, c, lambda _e, f=f: f, th)

            row.gamma_range = _range(lambda a, g=gains: g(a).gamma)
            row.l_range = _range(lambda a, g=gains: g(a).l)
            row.gamma_alpha = alpha_intervals(lambda a, g=gains: g(a).gamma, g_target, g_tol)
            row.l_law_alpha = alpha_intervals(lambda a, g=gains: g(a).l, l_target, l_tol)
            row.l_printed_alpha = alpha_intervals(lambda a, g=gains: _negated(g(a).l), l_target, l_tol)
            row.both_law_alpha = _intersect(row.gamma_alpha, row.l_law_alpha)
            row.both_printed_alpha = _intersect(row.gamma_alpha, row.l_printed_alpha)
            rows.append(row)
    return rows


def _negated(x: float | None) -> float | None:
    """The printed sign of l: (32) gives the negative of the law's minimiser."""
    return None if x is None else -x


def _range(f: Callable[[float], float]) -> list[float]:
    v = np.array([_safe(f, float(a)) for a in ALPHA_GRID])
    v = v[np.isfinite(v)]
    return [float(v.min()), float(v.max())] if v.size else []


def trial_zero(plant, identification, n: int, disturbance_kind: str, seed: int) -> TrialZero:
    """Probe the FMU for one trial length: the disturbed trial 0 and theta_0 from u = 0 trials."""
    dist = Disturbance(disturbance_kind, n, seed=seed)
    zeros = np.zeros(n)
    y0 = plant.trial(zeros, dist.trial(0), 0)
    y1 = plant.trial(zeros, dist.trial(1), 1)
    return TrialZero(H=identification.H.toarray(), omega=np.asarray(identification.free_response, float),
                     y0_disturbed=y0, theta0=y0 - y1)


def format_intervals(ivs: list[list[float]]) -> str:
    """``[0.8712, 0.8714]`` style text; ``none`` when empty."""
    if not ivs:
        return "none"
    return " ∪ ".join(f"[{lo:.4f}, {hi:.4f}]" if hi - lo > 5e-5 else f"{0.5 * (lo + hi):.5f}" for lo, hi in ivs)
