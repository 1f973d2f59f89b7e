"""A law's trial map above the dense limit: ``H`` by its Markov parameters, ``M`` as an operator, never formed.

The structured counterpart of :mod:`smcilc.optim.trial_map` / :mod:`smcilc.optim.map_checks` for the laws
that are not gamma-laws (no ``N x N`` matrix, no ``O(N^3)`` work):

* a **filter** law applies ``M x = Q (x - L (H x))`` by convolutions.  With ``Q = 1`` and a causal ``L``
  it is lower-triangular Toeplitz with first column ``a = delta - l * h``: ``rho = |a_0|`` exactly, the
  powers bounded through the convolution powers of ``a`` (:class:`smcilc.optim.structured.ConvolutionPowers`),
  the transient growth by :func:`smcilc.optim.growth.toeplitz_growth`.  Otherwise ``M`` is the section
  ``T_N(p)`` of its symbol ``p = Q (1 - L G)`` except in its first ``m_Q - 1 - j_Q`` (with a lead in ``L``)
  and last ``j_Q + j_L`` rows (the signals the finite trial cuts off), computed exactly: ``||M||_2`` is
  bounded by the symbol's sup and an eigenvalue problem the size of those rows
  (:meth:`ToeplitzMap.filter_norm_bounds`); a sparse SVD of the operator gives the lower bound;
* the **model-inverse** and **norm-optimal** maps are symmetric functions of ``H'H`` (with ``Q = 1``):
  their norms follow from ``sigma_max(H)`` (bracketed by a sparse SVD and the symbol) and from
  ``sigma_min(H) > 0``, which holds exactly when ``h_0 != 0`` (``H`` lower-triangular).

Their updates (for the co-simulation check and the error floor) are solved by conjugate gradients with
T. Chan's circulant preconditioner, computed here.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, cg, gmres, svds

from smcilc.optim.check import Check, status_of
from smcilc.optim.growth import TransientGrowth, toeplitz_growth
from smcilc.optim.map_checks import CONVERGENCE, MAP_MONOTONE, WELL_POSED_MAX_CONDITION, map_symbol, symbol_sup
from smcilc.optim.structured import ConvolutionPowers, ToeplitzLinearOperator, symbol_peak
from smcilc.optim.trial_map import Filter, TrialMap

__all__ = ["ToeplitzMap"]

_CG_RTOL = 1e-12
_CG_MAXITER = 5000
_SVDS_ITERATIONS = 40


def _sigma_max(H: ToeplitzLinearOperator) -> tuple[float, float]:
    """``(lower, upper)`` of ``||H||_2``: a sparse SVD's Ritz value and ``min(||h||_1, sup |G| + slack)``."""
    peak, slack, w = symbol_peak(H.markov)
    upper = min(float(np.sum(np.abs(H.markov))), peak + slack)
    t = np.arange(H.N)
    v0 = np.sin(np.pi * (t + 0.5) / H.N) * np.cos(w * t)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lower = float(svds(H, k=1, solver="lobpcg", v0=v0, maxiter=_SVDS_ITERATIONS, return_singular_vectors=False)[0])
    return min(lower, upper), upper


