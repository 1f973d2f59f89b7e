"""The bounded quadratic program of constrained norm-optimal ILC, solved here (numpy/scipy, no CasADi).

One trial's update of :class:`~smcilc.cosim.ilc.constrained.ConstrainedNormOptimalIlc` is the QP ::

    minimise    1/2 x^T (q H^T H + c I) x + g^T x
    subject to  lo <= x <= hi                         (box: the actuator's range, per sample)
                -delta <= x[t+1] - x[t] <= delta      (rate: t = 0..N-2)
                ylo <= H x <= yhi                     (output: the predicted output's bounds)

with ``H`` the identified lifted operator (:class:`~smcilc.cosim.ilc.lifted.LiftedOperator`).  :class:`BoundedQp`
holds what does not change from trial to trial (the operator, the weights, the box and rate bounds, a
factorisation) and :meth:`BoundedQp.solve` takes the trial's linear term ``g`` and output bounds, warm-started
from the previous trial's solution.

Algorithm
---------
1. **ADMM** in the form of OSQP (Stellato, Banjac, Goulart, Bemporad, Boyd, *OSQP: an operator splitting
   solver for quadratic programs*, Math. Prog. Comp. 2020) on the constraint rows ``A = [I; D; H]`` present,
   after a scalar scaling of the input, the cost and each block of rows; over-relaxation ``alpha = 1.6``,
   ``rho`` adapted from the ratio of the primal and dual residuals, primal infeasibility detected from the
   multipliers' increments.  The linear system of each iteration, ``(q' H^T H + c' I + d' D^T D) x = b``,
   is solved by a Cholesky factor kept across iterations and trials (``structure = "dense"``, memory
   O(N^2)), or matrix-free by conjugate gradients with Toeplitz products by FFT and a circulant
   preconditioner (``"operator"``, memory O(N): only ``H v`` and ``H^T v``; the refinement's reduced systems by
   CG preconditioned with the same circulant restricted to the free samples).
2. **Active-set refinement** (OSQP's "polishing", iterated): the rows ADMM's multipliers mark as active define an
   equality-constrained QP, solved exactly (box and rate rows eliminate variables: each run of samples linked by
   active rate rows is one unknown, or fixed by an active box row; active output rows enter by a Schur
   complement, least squares where they are dependent); the multipliers of its active rows are recovered, and
   the active set is corrected -- every correction at once (the primal-dual active-set method), one at a time
   after a cycle -- until the result is a KKT point: feasible, every multiplier of the right sign, stationary.
   Where that does not settle and a feasible ``anchor`` is given (the previous trial's input), a primal
   active-set method runs from the feasible point nearest ADMM's on the segment from the anchor.  For this
   strictly convex QP a KKT point is the unique optimum, so a refined solution is exact to rounding.  A warm
   start refines the previous solution's active set first, without ADMM when it settles.  Where no refinement
   settles, the ADMM solution stands with its residuals (status ``solved_inaccurate``).

Why not CasADi here: the master never imports CasADi (DESIGN.md section 3, ``tests/test_layout.py``); CasADi
is the verification engine, and :mod:`smcilc.optim.constrained_checks` re-solves the same QPs with CasADi's DAQP
(a dual active-set method) from the campaign's record to check every trial's solution -- an independent path, so
a solver bug here cannot certify itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smcilc.cosim.ilc.lifted import LiftedOperator, ToeplitzOperator

__all__ = ["DENSE_MAX_N", "DENSE_OUTPUT_MAX_N", "QP_STATUSES", "BoundedQp", "QpBounds", "QpSolution"]

DENSE_MAX_N = 200
"""``structure = "auto"`` factorises the dense N x N system up to this N and solves matrix-free above it (box and
rate rows: the matrix-free refinement's CG solves, preconditioned by the circulant, beat dense factorisations of
the reduced Hessian from a few hundred samples on; measured on the injection plant at N = 1000: 0.2 s and 3 ms a
trial against 3 s and 1 s)."""
DENSE_OUTPUT_MAX_N = 2000
"""With output rows ``auto`` stays dense up to this N: the matrix-free path meets output rows only to ADMM's
tolerance (no exact refinement)."""
QP_STATUSES = ("solved", "solved_inaccurate", "max_iterations", "primal_infeasible")
"""``solved``: an exact KKT point (refined); ``solved_inaccurate``: ADMM met its tolerances but the refinement did
not settle; ``max_iterations``: neither; ``primal_infeasible``: no input meets the bounds (a certificate found)."""

ALPHA = 1.6  # over-relaxation (OSQP's default)
SIGMA = 1e-6  # proximal term on x
RHO0 = 0.1
RHO_MIN, RHO_MAX = 1e-6, 1e6
ADAPT_EVERY = 25  # iterations between rho updates
ADAPT_FACTOR = 5.0  # rho changes only by more than this factor (a new factorisation)
EPS_ABS, EPS_REL = 1e-7, 1e-7
EPS_INFEASIBLE = 1e-6
MAX_ITER = 4000
POLISH_EVERY = 50  # ADMM iterations between two attempts of the refinement
REFINE_MAX = 30  # primal-dual corrections per attempt (one row each)
ACTIVE_SET_MAX_N = 500  # the primal active-set method takes up to 2 N + 20 steps (each an equality-constrained
ACTIVE_SET_STEPS = 100  # solve) up to this N, this many above it
FEASIBILITY_RTOL = 1e-9  # a refined row counts as feasible within this fraction of the bounds' scale
MULTIPLIER_RTOL = 1e-10  # a refined multiplier counts as of the wrong sign beyond this fraction of ||g||_inf
CG_RTOL = 1e-10


@dataclass(frozen=True)
class QpBounds:
    """The bounds of one trial's QP (arrays of length N; ``-inf``/``inf`` where a side is free).

    Attributes
    ----------
    lower, upper : ndarray or None
        Box bounds on ``x`` (None: no box rows).
    rate : float or None
        ``|x[t+1] - x[t]| <= rate`` (None: no rate rows).
    out_lower, out_upper : ndarray or None
        Bounds on ``H x`` (None: no output rows).
    """

    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    rate: float | None = None
    out_lower: np.ndarray | None = None
    out_upper: np.ndarray | None = None


@dataclass
class QpSolution:
    """A solution of :meth:`BoundedQp.solve`.

    Attributes
    ----------
    x : ndarray
        The minimiser.
    status : str
        One of :data:`QP_STATUSES`.
    iterations : int
        ADMM iterations.
    refinements : int
        Active-set corrections of the refinement that settled (0 if none did).
    objective : float
        ``1/2 x^T P x + g^T x``.
    violation : float
        Largest violation of any bound by ``x`` (in the bounds' units).
    stationarity : float
        ``||P x + g + A^T y||_inf`` relative to ``max(||P x||, ||g||, ||A^T y||)``.
    active : dict
        ``{"box": int8 array, "rate": int8 array, "output": int8 array}``: -1 at a lower, +1 at an upper bound
        (the rows of the refined active set, or ADMM's multipliers' signs); absent blocks are omitted.
    """

    x: np.ndarray
    status: str
    iterations: int
    refinements: int
    objective: float
    violation: float
    stationarity: float
    active: dict = field(default_factory=dict)
    _state: tuple | None = field(default=None, repr=False)  # scaled (x, z, y, rho) for a warm start

    @property
    def active_count(self) -> int:
        return int(sum(np.count_nonzero(a) for a in self.active.values()))


def _difference(x: np.ndarray) -> np.ndarray:
    return x[1:] - x[:-1]


def _difference_t(v: np.ndarray) -> np.ndarray:
    """``D^T v`` for ``(D x)_t = x[t+1] - x[t]``: ``(D^T v)_s = v[s-1] - v[s]``."""
    out = np.zeros(v.size + 1)
    out[1:] += v
    out[:-1] -= v
    return out


def operator_norm(H: LiftedOperator, iterations: int = 30) -> float:
    """``||H||_2`` by power iteration on ``H^T H`` (from a fixed start: deterministic)."""
    v = np.linspace(1.0, 2.0, H.n)
    v /= np.linalg.norm(v)
    s = 0.0
    for _ in range(iterations):
        w = H.rmatvec(H.matvec(v))
        s = float(np.linalg.norm(w))
        if s == 0.0:
            return 0.0
        v = w / s
    return math.sqrt(s)


class BoundedQp:
    """The QP of the module docstring for one ``H``, weights and box and rate bounds.

    Parameters
    ----------
    H : LiftedOperator
    q : float
        Weight of ``H^T H`` (``q > 0``).
    c : float
        Weight of the identity (``c > 0``).
    lower, upper : ndarray or None
        Box bounds (length N, ``-inf``/``inf`` where free) or None.
    rate : float or None
        Rate bound ``delta > 0`` or None.
    output : bool
        Whether the QPs have output rows (their bounds are given per trial).
    structure : {"auto", "dense", "operator"}
        ``"auto"``: dense up to :data:`DENSE_MAX_N` (:data:`DENSE_OUTPUT_MAX_N` with output rows), else operator.
    """

    def __init__(self, H: LiftedOperator, q: float, c: float, lower: np.ndarray | None = None,
                 upper: np.ndarray | None = None, rate: float | None = None, output: bool = False,
                 structure: str = "auto") -> None:
        if structure not in ("auto", "dense", "operator"):
            raise ValueError(f"structure must be auto, dense or operator, got {structure!r}")
        if not (q > 0 and c > 0 and math.isfinite(q) and math.isfinite(c)):
            raise ValueError(f"q and c must be finite and > 0, got {q}, {c}")
        n = H.n
        self.H, self.n, self.q, self.c = H, n, float(q), float(c)
        dense_max = DENSE_OUTPUT_MAX_N if output else DENSE_MAX_N
        self.structure = structure if structure != "auto" else ("dense" if n <= dense_max else "operator")
        self.has_box = lower is not None or upper is not None
        self.lower = np.full(n, -np.inf) if lower is None else np.broadcast_to(np.asarray(lower, float), (n,)).copy()
        self.upper = np.full(n, np.inf) if upper is None else np.broadcast_to(np.asarray(upper, float), (n,)).copy()
        self.rate = None if rate is None or n < 2 else float(rate)
        self.has_output = bool(output)
        self.h_norm = operator_norm(H)
        if self.h_norm == 0.0:
            raise ValueError("H is zero: the QP has no error term")
        finite = np.abs(np.concatenate([self.lower, self.upper]))
        finite = finite[np.isfinite(finite) & (finite > 0)]
        # scalings: x = sx * xs; cost / (sx^2 ||P||); box rows 1, rate rows 1/2, output rows 1/||H|| (in xs)
        self.sx = float(np.max(finite)) if finite.size else (float(self.rate) if self.rate else 1.0)
        self.cost_scale = self.sx**2 * (self.q * self.h_norm**2 + self.c)
        self._rate_scale = 0.5
        self._out_scale = 1.0 / self.h_norm
        self._dense = H.toarray() if self.structure == "dense" else None
        self._P = None
        self._factor_rho = None
        self._factor = None
        self._cg_x = None
        self._reduced_prec = None
        self._eq_start = None  # where the matrix-free equality solves of one solve() start (deterministic per call)

    # ---- the scaled problem ----------------------------------------------------------------------
    def _p(self, xs: np.ndarray) -> np.ndarray:
        """Scaled ``P xs``."""
        f = self.sx**2 / self.cost_scale
        return f * (self.q * self.H.rmatvec(self.H.matvec(xs)) + self.c * xs)

    def _blocks(self, bounds: QpBounds) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(name, scaled lower, scaled upper) of each block of rows present."""
        out = []
        if self.has_box:
            out.append(("box", self.lower / self.sx, self.upper / self.sx))
        if self.rate is not None:
            d = self._rate_scale * self.rate / self.sx
            out.append(("rate", np.full(self.n - 1, -d), np.full(self.n - 1, d)))
        if self.has_output:
            f = self._out_scale / self.sx
            lo = np.full(self.n, -np.inf) if bounds.out_lower is None else np.asarray(bounds.out_lower, float) * f
            hi = np.full(self.n, np.inf) if bounds.out_upper is None else np.asarray(bounds.out_upper, float) * f
            out.append(("output", lo, hi))
        return out

    def _a(self, xs: np.ndarray, names) -> list[np.ndarray]:
        rows = []
        for name in names:
            if name == "box":
                rows.append(xs)
            elif name == "rate":
                rows.append(self._rate_scale * _difference(xs))
            else:
                rows.append(self._out_scale * self.H.matvec(xs))
        return rows

    def _at(self, ys: list[np.ndarray], names) -> np.ndarray:
        out = np.zeros(self.n)
        for name, y in zip(names, ys, strict=True):
            if name == "box":
                out += y
            elif name == "rate":
                out += self._rate_scale * _difference_t(y)
            else:
                out += self._out_scale * self.H.rmatvec(y)
        return out

    def _system_weights(self, rho: dict) -> tuple[float, float, float]:
        """``(a, b, d)`` of the ADMM system ``a H^T H + b I + d D^T D``."""
        f = self.sx**2 / self.cost_scale
        a = f * self.q + rho.get("output", 0.0) * self._out_scale**2
        b = f * self.c + SIGMA + rho.get("box", 0.0)
        d = rho.get("rate", 0.0) * self._rate_scale**2
        return a, b, d

    def _factorise(self, rho: dict) -> None:
        key = tuple(sorted(rho.items()))
        if self._factor_rho == key:
            return
        a, b, d = self._system_weights(rho)
        if self.structure == "dense":
            import scipy.linalg

            K = a * (self._dense.T @ self._dense)
            K[np.diag_indices(self.n)] += b
            if d:
                i = np.arange(self.n - 1)
                K[i, i] += d
                K[i + 1, i + 1] += d
                K[i, i + 1] -= d
                K[i + 1, i] -= d
            self._factor = scipy.linalg.cho_factor(K)
        else:
            self._factor = (a, b, d, self._preconditioner(a, b, d))
        self._factor_rho = key

    def _preconditioner(self, a: float, b: float, d: float):
        """``v -> (a C^T C + b I + d D_c^T D_c)^{-1} v``, C T. Chan's circulant of a Toeplitz H (else a scalar)."""
        import scipy.fft

        n = self.n
        omega = 2 * np.pi * np.arange(n // 2 + 1) / n
        symbol = b + d * (2.0 - 2.0 * np.cos(omega))
        if isinstance(self.H, ToeplitzOperator):
            chan = (n - np.arange(n)) / n * self.H.markov
            symbol = symbol + a * np.abs(scipy.fft.rfft(chan)) ** 2
        else:
            symbol = symbol + a * self.h_norm**2 * 0.5
        weight = 1.0 / symbol

        def apply(v: np.ndarray) -> np.ndarray:
            return scipy.fft.irfft(weight * scipy.fft.rfft(v), n)

        return apply

    def _solve_system(self, rhs: np.ndarray, x0: np.ndarray) -> np.ndarray:
        if self.structure == "dense":
            import scipy.linalg

            return scipy.linalg.cho_solve(self._factor, rhs)
        from scipy.sparse.linalg import LinearOperator, cg

        a, b, d, prec = self._factor
        H = self.H

        def k(v: np.ndarray) -> np.ndarray:
            out = a * H.rmatvec(H.matvec(v)) + b * v
            if d:
                out += d * _difference_t(_difference(v))
            return out

        op = LinearOperator((self.n, self.n), matvec=k, dtype=float)
        m = LinearOperator((self.n, self.n), matvec=prec, dtype=float)
        x, _ = cg(op, rhs, x0=x0, rtol=CG_RTOL, atol=0.0, maxiter=500, M=m)
        return x

    # ---- the solve -------------------------------------------------------------------------------
    def solve(self, g: np.ndarray, bounds: QpBounds | None = None, warm: QpSolution | None = None,
              x0: np.ndarray | None = None, anchor: np.ndarray | None = None) -> QpSolution:
        """Minimise ``1/2 x^T P x + g^T x`` within the bounds.

        Parameters
        ----------
        g : ndarray
            The linear term.
        bounds : QpBounds, optional
            The output bounds of this QP (its box and rate bounds are the constructor's).
        warm : QpSolution, optional
            A previous solution (ADMM starts from its iterates and multipliers).
        x0 : ndarray, optional
            A starting point without multipliers (when there is no ``warm``).
        anchor : ndarray, optional
            A point known to meet the bounds (the previous trial's input): the refinement then runs as a primal
            active-set method from the feasible point nearest ADMM's on the segment from it, which settles
            where the primal-dual corrections alone may not.
        """
        bounds = bounds or QpBounds()
        g = np.asarray(g, dtype=float)
        gs = g * self.sx / self.cost_scale
        self._eq_start = None if warm is None else warm.x
        blocks = self._blocks(bounds)
        names = [b[0] for b in blocks]
        lows = [b[1] for b in blocks]
        highs = [b[2] for b in blocks]
        if warm is not None and warm._state is not None and [n for n, _ in warm._state[2]] == names:
            xs = warm._state[0].copy()
            ys = [y.copy() for _, y in warm._state[2]]
            rho = dict(warm._state[3])
        else:
            xs = np.zeros(self.n) if x0 is None else np.asarray(x0, float) / self.sx
            ys = [np.zeros_like(lo) for lo in lows]
            rho = {name: RHO0 for name in names}
        if not blocks:
            return self._unconstrained(g)
        if warm is not None and warm.status == "solved" and set(warm.active) == set(names):
            # the previous trial's active set is the first guess: an exact solution without ADMM when it settles
            refined = self._settled(self._refine(g, bounds, names, None, initial=warm.active), bounds)
            if refined is not None:
                (x, active, stationarity, multipliers), refinements = refined
                ys = [self._scaled_multiplier(name, multipliers[name]) for name in names]
                return QpSolution(x=x, status="solved", iterations=0, refinements=refinements,
                                  objective=self.objective(x, g), violation=self.violation(x, bounds),
                                  stationarity=stationarity, active=active,
                                  _state=(x / self.sx, None, list(zip(names, ys, strict=True)), dict(rho)))
        zs = [np.clip(a, lo, hi) for a, lo, hi in zip(self._a(xs, names), lows, highs, strict=True)]
        self._factorise(rho)
        iterations = 0
        best = None
        status = "max_iterations"
        refinements = 0
        while iterations < MAX_ITER:
            iterations += 1
            rhs = SIGMA * xs - gs + self._at([rho[n] * z - y for n, z, y in zip(names, zs, ys, strict=True)], names)
            x_t = self._solve_system(rhs, xs)
            z_t = self._a(x_t, names)
            xs = ALPHA * x_t + (1 - ALPHA) * xs
            ys_prev = ys
            zs_new, ys_new = [], []
            for name, zt, z, y, lo, hi in zip(names, z_t, zs, ys, lows, highs, strict=True):
                relaxed = ALPHA * zt + (1 - ALPHA) * z
                zn = np.clip(relaxed + y / rho[name], lo, hi)
                ys_new.append(y + rho[name] * (relaxed - zn))
                zs_new.append(zn)
            zs, ys = zs_new, ys_new
            if iterations % 5 and iterations != MAX_ITER:
                continue
            ax = self._a(xs, names)
            px = self._p(xs)
            aty = self._at(ys, names)
            r_prim = max(float(np.max(np.abs(a - z))) for a, z in zip(ax, zs, strict=True))
            r_dual = float(np.max(np.abs(px + gs + aty)))
            scale_p = max(max(float(np.max(np.abs(a))) for a in ax), max(float(np.max(np.abs(z))) for z in zs))
            scale_d = max(float(np.max(np.abs(px))), float(np.max(np.abs(aty))), float(np.max(np.abs(gs))))
            converged = (r_prim <= EPS_ABS + EPS_REL * scale_p) and (r_dual <= EPS_ABS + EPS_REL * scale_d)
            if self._infeasible(ys, ys_prev, names, lows, highs):
                status = "primal_infeasible"
                break
            if converged or iterations % POLISH_EVERY == 0:
                refined = self._settled(self._refine(g, bounds, names, ys), bounds)
                if (refined is None and converged and anchor is not None and self._active_set_applies()
                        and self.violation(anchor, bounds) <= self._feasible_tol()):
                    refined = self._settled(self._primal_active_set(g, bounds, self.toward(anchor, xs * self.sx,
                                                                                            bounds)[0]), bounds)
                if refined is not None:
                    best, refinements = refined
                    status = "solved"
                    break
                if converged:
                    status = "solved_inaccurate"
                    break
            if iterations % ADAPT_EVERY == 0:
                ratio = math.sqrt((r_prim / max(scale_p, 1e-300)) / max(r_dual / max(scale_d, 1e-300), 1e-300))
                if ratio > ADAPT_FACTOR or ratio < 1.0 / ADAPT_FACTOR:
                    for name in rho:  # the multipliers stay: they do not depend on rho
                        rho[name] = min(max(rho[name] * ratio, RHO_MIN), RHO_MAX)
                    self._factorise(rho)
        if best is None:
            x, active, stationarity = xs * self.sx, self._active_from_duals(names, ys), None
        else:
            x, active, stationarity, multipliers = best
            xs, ys = x / self.sx, [self._scaled_multiplier(name, multipliers[name]) for name in names]
        if stationarity is None:
            stationarity = self._stationarity(x, g, names, ys)
        return QpSolution(x=x, status=status, iterations=iterations, refinements=refinements,
                          objective=self.objective(x, g), violation=self.violation(x, bounds),
                          stationarity=stationarity, active=active,
                          _state=(xs, None, list(zip(names, ys, strict=True)), dict(rho)))

    def _unconstrained(self, g: np.ndarray) -> QpSolution:
        rhs = -g
        if self.structure == "dense":
            import scipy.linalg

            P = self.q * (self._dense.T @ self._dense) + self.c * np.eye(self.n)
            x = scipy.linalg.solve(P, rhs, assume_a="pos")
        else:
            self._factorise({})
            x = self._solve_system(rhs * self.sx / self.cost_scale, np.zeros(self.n)) * self.sx
        return QpSolution(x=x, status="solved", iterations=0, refinements=0, objective=self.objective(x, g),
                          violation=0.0, stationarity=0.0)

    def _infeasible(self, ys, ys_prev, names, lows, highs) -> bool:
        dy = [a - b for a, b in zip(ys, ys_prev, strict=True)]
        norm = max(float(np.max(np.abs(d))) for d in dy)
        if norm == 0.0:
            return False
        if float(np.max(np.abs(self._at(dy, names)))) > EPS_INFEASIBLE * norm:
            return False
        support = 0.0
        for d, lo, hi in zip(dy, lows, highs, strict=True):
            pos, neg = np.maximum(d, 0.0), np.minimum(d, 0.0)
            with np.errstate(invalid="ignore"):
                if np.any((pos > 0) & ~np.isfinite(hi)) or np.any((neg < 0) & ~np.isfinite(lo)):
                    return False
                support += float(np.sum(np.where(pos > 0, hi * pos, 0.0)) + np.sum(np.where(neg < 0, lo * neg, 0.0)))
        return support < -EPS_INFEASIBLE * norm

    # ---- checks ----------------------------------------------------------------------------------
    def objective(self, x: np.ndarray, g: np.ndarray) -> float:
        """``1/2 x^T P x + g^T x``."""
        hx = self.H.matvec(x)
        return float(0.5 * (self.q * hx @ hx + self.c * x @ x) + g @ x)

    def violation(self, x: np.ndarray, bounds: QpBounds | None = None) -> float:
        """Largest violation of a bound by ``x`` (0 when feasible)."""
        bounds = bounds or QpBounds()
        worst = 0.0
        if self.has_box:
            worst = max(worst, float(np.max(np.maximum(self.lower - x, x - self.upper), initial=0.0)))
        if self.rate is not None:
            worst = max(worst, float(np.max(np.abs(_difference(x)) - self.rate, initial=0.0)))
        if self.has_output:
            hx = self.H.matvec(x)
            lo = -np.inf if bounds.out_lower is None else bounds.out_lower
            hi = np.inf if bounds.out_upper is None else bounds.out_upper
            worst = max(worst, float(np.max(np.maximum(lo - hx, hx - hi), initial=0.0)))
        return worst

    def toward(self, anchor: np.ndarray, x: np.ndarray, bounds: QpBounds | None = None) -> tuple[np.ndarray, float]:
        """``(anchor + theta (x - anchor), theta)`` with the largest ``theta`` in [0, 1] that keeps every bound.

        For a feasible ``anchor`` (the previous trial's input) the result is feasible exactly (to rounding), and
        by convexity its objective is at most the larger of the two end points'.  Rows the anchor itself leaves
        (rounding) do not limit ``theta``.
        """
        bounds = bounds or QpBounds()
        d = x - anchor
        theta = 1.0
        zero = np.zeros(self.n, np.int8)
        rows = self._rows_of(anchor, bounds, zero if self.has_box else None, zero[:-1] if self.rate is not None
                             else None, zero if self.has_output else None)
        steps = self._rows_of(d, bounds, zero if self.has_box else None, zero[:-1] if self.rate is not None
                              else None, zero if self.has_output else None)
        for (_, _, v0, lo, hi, _), (_, _, s, _, _, _) in zip(rows, steps, strict=True):
            with np.errstate(divide="ignore", invalid="ignore"):
                up = np.where(s > 0, np.maximum(hi - v0, 0.0) / s, np.inf)
                down = np.where(s < 0, np.minimum(lo - v0, 0.0) / s, np.inf)
            theta = min(theta, float(np.min(up, initial=np.inf)), float(np.min(down, initial=np.inf)))
        theta = max(theta, 0.0)
        return anchor + theta * d, theta

    def _row_factor(self, name: str) -> float:
        """Unscaled multiplier = this factor x scaled multiplier, for a block of rows."""
        f = self.cost_scale / self.sx
        return f if name == "box" else f * (self._rate_scale if name == "rate" else self._out_scale)

    def _scaled_multiplier(self, name: str, y: np.ndarray) -> np.ndarray:
        return y / self._row_factor(name)

    def _stationarity(self, x, g, names, ys) -> float:
        xs = x / self.sx
        px, aty, gs = self._p(xs), self._at(ys, names), g * self.sx / self.cost_scale
        scale = max(float(np.max(np.abs(px))), float(np.max(np.abs(aty))), float(np.max(np.abs(gs))), 1e-300)
        return float(np.max(np.abs(px + gs + aty))) / scale

    def _active_from_duals(self, names, ys) -> dict:
        # ADMM's multiplier of a row is exactly 0 unless its last projection clipped the row at a bound
        return {name: np.sign(y).astype(np.int8) for name, y in zip(names, ys, strict=True)}

    # ---- the active-set refinement -----------------------------------------------------------------
    def _refine(self, g: np.ndarray, bounds: QpBounds, names, ys,
                initial: dict | None = None) -> tuple[tuple, int] | None:
        """``((x, active, stationarity, multipliers), corrections)``: an exact KKT point from ADMM's active set (or
        ``initial``), corrected until it holds; None if it does not settle."""
        active = self._active_from_duals(names, ys) if initial is None else {k: v.copy() for k, v in initial.items()}
        box = active.get("box", np.zeros(self.n, np.int8)) if self.has_box else None
        rate = active.get("rate", np.zeros(self.n - 1, np.int8)) if self.rate is not None else None
        out = active.get("output", np.zeros(self.n, np.int8)) if self.has_output else None
        for _, a, _, lo, hi, _ in self._rows_of(np.zeros(self.n), bounds, box, rate, out):
            # a multiplier of rounding size can mark a row active at a side without a bound: not a candidate
            a[(a < 0) & ~np.isfinite(lo)] = 0
            a[(a > 0) & ~np.isfinite(hi)] = 0
        seen = set()
        every = True  # first every correction at once (the primal-dual active-set method), one by one on a cycle
        for count in range(REFINE_MAX):
            key = (None if box is None else box.tobytes(), None if rate is None else rate.tobytes(),
                   None if out is None else out.tobytes())
            if key in seen:
                if not every:
                    return None
                every = False
            seen.add(key)
            solved = self._equality_solve(g, bounds, box, rate, out)
            if solved is None:
                return None
            x, y_box, y_rate, y_out, stationarity, box = solved
            tol_x = FEASIBILITY_RTOL * self.sx
            tol_y = MULTIPLIER_RTOL * max(float(np.max(np.abs(g))), 1e-300)  # a multiplier near 0 is of either sign
            # candidate corrections (block, row, new sign, score): a multiplier of the wrong sign leaves the set, a
            # violated row enters it; scores are comparable across blocks (multipliers times the row's norm,
            # violations over it).  After a cycle, one correction per step: the largest.
            moves = []
            blocks = (("box", box, y_box, 1.0), ("rate", rate, y_rate, math.sqrt(2.0)),
                      ("output", out, y_out, self.h_norm))
            for name, a, y, norm in blocks:
                if a is None:
                    continue
                wrong = np.flatnonzero(((a > 0) & (y < -tol_y)) | ((a < 0) & (y > tol_y)))
                moves += [(name, int(i), 0, abs(float(y[i])) * norm / max(float(np.max(np.abs(g))), 1e-300))
                          for i in wrong]
            for name, a, value, lo, hi, norm in self._rows_of(x, bounds, box, rate, out):
                low = np.flatnonzero((value < lo - tol_x * norm) & (a == 0))
                high = np.flatnonzero((value > hi + tol_x * norm) & (a == 0))
                moves += [(name, int(i), -1, float(lo[i] - value[i]) / norm / self.sx) for i in low]
                moves += [(name, int(i), 1, float(value[i] - hi[i]) / norm / self.sx) for i in high]
            changed = bool(moves)
            new_box, new_rate, new_out = (None if a is None else a.copy() for a in (box, rate, out))
            chosen = moves if every else [max(moves, key=lambda m: m[3])] if moves else []
            for name, i, sign, _ in chosen:
                {"box": new_box, "rate": new_rate, "output": new_out}[name][i] = sign
            if not changed:
                blocks = (("box", box, y_box), ("rate", rate, y_rate), ("output", out, y_out))
                active = {k: a for k, a, _ in blocks if a is not None}
                multipliers = {k: y for k, a, y in blocks if a is not None}
                return (x, active, stationarity, multipliers), count
            box, rate, out = new_box, new_rate, new_out
        return None

    def _active_set_applies(self) -> bool:
        """The primal active-set method runs up to :data:`ACTIVE_SET_MAX_N` (each step a dense solve) and matrix-free
        without output rows (each step a CG solve, at most :data:`ACTIVE_SET_STEPS`)."""
        return self.n <= ACTIVE_SET_MAX_N or (self.structure == "operator" and not self.has_output)

    def _settled(self, refined, bounds: QpBounds):
        """``refined`` if its point meets every bound (an inconsistent working set may leave a row), else None."""
        if refined is None:
            return None
        x = refined[0][0]
        tol = self._feasible_tol() * max(1.0, self.h_norm if self.has_output else 1.0)
        return refined if self.violation(x, bounds) <= tol else None

    def _feasible_tol(self) -> float:
        return FEASIBILITY_RTOL * self.sx

    def _primal_active_set(self, g: np.ndarray, bounds: QpBounds, x: np.ndarray) -> tuple[tuple, int] | None:
        """A primal active-set method (Nocedal & Wright, Algorithm 16.3) from a feasible ``x``: the working set
        starts as the rows active at ``x``; each step minimises on the working set, moves as far as the bounds
        allow and adds the blocking row, or drops the row whose multiplier has the wrong sign."""
        tol_x = self._feasible_tol()
        tol_y = MULTIPLIER_RTOL * max(float(np.max(np.abs(g))), 1e-300)
        work = {}
        for name, _, value, lo, hi, norm in self._rows_of(x, bounds, *self._empty_sets()):
            a = np.zeros(value.size, np.int8)
            a[np.isfinite(lo) & (value <= lo + tol_x * norm)] = -1
            a[np.isfinite(hi) & (value >= hi - tol_x * norm)] = 1
            work[name] = a
        for count in range(2 * self.n + 20 if self.n <= ACTIVE_SET_MAX_N else ACTIVE_SET_STEPS):
            box, rate, out = work.get("box"), work.get("rate"), work.get("output")
            solved = self._equality_solve(g, bounds, box, rate, out)
            if solved is None:
                return None
            xw, y_box, y_rate, y_out, stationarity, kept_box = solved
            if box is not None:
                work["box"] = box = kept_box
            p = xw - x
            if float(np.max(np.abs(p))) <= tol_x:
                x = xw
                worst, drop = tol_y, None
                for name, a, y in (("box", box, y_box), ("rate", rate, y_rate), ("output", out, y_out)):
                    if a is None:
                        continue
                    wrong = np.where(((a > 0) & (y < 0)) | ((a < 0) & (y > 0)), np.abs(y), 0.0)
                    i = int(np.argmax(wrong)) if wrong.size else 0
                    if wrong.size and wrong[i] > worst:
                        worst, drop = wrong[i], (name, i)
                if drop is None:
                    blocks = (("box", box, y_box), ("rate", rate, y_rate), ("output", out, y_out))
                    active = {k: a for k, a, _ in blocks if a is not None}
                    multipliers = {k: y for k, a, y in blocks if a is not None}
                    return (x, active, stationarity, multipliers), count
                work[drop[0]][drop[1]] = 0
                continue
            theta, block = 1.0, None
            for (name, a, v0, lo, hi, _), (_, _, step, _, _, _) in zip(
                    self._rows_of(x, bounds, box, rate, out), self._rows_of(p, QpBounds(), *self._empty_sets()),
                    strict=True):
                free = a == 0
                with np.errstate(divide="ignore", invalid="ignore"):
                    up = np.where(free & (step > 0), np.maximum(hi - v0, 0.0) / step, np.inf)
                    down = np.where(free & (step < 0), np.minimum(lo - v0, 0.0) / step, np.inf)
                for sign, limit in ((1, up), (-1, down)):
                    i = int(np.argmin(limit)) if limit.size else 0
                    if limit.size and limit[i] < theta:
                        theta, block = float(limit[i]), (name, i, sign)
            x = x + theta * p
            if block is not None:
                work[block[0]][block[1]] = block[2]
        return None

    def _empty_sets(self):
        """Empty working sets of the blocks present (box, rate, output)."""
        return (np.zeros(self.n, np.int8) if self.has_box else None,
                np.zeros(self.n - 1, np.int8) if self.rate is not None else None,
                np.zeros(self.n, np.int8) if self.has_output else None)

    def _rows_of(self, x, bounds, box, rate, out):
        """``(block, active, row values, lower, upper, row norm)`` of each block of rows present."""
        rows = []
        if box is not None:
            rows.append(("box", box, x, self.lower, self.upper, 1.0))
        if rate is not None:
            d = np.full(self.n - 1, self.rate)
            rows.append(("rate", rate, _difference(x), -d, d, math.sqrt(2.0)))
        if out is not None:
            lo = np.full(self.n, -np.inf) if bounds.out_lower is None else np.asarray(bounds.out_lower, float)
            hi = np.full(self.n, np.inf) if bounds.out_upper is None else np.asarray(bounds.out_upper, float)
            rows.append(("output", out, self.H.matvec(x), lo, hi, self.h_norm))
        return rows

    def _equality_solve(self, g, bounds, box, rate, out):
        """The QP with the active rows as equalities: ``(x, y_box, y_rate, y_out, stationarity)`` or None."""
        n = self.n
        # runs of samples linked by active rate rows; offsets along each run
        link = np.zeros(n - 1, bool) if rate is None else rate != 0
        starts = np.flatnonzero(np.concatenate([[True], ~link]))
        run_of = np.cumsum(np.concatenate([[True], ~link])) - 1
        step = np.zeros(n)
        if rate is not None:
            step[1:] = rate * self.rate
        offset = np.cumsum(step)
        offset -= offset[starts][run_of]
        n_runs = starts.size
        base = np.zeros(n_runs)
        fixed = np.zeros(n_runs, bool)
        keep_box = np.zeros(n, np.int8) if box is None else box.copy()
        if box is not None:
            for t in np.flatnonzero(box):
                j = run_of[t]
                if fixed[j]:
                    keep_box[t] = 0  # one box row fixes a run; the others are checked as inequalities
                    continue
                fixed[j] = True
                base[j] = (self.upper[t] if box[t] > 0 else self.lower[t]) - offset[t]
        x0 = offset + np.where(fixed[run_of], base[run_of], 0.0)
        free_mask = ~fixed[run_of]
        idx = np.flatnonzero(free_mask)
        group_starts = np.flatnonzero(np.concatenate([[True], np.diff(run_of[idx]) != 0])) if idx.size else idx
        out_rows = np.zeros(0, int) if out is None else np.flatnonzero(out)
        b_out = np.zeros(out_rows.size)
        if out_rows.size:
            lo, hi = bounds.out_lower, bounds.out_upper
            b_out = np.where(out[out_rows] > 0, hi[out_rows] if hi is not None else np.nan,
                             lo[out_rows] if lo is not None else np.nan)
            if not np.all(np.isfinite(b_out)):
                return None
        if self.structure != "dense":
            return self._equality_solve_operator(g, bounds, x0, idx, group_starts, out_rows, b_out, run_of,
                                                 keep_box, rate, out, offset)
        import scipy.linalg

        if self._P is None:
            self._P = self.q * (self._dense.T @ self._dense)
            self._P[np.diag_indices(n)] += self.c
        P = self._P
        mu = np.zeros(out_rows.size)
        x = x0.copy()
        if idx.size:
            R = np.add.reduceat(np.add.reduceat(P[np.ix_(idx, idx)], group_starts, axis=0), group_starts, axis=1)
            rhs = -np.add.reduceat((P @ x0 + g)[idx], group_starts)
            try:
                factor = scipy.linalg.cho_factor(R)
            except np.linalg.LinAlgError:
                return None
            if out_rows.size:
                G = np.add.reduceat(self._dense[np.ix_(out_rows, idx)], group_starts, axis=1)
                bp = b_out - self._dense[out_rows] @ x0
                RG = scipy.linalg.cho_solve(factor, G.T)
                S = G @ RG
                # least squares: a degenerate active set (dependent output rows) has minimum-norm multipliers
                mu = np.linalg.lstsq(S, G @ scipy.linalg.cho_solve(factor, rhs) - bp, rcond=None)[0]
                w = scipy.linalg.cho_solve(factor, rhs - G.T @ mu)
            else:
                w = scipy.linalg.cho_solve(factor, rhs)
            x[idx] += np.repeat(w, np.diff(np.append(group_starts, idx.size)))
        elif out_rows.size:
            if np.max(np.abs(self._dense[out_rows] @ x0 - b_out)) > FEASIBILITY_RTOL * self.sx * self.h_norm:
                return None
        grad = P @ x + g
        if out_rows.size:
            grad = grad + self._dense[out_rows].T @ mu
        return self._multipliers(x, grad, run_of, keep_box, rate, out, out_rows, mu, g)

    def _equality_solve_operator(self, g, bounds, x0, idx, group_starts, out_rows, b_out, run_of, keep_box, rate,
                                 out, offset):
        """:meth:`_equality_solve` matrix-free: CG on the reduced Hessian (no output rows)."""
        if out_rows.size:
            return None
        from scipy.sparse.linalg import LinearOperator, cg

        x = x0.copy()
        H, q, c = self.H, self.q, self.c
        if idx.size:
            lengths = np.diff(np.append(group_starts, idx.size))

            def expand(w):
                v = np.zeros(self.n)
                v[idx] = np.repeat(w, lengths)
                return v

            def reduced(w):
                v = expand(w)
                pv = q * H.rmatvec(H.matvec(v)) + c * v
                return np.add.reduceat(pv[idx], group_starts)

            p0 = q * H.rmatvec(H.matvec(x0)) + c * x0
            rhs = -np.add.reduceat((p0 + g)[idx], group_starts)
            if self._reduced_prec is None:
                self._reduced_prec = self._preconditioner(q, c, 0.0)
            full = self._reduced_prec

            def precondition(w):  # the circulant preconditioner of the whole system, restricted to the unknowns
                return np.add.reduceat(full(expand(w))[idx], group_starts)

            op = LinearOperator((group_starts.size,) * 2, matvec=reduced, dtype=float)
            m = LinearOperator((group_starts.size,) * 2, matvec=precondition, dtype=float)
            # CG starts from the last point of this solve (the previous trial's solution first): a few rows differ
            w0 = None if self._eq_start is None else np.add.reduceat((self._eq_start - x0)[idx], group_starts) / lengths
            w, info = cg(op, rhs, x0=w0, rtol=1e-12, atol=0.0, maxiter=2000, M=m)
            if info != 0:
                return None
            x = expand(w) + x0
            self._eq_start = x
        grad = q * H.rmatvec(H.matvec(x)) + c * x + g
        return self._multipliers(x, grad, run_of, keep_box, rate, out, out_rows, np.zeros(0), g)

    def _multipliers(self, x, grad, run_of, box, rate, out, out_rows, mu, g):
        """Box and rate multipliers along each run from ``r = -(P x + g + H_J^T mu)``; the stationarity left."""
        n = self.n
        r = -grad
        y_rate = np.zeros(n - 1)
        y_box = np.zeros(n)
        starts = np.flatnonzero(np.concatenate([[True], np.diff(run_of) != 0]))
        ends = np.append(starts[1:], n)
        csum = np.concatenate([[0.0], np.cumsum(r)])
        for s0, s1 in zip(starts, ends, strict=True):
            if s1 - s0 == 1 and box[s0] == 0:
                continue
            pinned = np.flatnonzero(box[s0:s1])
            p = s0 + int(pinned[0]) if pinned.size else s1  # no box row: the whole run is forward
            # forward: y_s = -sum_{s0..s} r for s < p; backward: y_{s-1} = sum_{s..s1-1} r for s > p
            t = np.arange(s0, min(p, s1 - 1))
            y_rate[t] = -(csum[t + 1] - csum[s0])
            t = np.arange(p, s1 - 1)
            y_rate[t] = csum[s1] - csum[t + 1]
            if pinned.size:
                y_box[p] = csum[s1] - csum[s0]
        residual = r - y_box - _difference_t(y_rate) if n > 1 else r - y_box
        scale = max(float(np.max(np.abs(grad))), float(np.max(np.abs(g))), 1e-300)
        stationarity = float(np.max(np.abs(residual))) / scale
        if stationarity > 1e-6:
            return None
        y_out = np.zeros(n)
        if out_rows.size:
            y_out[out_rows] = mu
        return x, y_box, y_rate, y_out, stationarity, None if self.lower is None or not self.has_box else box
