"""What a gain verification needs from a co-simulated campaign, as plain arrays.

``cosim`` does not import CasADi; the CLI hands these inputs to
:func:`optim.verify` and :func:`reports.verification_report.render_report`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.scenario import ScenarioError
from fmus.build import sha256_file

VERIFIABLE_LAWS = ("smc", "p", "armstrong")


@dataclass(frozen=True)
class VerificationInputs:
    """The arrays and settings of one campaign's trial 0 that the certificate is computed from."""

    H: np.ndarray
    e0: np.ndarray
    K: np.ndarray
    z0: np.ndarray
    alpha: float
    rho: float | None
    gamma: float
    l: float | None  # noqa: E741 -- the paper's name
    theta: np.ndarray | None
    theta_hat: np.ndarray | None
    mode: str
    require_optimal: bool
    inputs: dict


def check_verifiable(scenario, path: Path) -> None:
    """Refuse laws the paper's theorems do not apply to (no learning gain gamma)."""
    if scenario.law.kind not in VERIFIABLE_LAWS:
        raise ScenarioError(f"{path}: key 'law.kind': verify applies the paper's theorems to the gamma-laws "
                            f"(smc, p, armstrong); {scenario.law.kind!r} has no learning gain gamma")


def verification_inputs(result, path: Path) -> VerificationInputs:
    """Collect the certificate's inputs from a campaign result run with signals kept."""
    scenario, law = result.scenario, result.scenario.law
    H = result.identification.H
    e0 = result.signals["e"][0]
    n = scenario.horizon
    if scenario.observer is not None:
        K = np.broadcast_to(np.asarray(scenario.observer.gains, dtype=float), (n,))
        z0 = K * e0 - result.signals["theta_hat"][0]
        trials = result.metrics["rms"].size
        theta, theta_hat = result.signals["theta"][:trials], result.signals["theta_hat"][:trials]
    else:  # no observer: theta_hat_0 = 0, the nominal one-gain problem (K is then irrelevant)
        K, z0, theta, theta_hat = np.ones(n), e0.copy(), None, None
    gains = result.manifest["gains"]
    hashes = {"fmu_sha256": result.manifest["plant"]["sha256"], "scenario_sha256": sha256_file(path)}
    return VerificationInputs(
        H=H, e0=e0, K=K, z0=z0, alpha=law.alpha, rho=law.rho, gamma=gains["gamma"], l=gains["l"],
        theta=theta, theta_hat=theta_hat,
        mode="boundary_layer" if law.switching == "boundary_layer" else "reaching",
        require_optimal=law.kind != "armstrong",
        inputs={"scenario": scenario.name, "hashes": hashes},
    )
