"""One campaign's context, passed from stage to stage, and the result it builds.

A campaign goes from :func:`smcilc.cosim.campaign.run_campaign` to the worker process that hosts its FMU
(:mod:`smcilc.cosim.isolation`) or straight to the trial loop (:mod:`smcilc.cosim.trial_loop`).  Each stage
takes one :class:`CampaignContext` -- the scenario, the options, the state it starts from, the clock, and
what is learnt on the way (the plant's info, the identification, the reference) -- and each ending, a
completed campaign or a failure at any stage, becomes a :class:`CampaignResult` through
:meth:`CampaignContext.result` or :meth:`CampaignContext.failure`, so that every manifest has the same form.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from smcilc.cosim.checkpoint import CampaignState
from smcilc.cosim.errors import PlantError
from smcilc.cosim.fmi.instance import FmuInfo
from smcilc.cosim.ilc.identify import Identification
from smcilc.cosim.result_layout import METRIC_COLUMNS, SIGNALS, ResultLayout, output_rms_column
from smcilc.cosim.scenario import Scenario

__all__ = ["METRIC_COLUMNS", "OPENING", "SIGNALS", "CampaignContext", "CampaignFailed", "CampaignResult",
           "CheckpointSink", "fresh_state"]

OPENING = "opening the plant"  # the stage of a failure before the plant is open


@dataclass
class CampaignResult:
    """Everything a campaign produced.

    Attributes
    ----------
    scenario : Scenario
    metrics : dict of ndarray
        One entry per column of ``metrics.csv`` (length K each).
    signals : dict of ndarray or None
        ``u, y, e, tau, theta_hat, theta, omega`` of shape (K, N), with several channels (K, N, m) and (K, N, p)
        (:class:`~smcilc.cosim.result_layout.ResultLayout`) (``omega_k`` is the u = 0
        probe output, measured with an observer; ``nan`` where not measured; ``tau`` holds the N
        input samples, a plant of relative degree ``d >= 2`` also ran ``d - 1`` more of the same draw),
        ``y_d`` and ``t`` (the output instants) of shape (N,); None when the campaign kept only the metrics.
    manifest : dict
        Resolved scenario, gains, plant, identification, versions, timings.
    identification : Identification or None
        The lifted model identified from the FMU (its operator H is kept in memory, not written to disk).
    """

    scenario: Scenario
    metrics: dict[str, np.ndarray]
    signals: dict[str, np.ndarray] | None
    manifest: dict = field(default_factory=dict)
    identification: Identification | None = None

    @property
    def summary(self) -> dict:
        return self.manifest["summary"]


class CampaignFailed(PlantError):
    """The plant failed during a campaign; :attr:`result` holds the trials that finished.

    ``result.manifest`` has ``"status": "failed"`` and ``"failed_at"`` (stage, trial, sample, cause,
    message); write it with :func:`smcilc.cosim.campaign.write_results` so that nothing computed is lost.
    """

    def __init__(self, message: str, result: CampaignResult, **kwargs) -> None:
        super().__init__(message, **kwargs)
        self.result = result


class CheckpointSink(Protocol):
    """What the trial loop saves its state to: a :class:`~smcilc.cosim.checkpoint.Checkpoint`, or, in the
    worker process, the channel that sends the state to the master (:mod:`smcilc.cosim.isolation`)."""

    def check_fmu(self, sha256: str) -> None: ...

    def start(self, scenario: Scenario, keep_signals: bool, info, identification: Identification) -> None: ...

    def due(self, k: int) -> bool: ...

    def save(self, state: CampaignState, wall_s: float) -> None: ...


def fresh_state(scenario: Scenario, keep_signals: bool) -> CampaignState:
    """The state before trial 0: ``u_0 = 0``, every metric and signal row NaN (no signal rows without kept signals)."""
    trials, layout = scenario.trials, ResultLayout.of(scenario)
    metrics = {c: np.full(trials, np.nan) for c in layout.metric_columns if c != "phase"}
    metrics["iteration"] = np.arange(trials)
    metrics["phase"] = [None] * trials
    rows = trials if keep_signals else 0
    return CampaignState(k=0, u=np.zeros(layout.signal_shape("u")), v_prev=None, omega_next=None, gains={}, z0=None,
                         law_state=None, metrics=metrics,
                         signals={name: np.full((rows, *layout.signal_shape(name)), np.nan) for name in SIGNALS})


@dataclass
class CampaignContext:
    """What the stages of one campaign pass on (not settings: the stages fill in what they learn).

    Attributes
    ----------
    scenario : Scenario
    state : CampaignState
        The state the campaign starts from: :func:`fresh_state`, or a checkpoint's (``resumed``).
    keep_signals : bool
        Keep the per-trial signals (memory O(N K)); False keeps only the metrics.
    progress : bool
        Show a progress bar on stderr.
    checkpoint : CheckpointSink or None
        Where the trial loop saves its state every few seconds, and when the plant fails or Ctrl-C stops it.
    resumed : bool
        ``state`` comes from a checkpoint (its FMU is checked, and its checkpoint is not started afresh).
    versions : dict
        The versions of the code and its libraries, recorded in the manifest.
    started : float
        The :func:`time.perf_counter` reading at which the campaign's wall time was zero: when the context
        was made, less ``state.wall_s`` (a resumed campaign's wall time includes its earlier runs).
    info : FmuInfo or None
        The open plant's description (:meth:`smcilc.cosim.fmi.instance.FmuInstance.info`), once it is open.
    identification : Identification or None
        Given (a shared plant, a checkpoint), or identified from the plant before trial 0.
    reference : tuple of ndarray or None
        ``(y_d, t)`` of the trials, once the trial loop has computed them.
    """

    scenario: Scenario
    state: CampaignState
    keep_signals: bool = True
    progress: bool = False
    checkpoint: CheckpointSink | None = None
    resumed: bool = False
    versions: dict = field(default_factory=dict)
    started: float = field(init=False)
    info: FmuInfo | None = None
    identification: Identification | None = None
    reference: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        self.started = time.perf_counter() - self.state.wall_s

    def wall(self) -> float:
        """Wall time of the campaign so far (earlier runs of a resumed campaign included)."""
        return time.perf_counter() - self.started

    def result(self, state: CampaignState, law_parameters: dict | None,
               diverged_at: int | None = None) -> CampaignResult:
        """The result of the completed trials ``0 .. state.k - 1`` (``diverged_at``: the trial that diverged).

        Its arrays are views of ``state``'s; its signals are None without kept signals.
        """
        return self._result(state, law_parameters, diverged_at, None, self.identification)

    def failure(self, exc: PlantError, stage: str, state: CampaignState | None = None,
                law_parameters: dict | None = None) -> CampaignFailed:
        """The campaign failed at ``stage`` (:data:`OPENING`, ``"identification"``, ``"campaign"``).

        ``state``: the state between the last finished trial and the one that failed (default: no trial
        finished, :func:`fresh_state`).  A plant that did not open has no identification in the result, not
        even one given.  The result's signals are None before the trial loop computed the reference.
        """
        if state is None:
            state = fresh_state(self.scenario, self.keep_signals)
        failed_at = {"stage": stage, "trial": exc.trial, "sample": exc.sample, "cause": exc.cause or "plant error",
                     "message": str(exc)}
        identification = None if stage == OPENING else self.identification
        result = self._result(state, law_parameters, None, failed_at, identification)
        return CampaignFailed(str(exc), result, trial=exc.trial, sample=exc.sample, cause=exc.cause)

    def _result(self, state: CampaignState, law_parameters: dict | None, diverged_at: int | None,
                failed_at: dict | None, identification: Identification | None) -> CampaignResult:
        k = state.k
        metrics = {c: v[:k] for c, v in state.metrics.items() if c != "phase"}
        metrics["phase"] = np.asarray(state.metrics["phase"][:k], dtype=str)
        rms_k = metrics["rms"]
        rms0 = float(rms_k[0]) if k else None
        summary = {
            "initial_rms": rms0, "final_rms": float(rms_k[-1]) if k else None,
            "min_rms": float(np.min(rms_k)) if k else None,
            "trials_to_10pct": _first_below(rms_k, 0.1 * rms0) if k else None,
            "trials_to_1pct": _first_below(rms_k, 0.01 * rms0) if k else None,
            "trials_run": k, "diverged_at": diverged_at,
        }
        scenario = self.scenario
        if scenario.plant.mimo:
            summary["per_output"] = [_output_summary(name, metrics[output_rms_column(i)])
                                     for i, name in enumerate(scenario.plant.outputs)]
        has_observer = scenario.observer is not None
        manifest = {
            "status": "completed" if failed_at is None else "failed", "failed_at": failed_at,
            "scenario": scenario.to_dict(),
            "law": law_parameters or {"law": scenario.law.kind},
            "gains": state.gains or {"gamma": None, "l": None},
            "plant": asdict(self.info) if self.info is not None else None,
            "identification": identification.summary() if identification is not None else None,
            "probe_trials": "u = 0 probe per trial under the same disturbance draw (true theta_k)"
            if has_observer else None,
            "seed": scenario.seed, "versions": self.versions, "wall_time_s": self.wall(),
            "fmu_trials": k * (2 if has_observer else 1) + (1 if has_observer and k else 0), "summary": summary,
        }
        signals = None
        if self.keep_signals and self.reference is not None:
            y_d, t = self.reference
            signals = {**{c: v[:k] for c, v in state.signals.items()}, "y_d": y_d, "t": t}
        return CampaignResult(scenario=scenario, metrics=metrics, signals=signals, manifest=manifest,
                              identification=identification)


def _output_summary(name: str, rms_k: np.ndarray) -> dict:
    """One output's RMS trend: initial, final, trials to 10 % and 1 % of its own initial RMS."""
    if not rms_k.size:
        return {"output": name, "initial_rms": None, "final_rms": None, "trials_to_10pct": None,
                "trials_to_1pct": None}
    rms0 = float(rms_k[0])
    return {"output": name, "initial_rms": rms0, "final_rms": float(rms_k[-1]),
            "trials_to_10pct": _first_below(rms_k, 0.1 * rms0), "trials_to_1pct": _first_below(rms_k, 0.01 * rms0)}


def _first_below(values: np.ndarray, threshold: float) -> int | None:
    hits = np.flatnonzero(values <= threshold)
    return int(hits[0]) if hits.size else None
