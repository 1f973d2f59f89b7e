"""What a gain verification needs from a co-simulated campaign, as plain arrays.

``cosim`` does not import CasADi or ``optim``: :func:`verification_data` returns the keyword
arguments of :class:`optim.VerificationData`, which the CLI hands to :func:`smcilc.optim.verify`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smcilc.cosim.campaign import CampaignResult
from smcilc.cosim.fmi.worker import WorkerPlant
from smcilc.cosim.ilc.identify import AlignedPlant
from smcilc.cosim.io import sha256_file
from smcilc.cosim.result_set import VERIFY_FILES
from smcilc.cosim.scenario import Scenario, ScenarioError
from smcilc.cosim.signals import Disturbance

MAX_VERIFIABLE_GAIN = 1e100  # float64 ends near 1e308: gamma^2 |H|^2 |e|^2 must stay finite
GAMMA_LAWS = ("smc", "p", "armstrong")
DENSE_CERTIFICATE_MAX_N = 500
"""Up to this N a Toeplitz H is certified as a dense matrix (exact norms and matrix powers); above it
from its Markov parameters (``smcilc.optim.structured``: O(N) data, bounds where the dense checks are exact)."""
LINEAR_PHASES = ("sliding", "linear")
CERTIFICATE_FILE, ARRAYS_FILE, REPORT_FILE = VERIFY_FILES


def check_verifiable(scenario: Scenario, path: Path) -> None:
    """Refuse what no certificate can be computed for (every law that runs can be verified, on a plant with one
    input and one output: the certificate of a block trial map is not built yet)."""
    if scenario.plant.mimo:
        raise ScenarioError(f"{path}: key 'plant.input': verify certifies single-input single-output campaigns; "
                            f"this plant has {len(scenario.plant.inputs)} input(s) and {len(scenario.plant.outputs)} "
                            "output(s) (the certificate of the block trial map is not built yet): run it with "
                            "smcilc run")
    if scenario.trials < 2:
        raise ScenarioError(f"{path}: key 'trials': verify needs at least 2 trials (the co-simulated e1 is "
                            f"compared with the prediction), found {scenario.trials}")
    gains = (("law.gamma", scenario.law.gamma), ("observer.l", scenario.observer.l if scenario.observer else None))
    for key, value in gains:
        if isinstance(value, float) and abs(value) > MAX_VERIFIABLE_GAIN:
            raise ScenarioError(f"{path}: key '{key}': {value:g} is beyond +-{MAX_VERIFIABLE_GAIN:g}, where the "
                                "certificate's float64 arithmetic (squares of gain x H x error) overflows")


def design_law(kind: str, gains: dict) -> str | None:
    """The law whose predicted error the campaign's gains minimise (``None``: explicit gains).

    Mirrors :func:`smcilc.cosim.campaign.design`: ``gamma = "auto"`` designs each law for its own direction,
    ``gamma = "proposed"`` takes the proposed (smc) law's gamma* (the paper's P-ILC convention: "the same
    selection of gain parameter").
    """
    source = gains.get("gamma_source")
    if source == "proposed":
        return "smc"
    return kind if source == "auto" else None


def linear_from(phases: np.ndarray) -> int | None:
    """First trial from which every later trial used the linear law ``gamma e`` (None if never)."""
    linear = np.isin(np.asarray(phases, dtype=str), LINEAR_PHASES)
    if not linear[-1]:
        return None
    nonlinear = np.flatnonzero(~linear)
    return int(nonlinear[-1]) + 1 if nonlinear.size else 0


def _theta(result: CampaignResult) -> tuple[np.ndarray, str]:
    """True theta_k per trial: recorded with an observer, zero without disturbance, else probed for k = 0."""
    scenario, sig = result.scenario, result.signals
    trials, n = sig["e"].shape
    if scenario.observer is not None:
        return sig["theta"][:trials], "measured by u = 0 probe trials on every trial (observer campaign)"
    if scenario.disturbance.kind == "none":
        return np.zeros((trials, n)), "no disturbance: omega_k is the same free response on every trial"
    theta = np.full((trials, n), np.nan)
    dist = scenario.disturbance
    with WorkerPlant(scenario) as fmu:
        plant, zeros = AlignedPlant(fmu, result.identification.relative_degree), np.zeros(n)  # as the campaign ran
        draws = Disturbance(dist.kind, plant.run_length(n), seed=dist.seed, csv_path=dist.csv, csv_column=dist.column)
        theta[0] = plant.trial(zeros, draws.trial(0), 0) - plant.trial(zeros, draws.trial(1), 1)  # the campaign's tau
    return theta, "measured for trial 0 by two u = 0 probe trials (verify), unknown for later trials"


def stepping_mismatch(check: dict) -> dict:
    """``{"stepping_mismatch": difference / allowance}`` while the stepping self-check differs, else ``{}``."""
    if check.get("status") != "differs":
        return {}
    return {"stepping_mismatch": check["max_abs_difference"] / max(check["allowance"], float(np.finfo(float).tiny))}


def verification_data(result: CampaignResult, path: Path) -> tuple[dict, str]:
    """Keyword arguments of ``optim.VerificationData`` for a campaign run with signals kept.

    Returns
    -------
    tuple
        ``(kwargs, how theta was obtained)``.
    """
    scenario, law, sig = result.scenario, result.scenario.law, result.signals
    gains = result.manifest["gains"]
    ident = result.identification
    theta, theta_note = _theta(result)
    observer = result.manifest["law"]["observer"]
    structured = ident.structure == "toeplitz" and ident.H.n > DENSE_CERTIFICATE_MAX_N
    law_record = result.manifest["law"]
    kind = law_record["law"]  # law.kind = "auto": the law it chose
    gamma_law = kind in GAMMA_LAWS
    kwargs = dict(
        H=ident.H.markov if structured else ident.H.toarray(),
        e0=sig["e"][0], law=kind, gamma=gains["gamma"] if gamma_law else None,
        alpha=law.alpha if gamma_law else None, rho=law.rho if gamma_law else None,
        mode="boundary_layer" if law.switching == "boundary_layer" else "reaching",
        design_law=design_law(kind, gains) if gamma_law else None, e=sig["e"], u=sig["u"], theta=theta,
        diverged_at=result.summary["diverged_at"], linear_from=linear_from(result.metrics["phase"]),
        identification={"superposition_rel_error": ident.superposition_error,
                        "prediction_rel_error": ident.prediction_error,
                        "superposition_threshold": ident.superposition_threshold,
                        "prediction_threshold": ident.prediction_threshold,
                        "repeatability_max_abs": ident.repeatability, "amplitude": ident.amplitude,
                        **({"shifted_impulse_rel_error": max(ident.toeplitz_error, ident.causality_error)}
                           if ident.structure == "toeplitz" else {}), **stepping_mismatch(ident.stepping_check)},
        scenario=scenario.name,
        hashes={"fmu_sha256": result.manifest["plant"]["sha256"], "scenario_sha256": sha256_file(path)},
        trial_map=law_record["trial_map"], tolerance=scenario.verify.tolerance,
        growth_bound=scenario.verify.growth_bound,
    )
    if observer is not None:
        kwargs.update(K=np.asarray(observer["gains"], dtype=float), z0=np.asarray(observer["z0"], dtype=float),
                      l=gains["l"], theta_hat=sig["theta_hat"])
    return kwargs, theta_note


def verification_files(certificate, data, html: str) -> tuple[dict, dict]:
    """The files of a verification's result set and its manifest, for
    :meth:`~smcilc.cosim.result_set.ResultSet.write` (a ``verify`` set).

    ``certificate.json`` (``certificate.to_json()``), ``arrays.npz`` (``data.arrays()``, what ``verify --recheck``
    recomputes it from) and ``report.html``.

    Raises
    ------
    ValueError
        If ``data`` is not what the certificate was computed from.
    """
    if data.digest() != certificate.inputs["inputs_sha256"]:
        raise ValueError("the data differ from the certificate's inputs")
    files = {CERTIFICATE_FILE: (certificate.to_json() + "\n").encode(), ARRAYS_FILE: data.arrays(),
             REPORT_FILE: html.encode()}
    return files, {"status": "completed", "passed": bool(certificate.passed)}
