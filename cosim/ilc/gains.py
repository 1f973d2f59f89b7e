"""Learning-gain design from the predicted RMS error of trial 1 (paper Theorem 3).

The law-consistent prediction (paper eq. (34)) for a correction
``du_0 = gamma f(e_0) + l theta_hat_0`` is::

    e1_hat = e_0 - gamma H f(e_0) - l H theta_hat_0 + theta_hat_0,
    theta_hat_0 = K e_0 - z_0                                  (eq. (35))

where ``f`` is the law's direction (SMC reaching term ``Tanh(|e|^q) Sig^alpha(e)``,
Armstrong reconstruction ``Sig^alpha(e)``, P-type identity). :func:`design_gains`
minimises ``||e1_hat||^2`` directly; :func:`paper_closed_form` evaluates eq. (32) as
printed, which differs in the sign of ``l`` (see its notes).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.lifted import LiftedOperator, as_lifted_operator

__all__ = [
    "Direction",
    "GainDesign",
    "GainSafety",
    "alpha_for_gamma",
    "armstrong_direction",
    "check_alpha",
    "design_gains",
    "gain_safety",
    "learning_eigenvalues",
    "p_direction",
    "paper_closed_form",
    "predicted_error",
    "sig",
    "smc_direction",
    "theorem1_interval",
    "two_gain_conditioning",
]

Direction = Callable[[np.ndarray], np.ndarray]
"""A law's update direction ``e -> f(e)`` (element-wise on a lifted error)."""

_SINGULAR_RTOL = 1e-12

WELL_POSED_MAX_COS2 = 0.999
"""A two-gain design is well posed when ``cos^2(m, b) <= WELL_POSED_MAX_COS2`` (``m = H f(e0)``,
``b = H theta_hat0``): beyond it the two directions are nearly collinear and (gamma*, l*) swing under a small
change of the data.  The one rule shared by ``gamma = "auto"`` in campaigns and the certificate's
"design well-posed" check."""


