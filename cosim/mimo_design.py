"""Law design for a campaign on a plant with several channels: resolve its gains from trial 0 and build its law.

- P-type (``law.kind = "p"``): ``gamma = "auto"`` scales the pseudo-inverse of the first Markov block,
  ``Gamma = beta pinv(G_d)``, with ``beta`` the predicted-RMS optimum of trial 1 for that direction (Theorem 3's
  rule for a SISO P-type gain: ``beta = <e_0, w> / <w, w>``, ``w = H (I kron pinv(G_d)) e_0``); a number is
  ``gamma I``, a matrix is used as given.  With ``coupling = "diagonal"`` each channel i designs its own SISO gain
  ``gamma_i`` by the same rule on its own ``H_ii`` and ``e_i`` (independent learners).  A designed gain must give
  ``rho(I - G_d Gamma) < 1`` (the spectral radius of the block trial map's diagonal blocks: Theorem 1 for several
  channels), else the campaign is refused unless ``allow_unsafe_gains``.
- norm-optimal: the weights as given; ``coupling = "diagonal"`` designs on the block-diagonal model.
- Q-filtered (``law.kind = "qfilter"``): ``u_{k+1} = Q (u_k + Gamma e_k(. + lead))``.  ``learning_gain = "auto"``
  is ``beta pinv(G_lead)`` (the Markov block the lead reads, beta the predicted-RMS optimum of trial 1), a number
  ``gamma I`` or an m x p matrix; ``q_cutoff = "auto"`` is the highest cutoff (1, then down by factors 0.8 to 0.01
  of Nyquist) whose zero-phase Butterworth Q of order ``q_order`` gives the frequency-domain bound
  ``max_w sigma_max(Q(w) (I - Gamma e^{j w lead} G(w))) <= 0.999`` on :data:`SYMBOL_POINTS` frequencies, ``G(w)``
  the symbol of the first N identified Markov blocks (a block-Toeplitz H only).
- model-inverse: ``regularisation`` relative to ``||H||_2^2`` (:func:`operator_norm`); ``"auto"`` is the largest of
  1e-1 .. 1e-12 whose law brings the lifted model's error to 1e-6 of e_0 within 20 trials.

The records (:func:`design`) go to the manifest's ``gains``; :func:`build_law` rebuilds the law from them (resume).
"""

from __future__ import annotations

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.fir import Fir, frequency_grid, zero_phase_lowpass
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import BlockToeplitzOperator, LiftedOperator
from smcilc.cosim.ilc.mimo_laws import (
    GainMatrixIlc,
    ModelInverseMimoIlc,
    NormOptimalMimoIlc,
    QFilterMimoIlc,
    diagonal_model,
)
from smcilc.cosim.scenario import Scenario

__all__ = ["block_symbol", "build_law", "design", "filter_bound", "first_block", "operator_norm"]

SYMBOL_POINTS = 512
"""Frequencies of the Q-filter design grid (:func:`smcilc.cosim.ilc.fir.frequency_grid`)."""
MONOTONE_BOUND = 0.999
CUTOFFS = tuple(0.8 ** k for k in range(21))  # 1 down to 0.0115 of Nyquist
REGULARISATIONS = tuple(10.0 ** -k for k in range(1, 13))
MODEL_INVERSE_TARGET, MODEL_INVERSE_TRIALS = 1e-6, 20


def first_block(H: LiftedOperator) -> np.ndarray:
    """``G_d``: the p x m block of H at (0, 0), the first Markov block of the aligned plant."""
    if getattr(H, "markov", None) is not None and np.ndim(H.markov) == 3:
        return np.array(H.markov[0])
    return np.asarray(H.toarray())[: H.outputs, : H.inputs].copy()


