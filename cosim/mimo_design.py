"""Law design for a campaign on a plant with several channels: resolve its gains from trial 0 and build its law.

- P-type (``law.kind = "p"``): ``gamma = "auto"`` scales the pseudo-inverse of the first Markov block,
  ``Gamma = beta pinv(G_d)``, with ``beta`` the predicted-RMS optimum of trial 1 for that direction (Theorem 3's
  rule for a SISO P-type gain: ``beta = <e_0, w> / <w, w>``, ``w = H (I kron pinv(G_d)) e_0``); a number is
  ``gamma I``, a matrix is used as given.  With ``coupling = "diagonal"`` each channel i designs its own SISO gain
  ``gamma_i`` by the same rule on its own ``H_ii`` and ``e_i`` (independent learners).  A designed gain must give
  ``rho(I - G_d Gamma) < 1`` (the spectral radius of the block trial map's diagonal blocks: Theorem 1 for several
  channels), else the campaign is refused unless ``allow_unsafe_gains``.
- norm-optimal: the weights as given; ``coupling = "diagonal"`` designs on the block-diagonal model.

The records (:func:`design`) go to the manifest's ``gains``; :func:`build_law` rebuilds the law from them (resume).
"""

from __future__ import annotations

import numpy as np

from smcilc.cosim.errors import InputError
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator
from smcilc.cosim.ilc.mimo_laws import GainMatrixIlc, NormOptimalMimoIlc, diagonal_model
from smcilc.cosim.scenario import Scenario

__all__ = ["build_law", "design", "first_block"]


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


def build_law(scenario: Scenario, H: LiftedOperator, gains: dict) -> IlcLaw:
    """Construct the law of a scenario with several channels from its resolved gains (:func:`design`)."""
    law = scenario.law
    if law.kind == "p":
        return GainMatrixIlc(gains["gamma"], H.n)
    model = diagonal_model(H) if law.coupling == "diagonal" else H
    return NormOptimalMimoIlc(model, law.q_weight, law.r_weight, coupling=law.coupling)