def two_gain_conditioning(m: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """``(condition number, cos^2)`` of the two-gain normal equations in the directions ``m`` and ``b``.

    The condition number is that of the Gram matrix of the unit-normalised columns ``[m/|m|, b/|b|]``,
    ``(1 + |cos|) / (1 - |cos|)``, so it does not depend on the units of gamma and l; ``inf`` when the
    directions are collinear or one of them is zero.
    """
    mv, bv = np.asarray(m, dtype=float), np.asarray(b, dtype=float)
    nm, nb = float(np.linalg.norm(mv)), float(np.linalg.norm(bv))
    if nm == 0.0 or nb == 0.0:
        return math.inf, 1.0
    cos = min(1.0, abs(float(mv @ bv)) / (nm * nb))
    return (math.inf if cos == 1.0 else (1.0 + cos) / (1.0 - cos)), cos * cos


def learning_eigenvalues(H: LiftedOperator | ArrayLike) -> np.ndarray:
    """Eigenvalues of a causal lifted matrix ``H``: its diagonal.

    A lifted matrix identified from trials is causal: ``H[i, j]`` for ``j > i`` is an output read before
    ``u(j)`` was applied, so whatever stands there is identification noise, and the eigenvalues of a lower
    triangular matrix are its diagonal.  (Dense eigenvalues of a noisy, nearly nilpotent ``H`` would be
    wrong by orders of magnitude, and cost O(N^3).)
    """
    return as_lifted_operator(H).diagonal().astype(complex)


def theorem1_interval(eigenvalues: ArrayLike) -> tuple[float, float] | None:
    """The open interval of ``gamma`` with ``rho(I - gamma H) < 1``, from the eigenvalues of ``H``.

    ``|1 - gamma lambda| < 1`` holds for ``0 < gamma < 2 Re(lambda) / |lambda|^2`` when
    ``Re(lambda) > 0`` and for ``2 Re(lambda) / |lambda|^2 < gamma < 0`` when ``Re(lambda) < 0``;
    the interval is the intersection over all eigenvalues, None when it is empty (eigenvalues on
    both sides of, or on, the imaginary axis).  It contains the dead-beat gain (``rho = 0``), which
    converges in one trial although Theorem 1 as printed (``0 < rho``) excludes it.
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    re, mag2 = lam.real, np.abs(lam) ** 2
    if lam.size == 0 or np.any(re == 0.0):
        return None
    ends = 2.0 * re / mag2
    if np.all(re > 0.0):
        return 0.0, float(np.min(ends))
    if np.all(re < 0.0):
        return float(np.max(ends)), 0.0
    return None


@dataclass(frozen=True)
class GainSafety:
    """Is a learning gain safe to run: Theorem 1's spectral radius and the design's conditioning.

    Attributes
    ----------
    gamma : float
        The gain checked.
    rho : float
        ``rho(I - gamma H)``; learning converges for ``rho < 1`` (``rho = 0`` is dead-beat).
    interval : tuple of float or None
        The open interval of gains with ``rho < 1`` (:func:`theorem1_interval`), None if empty.
    cos2, condition : float or None
        ``cos^2(m, b)`` and the condition number of a two-gain design (:func:`two_gain_conditioning`);
        None for a one-gain design.
    """

    gamma: float
    rho: float
    interval: tuple[float, float] | None
    cos2: float | None = None
    condition: float | None = None

    @property
    def converges(self) -> bool:
        """``rho(I - gamma H) < 1`` (Theorem 1, dead-beat included)."""
        return self.rho < 1.0

    @property
    def well_posed(self) -> bool:
        """A one-gain design, or a two-gain design with ``cos^2 <= WELL_POSED_MAX_COS2``."""
        return self.cos2 is None or self.cos2 <= WELL_POSED_MAX_COS2

    @property
    def safe(self) -> bool:
        """Converges and is well posed."""
        return self.converges and self.well_posed

    def interval_text(self) -> str:
        """The safe interval as ``lo < gamma < hi`` (or why there is none)."""
        if self.interval is None:
            return "no gamma gives rho(I - gamma H) < 1 (eigenvalues of H on both sides of the imaginary axis)"
        lo, hi = self.interval
        return f"{lo:.6g} < gamma < {hi:.6g}"

    def to_dict(self) -> dict:
        """JSON-able record (with the verdicts)."""
        return {**asdict(self), "interval": None if self.interval is None else list(self.interval),
                "converges": self.converges, "well_posed": self.well_posed, "safe": self.safe,
                "well_posed_max_cos2": WELL_POSED_MAX_COS2}


def gain_safety(H: LiftedOperator | ArrayLike, gamma: float,
                two_gain: tuple[ArrayLike, ArrayLike] | None = None) -> GainSafety:
    """Check a gain: ``rho(I - gamma H)``, the safe interval and, for a two-gain design, its conditioning.

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Causal lifted plant matrix (:func:`learning_eigenvalues`).
    gamma : float
        Learning gain.
    two_gain : tuple of array_like, optional
        ``(m, b) = (H f(e0), H theta_hat0)`` of a two-gain design.
    """
    lam = learning_eigenvalues(H)
    rho = float(np.max(np.abs(1.0 - float(gamma) * lam))) if lam.size else 0.0
    cond = cos2 = None
    if two_gain is not None:
        cond, cos2 = two_gain_conditioning(*two_gain)
    return GainSafety(gamma=float(gamma), rho=rho, interval=theorem1_interval(lam), cos2=cos2, condition=cond)


def check_alpha(alpha: float) -> float:
    """Return ``alpha`` as float after checking ``0 < alpha < 1``.

    Raises
    ------
    ValueError
        If ``alpha`` is outside the open interval (0, 1).
    """
    a = float(alpha)
    if not 0.0 < a < 1.0:
        raise ValueError(f"alpha must satisfy 0 < alpha < 1, got {alpha}")
    return a


def sig(e: ArrayLike, alpha: float) -> np.ndarray:
    """Element-wise ``sig^alpha(e) = |e|^alpha sgn(e)``."""
    arr = np.asarray(e, dtype=float)
    return np.abs(arr) ** alpha * np.sign(arr)


def smc_direction(alpha: float) -> Direction:
    """SMC reaching direction ``tanh(|e|^q) sig^alpha(e)``, ``q = 1 - alpha``.

    Paper eq. (14).
    """
    a = check_alpha(alpha)
    q = 1.0 - a

    def direction(e: np.ndarray) -> np.ndarray:
        arr = np.asarray(e, dtype=float)
        return np.tanh(np.abs(arr) ** q) * sig(arr, a)

    return direction


def armstrong_direction(alpha: float) -> Direction:
    """Direction ``sig^alpha(e)`` of the Armstrong et al. [3] *reconstruction*.

    Reference [3] of the paper could not be obtained; this direction is our
    reconstruction, not the published law.
    """
    a = check_alpha(alpha)

    def direction(e: np.ndarray) -> np.ndarray:
        return sig(e, a)

    return direction


def p_direction() -> Direction:
    """P-type (linear) direction ``f(e) = e``."""

    def direction(e: np.ndarray) -> np.ndarray:
        return np.asarray(e, dtype=float).copy()

    return direction


@dataclass(frozen=True)
class GainDesign:
    """Result of :func:`design_gains`.

    Attributes
    ----------
    gamma : float
        Learning gain ``gamma*``.
    l : float or None
        Disturbance-compensation gain ``l*`` (None for a one-gain design).
    predicted_rms : float
        RMS of the predicted error ``e1_hat`` at the designed gains.
    initial_rms : float
        RMS of ``e_0``.
    method : str
        ``"two-gain"`` or ``"one-gain"``.
    """

    gamma: float
    l: float | None  # noqa: E741 - the paper's compensation gain
    predicted_rms: float
    initial_rms: float
    method: str

    def to_dict(self) -> dict:
        """JSON-able dictionary of the design."""
        return asdict(self)


def _lifted(H: LiftedOperator | ArrayLike, e0: ArrayLike) -> tuple[LiftedOperator, np.ndarray]:
    h = as_lifted_operator(H)
    e = np.asarray(e0, dtype=float)
    if e.ndim != 1 or h.shape != (e.size, e.size):
        raise ValueError(f"H must be square matching e0: got H shape {h.shape}, e0 shape {e.shape}")
    return h, e


def _theta(theta_hat0: ArrayLike | None, n: int) -> np.ndarray:
    if theta_hat0 is None:
        return np.zeros(n)
    th = np.asarray(theta_hat0, dtype=float)
    if th.shape != (n,):
        raise ValueError(f"theta_hat0 must have length {n}, got shape {th.shape}")
    return th


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2)))


def predicted_error(
    H: LiftedOperator | ArrayLike,
    e0: ArrayLike,
    direction: Direction,
    theta_hat0: ArrayLike | None,
    gamma: float,
    l: float | None,  # noqa: E741
) -> np.ndarray:
    """Predicted trial-1 error ``e0 - gamma H f(e0) - l H theta_hat0 + theta_hat0``.

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Lifted plant matrix.
    e0 : array_like, shape (N,)
        Error of trial 0.
    direction : callable
        The law's direction ``f``.
    theta_hat0 : array_like, shape (N,), or None
        Observer estimate ``K e0 - z0``; None means no observer (zero).
    gamma : float
        Learning gain.
    l : float or None
        Compensation gain; None means zero.

    Returns
    -------
    numpy.ndarray, shape (N,)
        ``e1_hat`` (paper eq. (34)).
    """
    h, e = _lifted(H, e0)
    th = _theta(theta_hat0, e.size)
    lc = 0.0 if l is None else float(l)
    return e - gamma * (h @ direction(e)) - lc * (h @ th) + th


def design_gains(
    H: LiftedOperator | ArrayLike,
    e0: ArrayLike,
    direction: Direction,
    theta_hat0: ArrayLike | None = None,
) -> GainDesign:
    """Gains minimising the predicted trial-1 error ``||e1_hat||^2``.

    With ``m = H f(e0)``, ``b = H theta_hat0`` and ``c = e0 + theta_hat0`` the error is
    ``c - gamma m - l b``. Two-gain design solves the 2x2 normal equations
    ``[m.m m.b; m.b b.b] [gamma; l] = [m.c; b.c]``; without an observer estimate
    (None or all zero) the one-gain design is ``gamma* = (m.e0) / (m.m)``.

    Parameters
    ----------
    H : LiftedOperator or array_like, shape (N, N)
        Lifted plant matrix.
    e0 : array_like, shape (N,)
        Error of trial 0.
    direction : callable
        The law's direction ``f``.
    theta_hat0 : array_like, shape (N,), optional
        Observer estimate ``theta_hat_0 = K e0 - z0``.

    Returns
    -------
    GainDesign

    Raises
    ------
    ValueError
        If the problem is singular: ``m = 0`` (one-gain), or ``Pi = 0`` because ``m``
        and ``H theta_hat0`` are collinear (two-gain).
    """
    h, e = _lifted(H, e0)
    th = _theta(theta_hat0, e.size)
    m = h @ direction(e)
    mm = float(m @ m)
    if not np.any(th):
        if mm == 0.0 or not np.isfinite(mm):
            raise ValueError("singular gain design: m = H f(e0) is zero, gamma is undetermined")
        gamma = float(m @ e) / mm
        e1 = predicted_error(h, e, direction, None, gamma, None)
        return GainDesign(gamma, None, _rms(e1), _rms(e), "one-gain")
    b = h @ th
    c = e + th
    bb = float(b @ b)
    mb = float(m @ b)
    pi = mm * bb - mb**2
    if mm == 0.0 or bb == 0.0 or pi <= _SINGULAR_RTOL * mm * bb:
        raise ValueError(
            "singular gain design: Pi = (m.m)(b.b) - (m.b)^2 is zero "
            "(m = H f(e0) and H theta_hat0 are collinear or one of them is zero)"
        )

    mc = float(m @ c)
    bc = float(b @ c)
    gamma = (bb * mc - mb * bc) / pi
    comp = (mm * bc - mb * mc) / pi
    e1 = predicted_error(h, e, direction, th, gamma, comp)
    return GainDesign(gamma, comp, _rms(e1), _rms(e), "two-gain")


def paper_closed_form(H: LiftedOperator | ArrayLike, e0: ArrayLike, direction: Direction,
                      theta_hat0: ArrayLike) -> tuple[float, float]:
    """Gains of paper eq. (32) evaluated exactly as printed.

    ``a = -H f(e0)``, ``b = H theta_hat0``, ``c = e0 + theta_hat0`` (``e0_hat = e0``),
    ``Pi = a.a b.b - (a.b)^2``, ``Pi1 = a.b c.b - b.b a.c``,
    ``Pi2 = a.b a.c - a.a c.b``, ``gamma* = Pi1 / Pi``, ``l* = Pi2 / Pi``.

    Returns
    -------
    tuple of float
        ``(gamma*, l*)`` as printed in the paper.

    Raises
    ------
    ValueError
        If ``Pi = 0``.

    Notes
    -----
    **Reported discrepancy.** The proof of Theorem 3 minimises
    ``Phi = gamma a + l b + c``, i.e. ``+ l H theta_hat0``, whereas the prediction (34)
    and the law (14)-(15) give ``- l H theta_hat0``. Eq. (32) therefore minimises with
    the sign of ``b`` flipped: its ``gamma*`` equals the law-consistent
    :func:`design_gains` value, and its ``l*`` has the **opposite sign**. Use
    :func:`design_gains` to run the law; this function exists to reproduce and
    report the printed numbers.
    """
    h, e = _lifted(H, e0)
    th = _theta(theta_hat0, e.size)
    a = -(h @ direction(e))
    b = h @ th
    c = e + th
    aa, bb, ab = float(a @ a), float(b @ b), float(a @ b)
    ac, cb = float(a @ c), float(c @ b)
    pi = aa * bb - ab**2
    if aa == 0.0 or bb == 0.0 or pi <= _SINGULAR_RTOL * aa * bb:
        raise ValueError("singular closed form (32): Pi = a.a b.b - (a.b)^2 is zero")
    pi1 = ab * cb - bb * ac
    pi2 = ab * ac - aa * cb
    return pi1 / pi, pi2 / pi


def alpha_for_gamma(
    H: LiftedOperator | ArrayLike,
    e0: ArrayLike,
    target_gamma: float,
    direction_factory: Callable[[float], Direction],
    theta_hat0: ArrayLike | None = None,
    alphas: Sequence[float] | np.ndarray | None = None,
) -> list[float]:
    """Exponents ``alpha`` in (0, 1) whose designed ``gamma*`` equals a target.

    Scans ``g(alpha) = design_gains(H, e0, direction_factory(alpha), theta_hat0).gamma
    - target_gamma`` on a grid and refines every sign change with
    :func:`scipy.optimize.brentq`. Used to report which ``alpha`` reproduces a gain
    printed in the paper (which does not state ``alpha``).

    Parameters
    ----------
    H, e0, theta_hat0
        As for :func:`design_gains`.
    target_gamma : float
        Gain to reproduce.
    direction_factory : callable
        ``alpha -> direction``, e.g. :func:`smc_direction`.
    alphas : sequence of float, optional
        Scan grid inside (0, 1); default ``numpy.linspace(0.01, 0.99, 99)``.

    Returns
    -------
    list of float
        All roots found, ascending (possibly empty). Grid points where the design is
        singular are skipped.
    """
    grid = np.linspace(0.01, 0.99, 99) if alphas is None else np.asarray(alphas, float)
    for a in grid:
        check_alpha(a)

    def g(alpha: float) -> float:
        design = design_gains(H, e0, direction_factory(alpha), theta_hat0)
        return design.gamma - target_gamma

    values = []
    for a in grid:
        try:
            values.append(g(float(a)))
        except ValueError:
            values.append(np.nan)
    roots: list[float] = []
    for i, (a, v) in enumerate(zip(grid, values, strict=True)):
        if v == 0.0:
            roots.append(float(a))
        if i + 1 == len(grid):
            break
        w = values[i + 1]
        if np.isfinite(v) and np.isfinite(w) and v * w < 0.0:
            import scipy.optimize

            roots.append(float(scipy.optimize.brentq(g, a, grid[i + 1], xtol=1e-12)))
    return sorted(roots)