def _diagonal_blocks(H: LiftedOperator) -> list[np.ndarray]:
    """Every diagonal block of H (one for a block-Toeplitz H: they are equal)."""
    if getattr(H, "markov", None) is not None and np.ndim(H.markov) == 3:
        return [np.array(H.markov[0])]
    dense, p, m = np.asarray(H.toarray()), H.outputs, H.inputs
    return [dense[t * p:(t + 1) * p, t * m:(t + 1) * m] for t in range(H.n)]


def spectral_radius(H: LiftedOperator, gamma: np.ndarray) -> float:
    """``rho(I - H (I kron Gamma))``: the largest over the diagonal blocks of ``rho(I - G_tt Gamma)``."""
    p = H.outputs
    return max(float(np.max(np.abs(np.linalg.eigvals(np.eye(p) - block @ gamma)))) for block in _diagonal_blocks(H))


def _predicted_scale(H: LiftedOperator, e0: np.ndarray, direction: np.ndarray) -> float:
    """The ``beta`` minimising ``||e_0 - beta H d||`` (``d`` the lifted update direction)."""
    w = H @ direction
    ww = float(w @ w)
    if ww == 0.0:
        raise ValueError("the update direction does not move the predicted error (H d = 0): no gain can be designed")
    return float(e0 @ w) / ww


def operator_norm(H: LiftedOperator) -> float:
    """``||H||_2``: exact (dense SVD) up to 400 rows or columns, else by a sparse SVD (ARPACK) on products."""
    if min(H.shape) <= 400:
        return float(np.linalg.norm(np.asarray(H.toarray()), 2))
    from scipy.sparse.linalg import svds

    return float(svds(H.aslinearoperator(), k=1, return_singular_vectors=False)[0])


def block_symbol(H: BlockToeplitzOperator) -> tuple[np.ndarray, np.ndarray]:
    """The design grid ``w`` and ``G(w) = sum_k G_k e^{-j w k}`` over the identified Markov blocks, (F, p, m)."""
    w = frequency_grid(SYMBOL_POINTS)
    return w, np.einsum("fk,kij->fij", np.exp(-1j * np.outer(w, np.arange(H.n))), H.markov)


def filter_bound(symbol: tuple[np.ndarray, np.ndarray], gamma: np.ndarray, lead: int,
                 q_filter: Fir) -> tuple[float, float]:
    """``max_w sigma_max(Q(w) (I - Gamma e^{j w lead} G(w)))`` on the design grid (``symbol``:
    :func:`block_symbol`), and the frequency where it is largest."""
    w, g = symbol
    learning = np.exp(1j * w * lead)[:, None, None] * gamma[None]  # (F, m, p)
    q = q_filter.symbol(w).real  # zero-phase: real
    maps = q[:, None, None] * (np.eye(gamma.shape[0])[None] - learning @ g)  # the input-side map, m x m
    sigma = np.linalg.svd(maps, compute_uv=False)[:, 0]
    worst = int(np.argmax(sigma))
    return float(sigma[worst]), float(w[worst])


