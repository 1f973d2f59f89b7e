"""ILC laws for plants with several channels, on block-lifted vectors.

Lifted vectors are time-major (:class:`~smcilc.cosim.ilc.lifted.LiftedOperator`): ``e[t p + i] = e_i(t)``,
``u[t m + j] = u_j(t)``; ``H`` is (N p) x (N m).  The laws, all linear in the error:

- :class:`GainMatrixIlc`, P-type with an m x p gain matrix: ``u_{k+1}(t) = u_k(t) + Gamma e_k(t + d)``, i.e.
  ``du = (I_N kron Gamma) e``;
- :class:`NormOptimalMimoIlc`, norm-optimal ILC with weight matrices ``Q`` (p x p) and ``R`` (m x m):
  ``du = argmin ||e_{k+1}||^2_Q + ||du||^2_R`` on the lifted model, ``(H^T Qb H + Rb) du = H^T Qb e`` with
  ``Qb = I_N kron Q``, ``Rb = I_N kron R``: by Cholesky up to N m = :data:`CHOLESKY_MAX_N`, above it by conjugate
  gradients on ``H v`` and ``H^T v`` preconditioned with the block-circulant (T. Chan) approximation of a
  block-Toeplitz H, inverted frequency by frequency (m x m per frequency);
- :class:`QFilterMimoIlc`, Q-filtered ILC ``u_{k+1} = Q (u_k + L e_k)`` with ``(L e)(t) = Gamma e(t + lead)`` (an
  m x p gain matrix with a lead) and one zero-phase low-pass Q applied to every input;
- :class:`ModelInverseMimoIlc`, ``u_{k+1} = Q (u_k + beta (H^T H + eps I)^{-1} H^T e_k)``, the normal equations
  solved as for the norm-optimal law (Q = I, R = eps I).

Independent learners per channel (``coupling = "diagonal"``) are these laws on the block-diagonal model
:func:`diagonal_model` (input i learns from output i's error with H_ii only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from smcilc.cosim.ilc.fir import Fir
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import BlockToeplitzOperator, DenseOperator, LiftedOperator
from smcilc.cosim.ilc.normal_equations import CG_RTOL, CHOLESKY_MAX_N, NORMAL_SOLVERS, NormalEquations

if TYPE_CHECKING:
    from scipy.sparse.linalg import LinearOperator

__all__ = ["GainMatrixIlc", "ModelInverseMimoIlc", "NormOptimalMimoIlc", "QFilterMimoIlc", "diagonal_model",
           "weight_matrix"]


def weight_matrix(value: float | ArrayLike, size: int, name: str) -> np.ndarray:
    """A weight as a symmetric positive definite ``size`` x ``size`` matrix (a number ``w`` is ``w I``)."""
    w = np.asarray(value, dtype=float)
    w = w * np.eye(size) if w.ndim == 0 else w
    if w.shape != (size, size) or not np.all(np.isfinite(w)) or not np.allclose(w, w.T, rtol=0, atol=0) \
            or np.any(np.linalg.eigvalsh(w) <= 0):
        raise ValueError(f"{name} must be a number > 0 or a symmetric positive definite {size} x {size} matrix")
    return w


def diagonal_model(H: LiftedOperator) -> LiftedOperator:
    """The block-diagonal part of a square-channel ``H``: only the pairs input i -> output i (independent learners).

    Raises
    ------
    ValueError
        If the plant has not as many inputs as outputs.
    """
    m, p = H.inputs, H.outputs
    if m != p:
        raise ValueError(f"independent learners pair input i with output i: {m} inputs and {p} outputs")
    mask = np.eye(p)
    if isinstance(H, BlockToeplitzOperator):
        return BlockToeplitzOperator(H.markov * mask)
    dense = np.asarray(H.toarray()).reshape(H.n, p, H.n, m) * mask[None, :, None, :]
    return DenseOperator(dense.reshape(H.n * p, H.n * m), inputs=m, outputs=p)


class GainMatrixIlc(IlcLaw):
    """P-type ILC with an m x p gain matrix: ``du(t) = Gamma e(t + d)`` for every sample t.

    Parameters
    ----------
    gamma : array_like, shape (m, p)
        The gain matrix (``gamma[j, i]``: input j's correction per unit error of output i).
    n : int
        Trial length N.
    """

    name = "p"

    def __init__(self, gamma: ArrayLike, n: int) -> None:
        super().__init__()
        g = np.array(gamma, dtype=float)
        if g.ndim != 2 or g.size == 0 or not np.all(np.isfinite(g)):
            raise ValueError(f"gamma must be a finite m x p matrix, got {np.asarray(gamma).shape}")
        self.gamma = g
        self.n = int(n)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        m, p = self.gamma.shape
        if e.shape != (self.n * p,):
            raise ValueError(f"e must have length N p = {self.n * p}, got {e.shape}")
        return (e.reshape(self.n, p) @ self.gamma.T).reshape(-1), "linear"

    def _gains(self) -> dict:
        m, p = self.gamma.shape
        return {"gamma": self.gamma.tolist(), "inputs": m, "outputs": p}

    def trial_map(self) -> dict:
        """``u_{k+1} = u_k + Gamma e_k`` as a filter record whose taps are matrices (Q = I_m, L = Gamma)."""
        m = self.gamma.shape[0]
        return {"form": "filter", "Q": {"taps": [np.eye(m).tolist()], "center": 0},
                "L": {"taps": [self.gamma.tolist()], "center": 0}}


def _block_circulant_preconditioner(markov: np.ndarray, q: np.ndarray, r: np.ndarray) -> LinearOperator:
    """``(C^T Qb C + Rb)^{-1}`` for the block-circulant T. Chan approximation ``C`` of a block-Toeplitz H.

    ``C``'s blocks are ``c_k = (N - k) G_k / N``; a length-N FFT block-diagonalises it, so the inverse is one m x m
    inverse per frequency and two transforms per product.
    """
    import scipy.fft
    from scipy.sparse.linalg import LinearOperator

    n, p, m = markov.shape
    c = (n - np.arange(n))[:, None, None] / n * markov
    c_hat = scipy.fft.rfft(c, axis=0)  # (n//2 + 1, p, m)
    normal = np.einsum("fia,ij,fjb->fab", np.conj(c_hat), q, c_hat) + r
    inverse = np.linalg.inv(normal)

    def apply(v: np.ndarray) -> np.ndarray:
        x_hat = scipy.fft.rfft(np.ravel(v).reshape(n, m), axis=0)
        return scipy.fft.irfft(np.einsum("fab,fb->fa", inverse, x_hat), n, axis=0).reshape(-1)

    return LinearOperator((n * m, n * m), matvec=apply, dtype=float)


class WeightedNormal(NormalEquations):
    """The normal equations ``(H^T Qb H + Rb) x = H^T Qb e`` (``Qb = I_N kron Q``, ``Rb = I_N kron R``) of a
    block-lifted ``H``, solved as :class:`~smcilc.cosim.ilc.normal_equations.NormalEquations` solves the SISO ones.

    By Cholesky up to N m = :data:`CHOLESKY_MAX_N` (or ``solver = "cholesky"``), else by conjugate gradients on
    ``H v`` and ``H^T v``, preconditioned with the block-circulant approximation of a block-Toeplitz ``H``.
    ``what`` names the law in the message of a solve that does not converge.
    """

    def __init__(self, H: LiftedOperator, q: np.ndarray, r: np.ndarray, solver: str, what: str) -> None:
        if solver not in NORMAL_SOLVERS:
            raise ValueError(f"solver must be one of {NORMAL_SOLVERS}, got {solver!r}")
        self._H, self.weight_q, self.weight_r, self.what = H, q, r, what
        size = H.shape[1]
        self.n = H.n
        self.solver = solver if solver != "auto" else ("cholesky" if size <= CHOLESKY_MAX_N else "cg")
        n, p, m = H.n, H.outputs, H.inputs
        if self.solver == "cholesky":
            import scipy.linalg

            dense = np.asarray(H.toarray())
            normal = dense.T @ np.kron(np.eye(n), q) @ dense + np.kron(np.eye(n), r)
            self._factor = scipy.linalg.cho_factor(normal)
        else:
            from scipy.sparse.linalg import LinearOperator

            def normal(v: np.ndarray) -> np.ndarray:
                v = np.ravel(v)
                weighted = (H.matvec(v).reshape(n, p) @ q).reshape(-1)
                return H.rmatvec(weighted) + (v.reshape(n, m) @ r).reshape(-1)

            self._normal = LinearOperator((size, size), matvec=normal, dtype=float)
            self._preconditioner = (_block_circulant_preconditioner(H.markov, q, r)
                                    if isinstance(H, BlockToeplitzOperator) else None)

    def solve_for_error(self, e: np.ndarray) -> tuple[np.ndarray, int]:
        """``x`` for the error ``e`` (lifted, length N p) and the CG iterations it took (0 with Cholesky)."""
        n, p = self._H.n, self._H.outputs
        if e.shape != (n * p,):
            raise ValueError(f"e must have length N p = {n * p}, got {e.shape}")
        return self.solve(self._H.rmatvec((e.reshape(n, p) @ self.weight_q).reshape(-1)))


class NormOptimalMimoIlc(IlcLaw):
    """Lifted norm-optimal ILC on a plant with several channels, weight matrices ``Q`` (p x p) and ``R`` (m x m).

    Minimises ``||e_{k+1}||_Qb^2 + ||du||_Rb^2`` for the nominal prediction ``e_{k+1} = e_k - H du``:
    ``du = (H^T Qb H + Rb)^{-1} H^T Qb e_k`` (module docstring for the solvers).

    Parameters
    ----------
    H : LiftedOperator
        The block-lifted model ((N p) x (N m)); a block-diagonal one for independent learners.
    q_weight : float or array_like (p, p)
        Error weight (a number: ``q I``).
    r_weight : float or array_like (m, m)
        Input-change weight (a number: ``r I``).
    solver : {"auto", "cholesky", "cg"}
        ``"auto"``: Cholesky for N m <= :data:`CHOLESKY_MAX_N`, else CG.
    coupling : {"full", "diagonal"}
        Recorded in the law's parameters: what ``H`` is (the caller builds the diagonal model).

    Attributes
    ----------
    cg_iterations : list of int
        CG iterations of each update (empty with Cholesky).
    """

    name = "norm_optimal"
    trial_state = ("cg_iterations",)

    def __init__(self, H: LiftedOperator, q_weight, r_weight, *, solver: str = "auto",
                 coupling: str = "full") -> None:
        super().__init__()
        self.n, self.inputs, self.outputs = H.n, H.inputs, H.outputs
        self.q = weight_matrix(q_weight, self.outputs, "q_weight")
        self.r = weight_matrix(r_weight, self.inputs, "r_weight")
        self.coupling = coupling
        self._equations = WeightedNormal(H, self.q, self.r, solver, "norm-optimal ILC")
        self.solver = self._equations.solver
        self.cg_iterations: list[int] = []

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        du, iterations = self._equations.solve_for_error(e)
        if self.solver == "cg":
            self.cg_iterations.append(iterations)
        return du, "linear"

    def _gains(self) -> dict:
        scalar = (np.array_equal(self.q, self.q[0, 0] * np.eye(self.outputs))
                  and np.array_equal(self.r, self.r[0, 0] * np.eye(self.inputs)))
        out = {"q_weight": float(self.q[0, 0]) if scalar else self.q.tolist(),
               "r_weight": float(self.r[0, 0]) if scalar else self.r.tolist(),
               "n_samples": self.n, "inputs": self.inputs, "outputs": self.outputs, "coupling": self.coupling,
               "solver": self.solver}
        if self.solver == "cg":
            out["cg_rtol"] = CG_RTOL
            out["cg_max_iterations"] = max(self.cg_iterations, default=0)
        return out

    def trial_map(self) -> dict:
        """The norm-optimal record with weight matrices; ``model`` says whether the law used the identified H or
        its block-diagonal part (independent learners)."""
        return {"form": "norm_optimal", "q_weight": self.q.tolist(), "r_weight": self.r.tolist(), "s_weight": 0.0,
                "model": "diagonal" if self.coupling == "diagonal" else "identified"}


def _per_input(fir: Fir, x: np.ndarray, n: int, m: int) -> np.ndarray:
    """``fir`` applied to each input's samples of a time-major lifted ``x`` (length N m)."""
    if fir.is_identity:
        return x.copy()
    op = fir.operator(n)
    columns = x.reshape(n, m)
    return np.column_stack([op.apply(columns[:, j]) for j in range(m)]).reshape(-1)


class QFilterMimoIlc(IlcLaw):
    """Q-filtered ILC on several channels: ``u_{k+1} = Q (u_k + L e_k)``, ``(L e)(t) = Gamma e(t + lead)``.

    Parameters
    ----------
    n : int
        Trial length N.
    gamma : array_like, shape (m, p)
        The learning gain matrix.
    lead : int
        Samples of lead beyond the relative degree (the lifted vectors are already aligned on it); the last
        ``lead`` samples of the trial get no correction (zero outside the trial).
    q_filter : Fir
        The low-pass Q, applied to every input alike.
    design : dict, optional
        How the law was designed (recorded in :meth:`parameters`).
    """

    name = "qfilter"
    trial_state = ("u",)

    def __init__(self, n: int, gamma: ArrayLike, lead: int, q_filter: Fir, design: dict | None = None) -> None:
        super().__init__()
        g = np.array(gamma, dtype=float)
        if g.ndim != 2 or g.size == 0 or not np.all(np.isfinite(g)):
            raise ValueError(f"gamma must be a finite m x p matrix, got {np.asarray(gamma).shape}")
        if not 0 <= int(lead) < int(n):
            raise ValueError(f"lead must be 0 <= lead < N = {n}, got {lead}")
        self.n, self.gamma, self.lead, self.q_filter = int(n), g, int(lead), q_filter
        self.design = dict(design or {})
        self.u = np.zeros(self.n * g.shape[0])

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        m, p = self.gamma.shape
        if e.shape != (self.n * p,):
            raise ValueError(f"e must have length N p = {self.n * p}, got {e.shape}")
        shifted = np.zeros((self.n, p))
        shifted[: self.n - self.lead] = e.reshape(self.n, p)[self.lead:]
        v = self.u + (shifted @ self.gamma.T).reshape(-1)
        return _per_input(self.q_filter, v, self.n, m) - self.u, "linear"

    def _gains(self) -> dict:
        m, p = self.gamma.shape
        return {"gamma": self.gamma.tolist(), "lead": self.lead, "inputs": m, "outputs": p, "n_samples": self.n,
                "design": self.design}

    def trial_map(self) -> dict:
        """A filter record: Q's scalar taps act on every input (``"per_input": true``), L's one tap is Gamma."""
        return {"form": "filter", "Q": {**self.q_filter.to_dict(), "per_input": True},
                "L": {"taps": [self.gamma.tolist()], "center": self.lead}}


class ModelInverseMimoIlc(IlcLaw):
    """Model-inverse ILC on several channels: ``u_{k+1} = Q (u_k + beta (H^T H + eps I)^{-1} H^T e_k)``.

    With Q = 1 the error map ``I - beta H (H^T H + eps I)^{-1} H^T`` is symmetric with eigenvalues
    ``1 - beta s^2 / (s^2 + eps)`` over the singular values of the block-lifted H: monotone for 0 < beta < 2.

    Parameters
    ----------
    H : LiftedOperator
        The block-lifted model.
    learning_rate : float
        ``0 < beta < 2``.
    regularisation : float
        ``eps > 0`` (absolute, in the units of ``H^T H``).
    q_filter : Fir, optional
        Q (default 1), applied to every input alike.
    design : dict, optional
    solver : {"auto", "cholesky", "cg"}
    """

    name = "model_inverse"
    trial_state = ("u", "cg_iterations")

    def __init__(self, H: LiftedOperator, learning_rate: float, regularisation: float, q_filter: Fir | None = None,
                 design: dict | None = None, *, solver: str = "auto") -> None:
        super().__init__()
        if not 0.0 < float(learning_rate) < 2.0:
            raise ValueError(f"learning_rate must satisfy 0 < beta < 2, got {learning_rate}")
        if not (np.isfinite(float(regularisation)) and float(regularisation) > 0.0):
            raise ValueError(f"regularisation must be a finite number > 0, got {regularisation}")
        self.learning_rate, self.regularisation = float(learning_rate), float(regularisation)
        self.n, self.inputs, self.outputs = H.n, H.inputs, H.outputs
        self.q_filter = q_filter or Fir.identity()
        self._equations = WeightedNormal(H, np.eye(H.outputs), self.regularisation * np.eye(H.inputs), solver,
                                         "model-inverse ILC")
        self.solver = self._equations.solver
        self.design = dict(design or {})
        self.cg_iterations: list[int] = []
        self.u = np.zeros(H.n * H.inputs)

    def _correction(self, e: np.ndarray) -> tuple[np.ndarray, str]:
        x, iterations = self._equations.solve_for_error(e)
        if self.solver == "cg":
            self.cg_iterations.append(iterations)
        step = self.learning_rate * x
        if self.q_filter.is_identity:
            return step, "linear"
        return _per_input(self.q_filter, self.u + step, self.n, self.inputs) - self.u, "linear"

    def _gains(self) -> dict:
        out = {"learning_rate": self.learning_rate, "regularisation": self.regularisation, "n_samples": self.n,
               "inputs": self.inputs, "outputs": self.outputs, "solver": self.solver, "design": self.design}
        if self.solver == "cg":
            out["cg_max_iterations"] = max(self.cg_iterations, default=0)
        return out

    def trial_map(self) -> dict:
        return {"form": "model_inverse", "learning_rate": self.learning_rate, "regularisation": self.regularisation,
                "Q": {**self.q_filter.to_dict(), "per_input": True}}