@dataclass
class ToeplitzMap:
    """The update ``u_(k+1) = U u_k + K e_k`` and the map ``M = U - K H`` of a record, as operators."""

    tm: TrialMap
    H: ToeplitzLinearOperator

    def __post_init__(self) -> None:
        self.N = self.H.N
        self._m = 1 << max(1, (2 * self.N - 1).bit_length())
        self.condition_upper: float | None = None  # of what the law inverts (set by :meth:`checks`)

    # ------------------------------------------------------------------ the law's operators
    def _filter(self, F: Filter, x: NDArray[np.float64], adjoint: bool = False) -> NDArray[np.float64]:
        return F.apply_transpose(x) if adjoint else F.apply(x)

    def _normal(self, shift: float, q: float = 1.0) -> LinearOperator:
        H = self.H
        return LinearOperator(H.shape, matvec=lambda v: q * H.rmatvec(H.matvec(np.ravel(v))) + shift * np.ravel(v),
                              dtype=float)

    def _preconditioner(self, q: float, shift: float) -> LinearOperator:
        """``(q C'C + shift I)^-1`` for T. Chan's optimal circulant ``C`` of ``H`` (two length-N FFTs)."""
        n = self.N
        c = (n - np.arange(n)) / n * self.H.markov
        weight = 1.0 / (q * np.abs(scipy.fft.rfft(c)) ** 2 + shift)
        return LinearOperator((n, n), matvec=lambda v: scipy.fft.irfft(weight * scipy.fft.rfft(np.ravel(v)), n),
                              dtype=float)

    def _solve(self, q: float, shift: float, rhs: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(q H'H + shift I)^-1 rhs`` by preconditioned conjugate gradients."""
        if not np.any(rhs):
            return np.zeros_like(rhs)
        x, info = cg(self._normal(shift, q), rhs, rtol=_CG_RTOL, atol=0.0, maxiter=_CG_MAXITER,
                     M=self._preconditioner(q, shift) if shift > 0 else None)
        if info != 0:
            raise ArithmeticError(f"conjugate gradients did not reach {_CG_RTOL:g} in {_CG_MAXITER} iterations")
        return x

    def update(self, u: NDArray[np.float64], e: NDArray[np.float64]) -> NDArray[np.float64]:
        """``u_(k+1)`` from ``u_k`` and ``e_k``."""
        tm = self.tm
        if tm.form == "filter":
            return tm.Q.apply(u + tm.L.apply(e))
        if tm.form == "model_inverse":
            return tm.Q.apply(u + tm.learning_rate * self._solve(1.0, tm.regularisation, self.H.rmatvec(e)))
        q, r, s = tm.q_weight, tm.r_weight, tm.s_weight
        rhs = q * self.H.rmatvec(self.H.matvec(u) + e) + r * u
        return self._solve(q, r + s, rhs)

    def operator(self) -> LinearOperator:
        """``M`` as a LinearOperator (filter laws)."""
        tm = self.tm
        H = self.H

        def mv(x):
            x = np.ravel(x)
            return tm.Q.apply(x - tm.L.apply(H.matvec(x)))

        def rmv(x):
            y = tm.Q.apply_transpose(np.ravel(x))
            return y - H.rmatvec(tm.L.apply_transpose(y))

        return LinearOperator(H.shape, matvec=mv, rmatvec=rmv, dtype=float)

    @property
    def triangular(self) -> bool:
        """``M`` is lower-triangular Toeplitz (a filter law with ``Q = 1`` and a causal ``L``)."""
        return self.tm.form == "filter" and self.tm.Q.identity and self.tm.L.causal

    def first_column(self) -> NDArray[np.float64]:
        """``a`` with ``M = T_N(a)`` (only where :attr:`triangular`)."""
        return self.operator().matvec(np.eye(1, self.N, 0).ravel())

    # ------------------------------------------------------------------ norms
    def boundary_rows(self) -> list[int]:
        """The rows where ``M`` differs from the section of its symbol (module docstring)."""
        q, lf = self.tm.Q, self.tm.L
        top = max(0, len(q.taps) - 1 - q.center) if lf.center > 0 else 0
        bottom = max(0, q.center) + max(0, lf.center)
        return sorted(set(range(min(self.N, top))) | set(range(max(0, self.N - bottom), self.N)))

    def filter_norm_bounds(self) -> dict[str, Any]:
        """``lower`` (sparse SVD), ``upper`` of ``||M||_2`` for a filter law.

        ``M`` equals the symbol's section ``T = T_N(p)`` except in ``R`` boundary rows, where ``M`` has the
        rows ``B`` and ``T`` the rows ``T_b``: ``||M x||^2 = ||T x||^2 + x'(B'B - T_b'T_b) x``, so
        ``||M||_2^2 <= (sup |P| + slack)^2 + lambda_max(B'B - T_b'T_b)``, the last an eigenvalue problem of size
        ``2 R`` (``W = [B; T_b]``, the nonzero eigenvalues of ``W' D W`` are those of ``G^(1/2) D G^(1/2)``,
        ``G = W W'``, ``D = diag(I, -I)``).
        """
        p = map_symbol(self.tm, self.H.markov)
        peak, slack, w_peak, _, _ = symbol_sup(p)
        start = -self.tm.Q.center - self.tm.L.center  # time of p[0]
        op = self.operator()
        rows = self.boundary_rows()
        boundary = 0.0
        if rows:
            B = np.array([op.rmatvec(np.eye(1, self.N, t).ravel()) for t in rows])
            idx = np.array(rows)[:, None] - np.arange(self.N)[None, :] - start
            Tb = np.where((idx >= 0) & (idx < p.size), p[np.clip(idx, 0, p.size - 1)], 0.0)
            W = np.vstack([B, Tb])
            vals, vecs = np.linalg.eigh(W @ W.T)
            root = (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T
            D = np.r_[np.ones(len(rows)), -np.ones(len(rows))]
            boundary = max(0.0, float(np.linalg.eigvalsh(root @ (D[:, None] * root))[-1]))
        section = min(peak + slack, float(np.sum(np.abs(p))))
        upper = math.sqrt(section**2 + boundary)
        nb = math.sqrt(boundary)
        t = np.arange(self.N)
        v0 = np.sin(np.pi * (t + 0.5) / self.N) * np.cos(w_peak * t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lower = float(svds(op, k=1, solver="lobpcg", v0=v0, maxiter=_SVDS_ITERATIONS,
                               return_singular_vectors=False)[0])
        return {"lower": min(lower, upper), "upper": upper, "boundary_norm": nb, "boundary_rows": len(rows),
                "symbol_peak": peak, "grid_slack": slack}

    def symmetric_norm_bounds(self) -> dict[str, Any]:
        """Bounds of ``||M||_2 = rho(M)`` for the model-inverse (``Q = 1``) and norm-optimal maps, from ``sigma(H)``."""
        tm = self.tm
        lo, hi = _sigma_max(self.H)
        invertible = bool(self.H.markov[0] != 0.0)  # sigma_min(H) > 0 exactly
        if tm.form == "norm_optimal":
            q, r, s = tm.q_weight, tm.r_weight, tm.s_weight
            upper = r / (r + s)  # sigma_min >= 0
            lower = r / (r + s + q * hi**2)
            strict = s > 0 or invertible
            cond = (q * hi**2 + r + s) / (r + s)
        else:
            b, eps = tm.learning_rate, tm.regularisation

            def f(sig: float) -> float:  # eigenvalue of M for a singular value sig of H
                return 1.0 - b * sig**2 / (sig**2 + eps) if sig > 0 or eps > 0 else 1.0 - b

            upper = max(1.0, abs(f(hi)))  # f(sigma_min) < 1 is not bounded away from 1 without sigma_min
            lower = max(abs(f(lo)), 0.0)
            strict = invertible and abs(f(hi)) < 1.0
            cond = (hi**2 + eps) / eps if eps > 0 else math.inf
            if abs(f(lo)) >= 1.0 and lo > 0:
                strict = False
        return {"lower": lower, "upper": upper, "strict": strict, "sigma_max": (lo, hi), "invertible": invertible,
                "condition_upper": cond}

    # ------------------------------------------------------------------ checks
    def checks(self, uncertainty: float) -> tuple[list[Check], TransientGrowth | None, float | None]:
        """converges, monotone and well-posed of the law: ``(checks, growth, bound of ||M||_2)``."""
        tm = self.tm
        if tm.form == "filter":
            nb = self.filter_norm_bounds()
            lower, upper = nb["lower"], nb["upper"]
            strict, settled = upper < 1.0, upper < 1.0 or lower >= 1.0
            how = (f"{lower:.6g} <= ||M||_2 <= {upper:.6g} (sparse SVD; the symbol's sup {nb['symbol_peak']:.6g} + "
                   f"slack for the section, {nb['boundary_norm']:.3g} more from the {nb['boundary_rows']} rows the "
                   "trial cuts)")
            kh = np.abs(np.fft.rfft(np.convolve(np.convolve(tm.Q.taps, tm.L.taps), self.H.markov), self._m))
            nkh = float(np.max(kh))
            learns = bool(np.any(np.abs(tm.L.apply(self.H.matvec(np.ones(self.N)))) > 0) and np.any(tm.Q.taps))
            cond = None
        else:
            if tm.form == "model_inverse" and not tm.Q.identity:
                raise NotImplementedError  # handled by the caller as not certified
            nb = self.symmetric_norm_bounds()
            lower, upper, strict = nb["lower"], nb["upper"], nb["strict"]
            settled = strict or lower >= 1.0
            how = (f"||M||_2 = rho(M) is a symmetric function of H'H: {lower:.6g} <= ||M||_2 <= {upper:.6g}, "
                   + ("strictly below 1 (sigma_min(H) > 0: h_0 != 0)" if strict else "not below 1"))
            nkh = 1.0
            learns = nb["sigma_max"][1] > 0
            cond = nb["condition_upper"]
            self.condition_upper = cond
        spread = nkh * uncertainty
        ok = strict
        margin = (1.0 - upper) if ok else (lower - 1.0)
        decided = settled and (margin > spread or (ok and tm.form != "filter"))
        growth = None
        if self.triangular:  # lower-triangular Toeplitz: rho = |a_0| exactly, the powers bounded by convolution
            a = self.first_column()
            rho = abs(float(a[0]))
            cpowers = ConvolutionPowers(a)
            K, examined = cpowers.first_contracting_power()
            agree = not (rho >= 1.0 and K is not None)
            c_ok = rho < 1.0 and agree
            c_decided = (K is not None or rho >= 1.0) and abs(1.0 - rho) > spread
            conv = Check(CONVERGENCE, "rho(M)", "converges", status_of(c_ok),
                         {"rho": rho, "triangular": True, "contracting_power": K, "powers_examined": examined,
                          "structured": True, "uncertainty": uncertainty}, 0.0,
                         f"rho(M) = {rho:.6g} from the diagonal (M is lower-triangular Toeplitz); the bound on the "
                         "powers "
                         + (f"contracts from K = {K}" if K is not None else f"does not contract up to K = {examined}")
                         + ("" if agree else ": the two DISAGREE") + ("" if c_decided else "; UNDECIDED") + ".",
                         decided=c_decided)
            growth = toeplitz_growth(a, None, rho >= 1.0 and agree, log_norm=cpowers.log_bound)
        else:
            conv = Check(CONVERGENCE, "rho(M)", "converges", status_of(ok),
                         {"rho_upper_bound": upper, "norm2_lower": lower, "structured": True,
                          "uncertainty": uncertainty},
                         0.0, f"rho(M) <= ||M||_2 and {how}: " + ("converges." if ok else "not shown to converge")
                         + ("" if decided else "; UNDECIDED above the dense limit") + ".", decided=decided)
        mono = Check(MAP_MONOTONE, "||M||_2", "monotone", status_of(ok),
                     {"norm2": upper if ok else lower, "norm2_lower": lower, "norm2_upper": upper, "structured": True,
                      "norm_change_under_uncertainty": spread,
                      "max_multiplicative_uncertainty": (1.0 - upper) / nkh if ok and upper < 1.0 and nkh > 0
                      else None},
                     0.0, f"{how}: " + ("monotone" if ok else "monotone not shown")
                     + ("" if decided else "; UNDECIDED (the bounds straddle 1 or the uncertainty covers the margin)")
                     + ".", decided=decided)
        well = Check("design well-posed: the law's update is determined", "K H", "well_posed",
                     status_of(learns and (cond is None or cond <= WELL_POSED_MAX_CONDITION)),
                     {"learns": learns, "normal_condition_upper_bound": cond,
                      "max_condition": WELL_POSED_MAX_CONDITION},
                     WELL_POSED_MAX_CONDITION,
                     ("The law learns" if learns else "The law does NOT learn (K H = 0)")
                     + ("" if cond is None else f"; the matrix it inverts has condition number <= {cond:.3g}") + ".")
        if ok and growth is None:
            growth = TransientGrowth(math.log(upper) if upper > 0 else -math.inf, 1, 1, False, False, upper_bound=True,
                                     log_other=math.log(lower) if lower > 0 else None, walked=1)
        return [conv, mono, well], growth, upper

    def floor(self, r: NDArray[np.float64], converges: bool) -> dict[str, Any]:
        """The converged error floor (an iterative solve of the fixed point), zero when ``U = I``."""
        rms_r = float(np.sqrt(np.mean(r**2)))
        if not converges:
            return {"rms": None, "over_initial": None, "how": "not shown to converge: no fixed point"}
        if self.tm.input_identity:
            return {"rms": 0.0, "over_initial": 0.0, "how": "Q = 1: the fixed point leaves no error (e_inf = 0)"}
        tm = self.tm
        if tm.form == "norm_optimal":  # (I - M) u = K r  <=>  (q H'H + s I) u = q H' r
            u = self._solve(tm.q_weight, tm.s_weight, tm.q_weight * self.H.rmatvec(r))
        elif tm.form == "filter":
            op = self.operator()
            lhs = LinearOperator(op.shape, matvec=lambda x: np.ravel(x) - op.matvec(x), dtype=float)
            u, info = gmres(lhs, tm.Q.apply(tm.L.apply(r)), rtol=1e-10, atol=0.0, maxiter=200, restart=100)
            if info != 0:
                return {"rms": None, "over_initial": None, "how": "the fixed point's iterative solve did not converge"}
        else:
            return {"rms": None, "over_initial": None, "how": "not computed above the dense limit for this law"}
        rms = float(np.sqrt(np.mean((r - self.H.matvec(u)) ** 2)))
        return {"rms": rms, "over_initial": rms / rms_r if rms_r > 0 else None,
                "how": "e_inf = r - H (I - M)^-1 K r, solved iteratively on the operator (Q != 1 keeps this error)"}