def design(scenario: Scenario, H: LiftedOperator, e0: np.ndarray) -> dict:
    """Resolve the gains of a scenario with several channels from trial-0 data (``e0``: lifted, length N p).

    Raises
    ------
    InputError
        If a designed P-type gain gives ``rho(I - G_d Gamma) >= 1`` (unless ``allow_unsafe_gains``), or no gain
        can be designed (the update direction does not move the predicted error).
    """
    law = scenario.law
    n, p = H.n, H.outputs
    record: dict = {"gamma": None, "l": None, "coupling": law.coupling, "gamma_source": "no gamma",
                    "l_source": "no observer"}
    if law.kind == "qfilter":
        return {**record, **_design_qfilter(scenario, H, e0)}
    if law.kind == "model_inverse":
        return {**record, **_design_model_inverse(scenario, H, e0)}
    if law.kind != "p":
        return record
    source = "auto" if law.gamma == "auto" else "explicit"
    record["gamma_source"] = source
    g_d = first_block(H)
    try:
        if source == "explicit":
            gamma = np.array(law.gamma, dtype=float)
            gamma = gamma * np.eye(p) if gamma.ndim == 0 else gamma
            record["design"] = {"method": "given in the scenario"}
        elif law.coupling == "diagonal":
            e = e0.reshape(n, p)
            gains = [_predicted_scale(H.block(i, i) if hasattr(H, "block") else _channel(H, i, i), e[:, i], e[:, i])
                     for i in range(p)]
            gamma = np.diag(gains)
            record["design"] = {"method": "independent learners: each channel's own predicted-RMS P-type gain "
                                          "(Theorem 3) on its own H_ii and e_i", "gammas": gains}
        else:
            base = np.linalg.pinv(g_d)
            beta = _predicted_scale(H, e0, (e0.reshape(n, p) @ base.T).reshape(-1))
            gamma = beta * base
            record["design"] = {"method": "beta pinv(G_d), beta the predicted-RMS optimum of trial 1 (Theorem 3's "
                                          "rule for this direction)", "beta": beta, "first_block": g_d.tolist(),
                                "first_block_condition": float(np.linalg.cond(g_d))}
    except ValueError as exc:
        raise InputError(f"{scenario.path}: key 'law.gamma': {exc}") from None
    rho = spectral_radius(H, gamma)
    safe = rho < 1.0
    if source == "auto" and not safe and not law.allow_unsafe_gains:
        raise InputError(f"{scenario.path}: key 'law.gamma': the designed gain matrix gives rho(I - G_d Gamma) = "
                         f"{rho:.4g} >= 1, so learning diverges (Theorem 1 on the block trial map); give gamma a "
                         "matrix, or set allow_unsafe_gains = true in [law] to run it anyway")
    record["gamma"] = gamma.tolist()
    record["safety"] = {"rho": rho, "safe": safe, "run_unsafe": not safe}
    return record


def _channel(H: LiftedOperator, i: int, j: int) -> LiftedOperator:
    """The SISO channel pair j -> i of a dense block-lifted H."""
    from smcilc.cosim.ilc.lifted import DenseOperator

    dense = np.asarray(H.toarray()).reshape(H.n, H.outputs, H.n, H.inputs)
    return DenseOperator(dense[:, i, :, j])


def _design_qfilter(scenario: Scenario, H: LiftedOperator, e0: np.ndarray) -> dict:
    """The Q-filtered law's gain matrix, lead and Q (module docstring)."""
    law, n, p = scenario.law, H.n, H.outputs
    lead = int(law.lead or 0)
    given = law.learning_gain
    try:
        if given == "auto":
            block = _block(H, lead)
            base = np.linalg.pinv(block)
            shifted = np.zeros((n, p))
            shifted[: n - lead] = e0.reshape(n, p)[lead:]
            beta = _predicted_scale(H, e0, (shifted @ base.T).reshape(-1))
            gamma, how = beta * base, {"method": f"beta pinv(G_{lead}), beta the predicted-RMS optimum of trial 1",
                                       "beta": beta, "block": block.tolist()}
        else:
            gamma = np.array(given, dtype=float)
            gamma, how = (gamma * np.eye(p) if gamma.ndim == 0 else gamma), {"method": "given in the scenario"}
    except ValueError as exc:
        raise InputError(f"{scenario.path}: key 'law.learning_gain': {exc}") from None
    order = int(law.q_order or 2)
    out = {"gamma": gamma.tolist(), "gamma_source": "auto" if given == "auto" else "explicit", "lead": lead,
           "q_order": order, "design": how}
    if not isinstance(H, BlockToeplitzOperator):
        if law.q_cutoff == "auto":
            raise InputError(f"{scenario.path}: key 'law.q_cutoff': \"auto\" designs Q on the symbol of a "
                             f"time-invariant plant, and this H is {H.kind}; give a cutoff (0 < q_cutoff <= 1)")
        out["q_cutoff"] = float(law.q_cutoff)
        return out
    symbol = block_symbol(H)
    if law.q_cutoff != "auto":
        cutoff = float(law.q_cutoff)
        bound, at = filter_bound(symbol, gamma, lead, zero_phase_lowpass(order, cutoff, n))
    else:
        for cutoff in CUTOFFS:
            bound, at = filter_bound(symbol, gamma, lead, zero_phase_lowpass(order, cutoff, n))
            if bound <= MONOTONE_BOUND:
                break
        else:
            raise InputError(f"{scenario.path}: key 'law.q_cutoff': no cutoff down to {CUTOFFS[-1]:.3g} of Nyquist "
                             f"gives max_w sigma_max(Q (I - L G)) <= {MONOTONE_BOUND} (at {CUTOFFS[-1]:.3g}: "
                             f"{bound:.4g} at w = {at:.3g}); give another learning_gain or lead")
    out["q_cutoff"] = cutoff
    out["filter_bound"] = {"max_sigma": bound, "at_w": at, "points": SYMBOL_POINTS, "monotone_bound": MONOTONE_BOUND,
                           "symbol": "the first N identified Markov blocks"}
    return out


def _block(H: LiftedOperator, k: int) -> np.ndarray:
    """The Markov block G_k (the p x m block of H at sample k below the diagonal, column 0)."""
    if isinstance(H, BlockToeplitzOperator):
        return np.array(H.markov[k])
    dense, p, m = np.asarray(H.toarray()), H.outputs, H.inputs
    return dense[k * p:(k + 1) * p, :m].copy()


def _design_model_inverse(scenario: Scenario, H: LiftedOperator, e0: np.ndarray) -> dict:
    """The model-inverse law's absolute regularisation ``eps = regularisation ||H||_2^2`` (module docstring)."""
    from smcilc.cosim.ilc.filter_design import predict

    law = scenario.law
    scale = operator_norm(H) ** 2
    order, cutoff = int(law.q_order or 2), float(law.q_cutoff if law.q_cutoff is not None else 1.0)
    out = {"learning_rate": float(law.learning_rate or 1.0), "q_order": order, "q_cutoff": cutoff,
           "norm_squared": scale}
    if law.regularisation != "auto":
        out["regularisation_relative"] = float(law.regularisation)
        out["regularisation"] = float(law.regularisation) * scale
        return out
    tried = []
    for relative in REGULARISATIONS:
        candidate = ModelInverseMimoIlc(H, out["learning_rate"], relative * scale)
        pred = predict(candidate, H, e0, MODEL_INVERSE_TRIALS, MODEL_INVERSE_TARGET)
        tried.append({"relative": relative, "reached": pred.final_relative})
        if pred.trials is not None:
            out.update(regularisation_relative=relative, regularisation=relative * scale, rule=tried)
            return out
    raise InputError(f"{scenario.path}: key 'law.regularisation': no regularisation down to "
                     f"{REGULARISATIONS[-1]:g} x ||H||_2^2 brings the lifted model to {MODEL_INVERSE_TARGET:g} of "
                     f"the initial error within {MODEL_INVERSE_TRIALS} trials; give one")


def build_law(scenario: Scenario, H: LiftedOperator, gains: dict) -> IlcLaw:
    """Construct the law of a scenario with several channels from its resolved gains (:func:`design`)."""
    law = scenario.law
    if law.kind == "p":
        return GainMatrixIlc(gains["gamma"], H.n)
    if law.kind == "qfilter":
        q = zero_phase_lowpass(gains["q_order"], gains["q_cutoff"], H.n)
        return QFilterMimoIlc(H.n, gains["gamma"], gains["lead"], q, design=gains.get("design"))
    if law.kind == "model_inverse":
        q = zero_phase_lowpass(gains["q_order"], gains["q_cutoff"], H.n)
        return ModelInverseMimoIlc(H, gains["learning_rate"], gains["regularisation"], q)
    model = diagonal_model(H) if law.coupling == "diagonal" else H
    return NormOptimalMimoIlc(model, law.q_weight, law.r_weight, coupling=law.coupling)
