"""The ILC master: run a scenario trial by trial on its FMU and collect the results.

One campaign: open the plant FMU, identify ``H`` and the free response from
impulse trials, then for k = 0..K-1 run trial k with ``u_k`` and the
disturbance draw ``tau_k``, compute ``e_k = y_d - y_k``, design the gains from
trial 0 when they are ``auto`` (Theorem 3), and update ``u_{k+1} = u_k + du_k``
with the scenario's law.  With an observer, a probe trial with ``u = 0`` under
the same disturbance draw gives the true ``omega_k`` and hence
``theta_k = omega_k - omega_{k+1}``, so the observer's estimation error is
measured on the co-simulation itself.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from smcilc.cosim.checkpoint import CampaignState, Checkpoint
from smcilc.cosim.errors import InputError, PlantError
from smcilc.cosim.fmi.instance import FmuInstance
from smcilc.cosim.fmi.worker import WorkerPlant, open_plant
from smcilc.cosim.ilc.identify import AlignedPlant, Identification, NoResponseError, identify
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator, energy, rms
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.law_design import build_law, design, observer_z0
from smcilc.cosim.result_set import METRICS_FILE, SIGNALS_FILE, ResultSet
from smcilc.cosim.scenario import Scenario
from smcilc.cosim.signals import Disturbance, csv_column, expression_reference, gantry_reference, injection_reference

METRIC_COLUMNS = ("iteration", "rms", "max_abs_error", "phase", "delta_v", "observer_rms_error")
DIVERGED = 1e6  # a campaign stops when RMS(e_k) exceeds this multiple of RMS(e_0)


@dataclass
class CampaignResult:
    """Everything a campaign produced.

    Attributes
    ----------
    scenario : Scenario
    metrics : dict of ndarray
        One entry per column of ``metrics.csv`` (length K each).
    signals : dict of ndarray or None
        ``u, y, e, tau, theta_hat, theta, omega`` of shape (K, N) (``omega_k`` is the u = 0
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


def reference(scenario: Scenario, plant: FmuInstance, degree: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The reference y_d(d..N-1+d) and its sample times t = t0 + (d..N-1+d) h (``d = 1``: ``1..N``)."""
    n, ref = scenario.horizon, scenario.reference
    t = plant.start_time + plant.step_size * np.arange(degree, n + degree)
    if ref.kind == "paper_gantry":
        y_d = gantry_reference(n, start=degree)
    elif ref.kind == "paper_injection":
        y_d = injection_reference(n, start=degree)
    elif ref.kind == "expression":
        try:
            y_d = expression_reference(ref.expression, t)
        except InputError as exc:
            raise InputError(f"{scenario.path}: key 'reference.expression': {exc}") from None
    else:
        y_d = csv_column(ref.csv, ref.column)
        if y_d.size != n:
            raise InputError(f"{ref.csv}: column {ref.column!r} has {y_d.size} rows, expected {n} (the horizon)")
    if not np.all(np.isfinite(y_d)):
        raise InputError(f"{scenario.path}: reference is not finite at sample {int(np.argmin(np.isfinite(y_d))) + 1}")
    return np.asarray(y_d, dtype=float), t


def _versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in ("smcilc", "fmpy", "numpy", "scipy", "casadi"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _first_below(values: np.ndarray, threshold: float) -> int | None:
    hits = np.flatnonzero(values <= threshold)
    return int(hits[0]) if hits.size else None


class CampaignFailed(PlantError):
    """The plant failed during a campaign; :attr:`result` holds the trials that finished.

    ``result.manifest`` has ``"status": "failed"`` and ``"failed_at"`` (stage, trial, sample, cause,
    message); write it with :func:`write_results` so that nothing computed is lost.
    """

    def __init__(self, message: str, result: CampaignResult, **kwargs) -> None:
        super().__init__(message, **kwargs)
        self.result = result


# what one campaign holds in memory, besides the plant: per trial 7 signals of N float64 (kept signals)
# and 6 metrics; the identified H (dense: N^2, Toeplitz: N); norm-optimal ILC by Cholesky: three dense N^2
_SIGNALS = ("u", "y", "e", "tau", "theta_hat", "theta", "omega")


def memory_estimate(scenario: Scenario, keep_signals: bool) -> dict[str, float]:
    """Bytes a campaign will hold in memory, by part (an estimate, checked before the campaign starts)."""
    from smcilc.cosim.ilc.laws import CHOLESKY_MAX_N

    n, k = float(scenario.horizon), float(scenario.trials)
    parts = {"metrics (6 x trials x 8 B)": 6 * k * 8}
    if keep_signals:
        parts[f"signals ({len(_SIGNALS)} x trials x horizon x 8 B)"] = len(_SIGNALS) * k * n * 8
    dense = scenario.plant.lifted_model == "dense"
    parts["lifted model H (" + ("N^2" if dense else "Toeplitz, a few N") + " x 8 B)"] = (n * n if dense else 8 * n) * 8
    if scenario.law.kind in ("norm_optimal", "model_inverse") and n <= CHOLESKY_MAX_N:
        parts["norm-optimal factorisation (3 N^2 x 8 B)"] = 3 * n * n * 8
    return parts


def available_memory() -> float:
    """Memory available to this process in bytes (``MemAvailable`` on Linux, else physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def check_memory(scenario: Scenario, keep_signals: bool) -> None:
    """Refuse a campaign whose estimated memory (:func:`memory_estimate`) exceeds what is available.

    Raises
    ------
    InputError
        Naming the scenario, the estimate by part and the memory available.
    """
    from smcilc.cosim.ilc.lifted import format_bytes

    parts = memory_estimate(scenario, keep_signals)
    need, have = sum(parts.values()), available_memory()
    if need > have:
        detail = ", ".join(f"{what} {format_bytes(b)}" for what, b in parts.items() if b >= 0.01 * need)
        raise InputError(f"{scenario.path}: horizon {scenario.horizon} x trials {scenario.trials}: the campaign needs "
                         f"an estimated {format_bytes(need)} of memory ({detail}), more than the "
                         f"{format_bytes(have)} available; use --metrics-only, fewer trials or a shorter horizon")


def _observer_gains(scenario: Scenario) -> np.ndarray | None:
    if scenario.observer is None:
        return None
    return np.broadcast_to(np.asarray(scenario.observer.gains, dtype=float), (scenario.horizon,)).copy()


def _law_from_state(scenario: Scenario, H: LiftedOperator, state: CampaignState) -> IlcLaw:
    """The law of a checkpointed campaign: built from its gains, then its trial-to-trial state restored."""
    observer = None if scenario.observer is None else DisturbanceObserver(H, _observer_gains(scenario), state.z0)
    law = build_law(scenario, H, state.gains, observer)
    law.restore(state.law_state)
    return law


def _fresh_state(scenario: Scenario, keep_signals: bool) -> CampaignState:
    n, trials = scenario.horizon, scenario.trials
    metrics = {c: np.full(trials, np.nan) for c in METRIC_COLUMNS if c != "phase"}
    metrics["iteration"] = np.arange(trials)
    metrics["phase"] = [None] * trials
    shape = (trials, n) if keep_signals else (0, n)
    return CampaignState(k=0, u=np.zeros(n), v_prev=None, omega_next=None, gains={}, z0=None, law_state=None,
                         metrics=metrics, signals={name: np.full(shape, np.nan) for name in _SIGNALS})


def _failure_record(exc: PlantError, stage: str) -> dict:
    return {"stage": stage, "trial": exc.trial, "sample": exc.sample, "cause": exc.cause or "plant error",
            "message": str(exc)}


def identify_plant(scenario: Scenario, plant: FmuInstance | WorkerPlant) -> Identification:
    """Identify the scenario's plant (relative degree, H, checks) at its amplitude, seed and solver tolerance.

    Raises
    ------
    InputError
        Naming the output and the input when the output does not respond to the input.
    """
    cfg, info = scenario.plant, plant.info()
    try:
        return identify(plant, scenario.horizon, cfg.identification_amplitude, seed=scenario.seed,
                        structure=cfg.lifted_model, tolerance=info.tolerance, declared_feedthrough=info.feedthrough)
    except NoResponseError as exc:
        raise InputError(f"{scenario.path}: key 'plant.output': output {info.output!r} does not respond to input "
                         f"{info.input!r}: {exc}; choose an output that depends on this input (or a longer "
                         "horizon)") from None


def run_campaign(scenario: Scenario, plant: FmuInstance | WorkerPlant | None = None,
                 identification: Identification | None = None, progress: bool = False, keep_signals: bool = True,
                 in_process: bool = False, checkpoint: Checkpoint | None = None,
                 resume: bool = False) -> CampaignResult:
    """Run one scenario on its FMU.

    Parameters
    ----------
    scenario : Scenario
    plant : FmuInstance or WorkerPlant, optional
        An already opened plant (reused across campaigns): the campaign runs in this process on an
        :class:`~smcilc.cosim.fmi.instance.FmuInstance`, and inside the worker of a
        :class:`~smcilc.cosim.fmi.worker.WorkerPlant`.  Without one, a worker process is started for the
        campaign (with the scenario's trial timeout and memory limit; :mod:`smcilc.cosim.isolation`) unless
        ``in_process``.
    identification : Identification, optional
        A previous identification of the same plant and horizon.
    progress : bool
        Show a progress bar on stderr.
    keep_signals : bool
        Keep the per-trial signals (memory O(N K)); False keeps only the metrics.
    in_process : bool
        Open the FMU in this process (for debugging and the benchmark floor: no timeout, memory limit
        or protection against a crashing FMU).
    checkpoint : Checkpoint, optional
        Save the campaign's state there every few seconds, and when the plant fails or Ctrl-C stops it.
    resume : bool
        Continue from ``checkpoint`` (refused for another scenario or FMU).

    Raises
    ------
    CampaignFailed
        The plant failed; the exception carries the finished trials (``status: failed``).
    InputError
        Bad input, among them a campaign too large for the memory available (:func:`check_memory`).
    """
    check_memory(scenario, keep_signals)
    state = None
    if resume:
        state, identification = checkpoint.load(scenario, keep_signals, scenario.trials, scenario.horizon)
    if (plant is None and not in_process) or isinstance(plant, WorkerPlant):
        from smcilc.cosim.isolation import run_isolated

        return run_isolated(scenario, identification, state, progress, keep_signals, checkpoint, plant)
    with contextlib.ExitStack() as stack:
        start = time.perf_counter()
        try:
            if plant is None:
                plant = stack.enter_context(open_plant(scenario))
        except PlantError as exc:
            raise _failed_early(scenario, exc, "opening the plant", keep_signals, start) from None
        return campaign_on(plant, scenario, identification, state or _fresh_state(scenario, keep_signals),
                           state is not None, progress, keep_signals, checkpoint, start)


def _failed_early(scenario: Scenario, exc: PlantError, stage: str, keep_signals: bool, start: float,
                  info=None, identification: Identification | None = None) -> CampaignFailed:
    """The failure of a campaign before its first trial (no trials finished)."""
    result = _result(scenario, info, identification, _fresh_state(scenario, keep_signals), None, None, keep_signals,
                     time.perf_counter() - start, None, _failure_record(exc, stage))
    return CampaignFailed(str(exc), result, trial=exc.trial, sample=exc.sample, cause=exc.cause)


def campaign_on(plant, scenario: Scenario, identification: Identification | None, state: CampaignState,
                resumed: bool, progress: bool, keep_signals: bool, checkpoint, start: float) -> CampaignResult:
    """Identify the open ``plant`` (unless ``identification`` is given), then run the trials of ``state``.

    The one campaign loop, whether it runs in this process or in the worker process that hosts the
    FMU (:mod:`smcilc.cosim.isolation`); ``checkpoint`` is a :class:`~smcilc.cosim.checkpoint.Checkpoint` or what the
    worker uses to send its state to the master.
    """
    info = plant.info()
    if checkpoint is not None and resumed:
        checkpoint.check_fmu(info.sha256)
    try:
        if identification is None:
            identification = identify_plant(scenario, plant)
    except PlantError as exc:
        raise _failed_early(scenario, exc, "identification", keep_signals, start, info) from None
    if checkpoint is not None and not resumed:
        checkpoint.start(scenario, keep_signals, info, identification)
    return _run_trials(scenario, plant, info, identification, state, progress, keep_signals, checkpoint, start)


def _run_trials(scenario: Scenario, plant, info, identification: Identification, state: CampaignState,
                progress: bool, keep_signals: bool, checkpoint: Checkpoint | None, start: float) -> CampaignResult:
    """Trials ``state.k .. K-1`` of a campaign whose plant is open and identified."""
    n, trials = scenario.horizon, scenario.trials
    H = identification.H
    y_d, t = reference(scenario, plant, identification.relative_degree)
    fmu, plant = plant, AlignedPlant(plant, identification.relative_degree)  # u(t) -> y(t + d)
    dist = scenario.disturbance
    disturbance = Disturbance(dist.kind, plant.run_length(n), seed=dist.seed, csv_path=dist.csv,
                              csv_column=dist.column)
    has_observer = scenario.observer is not None
    obs_gains = _observer_gains(scenario)
    metrics, sig, phases = state.metrics, state.signals, state.metrics["phase"]
    u, v_prev, omega_next, gains, z0 = state.u, state.v_prev, state.omega_next, state.gains, state.z0
    law = None if state.law_state is None else _law_from_state(scenario, H, state)
    diverged_at = None
    trials_run = trials
    previous_wall = state.wall_s

    def wall() -> float:
        return previous_wall + time.perf_counter() - start

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=trials, initial=state.k, desc=scenario.name, unit="trial", file=sys.stderr, leave=False)
    # The state between trials k-1 and k: u and omega_next are rebound, never changed in place, and every
    # plant trial of trial k runs before the law's update, so when the plant fails (or Ctrl-C stops a
    # plant trial) the law still holds the state of that boundary.
    boundary = state
    in_plant = False

    def save() -> None:
        boundary.law_state = None if law is None else law.state()
        boundary.gains, boundary.z0 = gains, z0
        checkpoint.save(boundary, wall())

    loop_start = time.perf_counter()
    try:
        tau_next = disturbance.trial(state.k)
        for k in range(state.k, trials):
            boundary = CampaignState(k=k, u=u, v_prev=v_prev, omega_next=omega_next, gains=gains, z0=z0,
                                     law_state=None, metrics=metrics, signals=sig)
            if checkpoint is not None and (checkpoint.due(k) or k == 0):
                save()
            tau = tau_next
            tau_next = disturbance.trial(k + 1) if has_observer or k + 1 < trials else None
            in_plant = True
            y = plant.trial(u, tau, k)
            if has_observer:
                omega_k = omega_next if omega_next is not None else plant.trial(np.zeros(n), tau, k)
                omega_next = plant.trial(np.zeros(n), tau_next, k + 1)
            in_plant = False
            e = y_d - y
            if law is None:
                observer = None
                theta_hat0 = None
                if has_observer:
                    z0 = observer_z0(scenario, obs_gains, e)
                    theta_hat0 = obs_gains * e - z0
                    observer = DisturbanceObserver(H, obs_gains, z0)
                gains = design(scenario, H, e, theta_hat0)
                law = build_law(scenario, H, gains, observer)
            update = law.update(e)
            v = energy(e)
            if v_prev is not None:
                metrics["delta_v"][k - 1] = v - v_prev  # dV(k-1) = ||e_k||^2 - ||e_{k-1}||^2
            v_prev = v
            metrics["rms"][k] = rms(e)
            metrics["max_abs_error"][k] = float(np.max(np.abs(e)))
            phases[k] = update.phase
            if has_observer:
                theta = omega_k - omega_next
                metrics["observer_rms_error"][k] = rms(theta - update.theta_hat)
            if keep_signals:
                sig["u"][k], sig["y"][k], sig["e"][k], sig["tau"][k] = u, y, e, tau[:n]  # d >= 2: d - 1 more run
                if has_observer:
                    sig["theta_hat"][k], sig["theta"][k], sig["omega"][k] = update.theta_hat, theta, omega_k
            u = u + update.du
            if not np.all(np.isfinite(u)) or metrics["rms"][k] > DIVERGED * metrics["rms"][0]:
                diverged_at = k  # a diverging law is a result, not a crash: stop and report it
                trials_run = k + 1
                break
            if bar is not None:
                bar.update()
                bar.set_postfix(rms=f"{metrics['rms'][k]:.3g}", refresh=False)
    except PlantError as exc:
        if checkpoint is not None:
            save()
        failed = _failure_record(exc, "campaign")
        boundary.gains = gains
        result = _result(scenario, info, identification, boundary, None if law is None else law.parameters(),
                         (y_d, t), keep_signals, wall(), None,
                         failed, trials_done=boundary.k)
        raise CampaignFailed(str(exc), result, trial=exc.trial, sample=exc.sample, cause=exc.cause) from None
    except KeyboardInterrupt:
        if checkpoint is not None and in_plant:  # else the last checkpoint stands (the law may be mid-update)
            save()
        raise
    finally:
        if bar is not None:
            bar.close()
    state = CampaignState(k=trials_run, u=u, v_prev=v_prev, omega_next=omega_next, gains=gains, z0=z0,
                          law_state=None, metrics=metrics, signals=sig)
    loop_s = time.perf_counter() - loop_start
    result = _result(scenario, fmu.info(), identification, state, law.parameters(), (y_d, t), keep_signals, wall(),
                     diverged_at, None, trials_done=trials_run)
    result.manifest["trials_wall_s"] = loop_s  # the trial loop of this run alone (no start, identification)
    return result


def _result(scenario: Scenario, info, identification: Identification | None, state: CampaignState,
            law_parameters: dict | None, reference_t, keep_signals: bool, wall: float, diverged_at: int | None,
            failed_at: dict | None, trials_done: int = 0) -> CampaignResult:
    """The result of trials ``0..trials_done-1``: complete, or what finished before the plant failed."""
    k = trials_done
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
    has_observer = scenario.observer is not None
    manifest = {
        "status": "completed" if failed_at is None else "failed", "failed_at": failed_at,
        "scenario": scenario.to_dict(),
        "law": law_parameters or {"law": scenario.law.kind},
        "gains": state.gains or {"gamma": None, "l": None},
        "plant": asdict(info) if info is not None else None,
        "identification": identification.summary() if identification is not None else None,
        "probe_trials": "u = 0 probe per trial under the same disturbance draw (true theta_k)"
        if has_observer else None,
        "seed": scenario.seed, "versions": _versions(), "wall_time_s": wall,
        "fmu_trials": k * (2 if has_observer else 1) + (1 if has_observer and k else 0), "summary": summary,
    }
    signals = None
    if keep_signals and reference_t is not None:
        signals = {**{c: v[:k] for c, v in state.signals.items()}, "y_d": reference_t[0], "t": reference_t[1]}
    return CampaignResult(scenario=scenario, metrics=metrics, signals=signals, manifest=manifest,
                          identification=identification)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def _clean(obj):
    """Replace non-finite floats by None so the manifest is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def metrics_csv(metrics: dict[str, np.ndarray]) -> str:
    """Text of ``metrics.csv`` (``nan`` where a value does not exist)."""
    lines = [",".join(METRIC_COLUMNS)]
    for k in range(len(metrics["iteration"])):
        row = [str(int(metrics["iteration"][k]))]
        row += [repr(float(metrics[c][k])) for c in ("rms", "max_abs_error")]
        row.append(str(metrics["phase"][k]))
        row += [repr(float(metrics[c][k])) for c in ("delta_v", "observer_rms_error")]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def result_files(result: CampaignResult) -> tuple[dict, dict]:
    """The files of a campaign's result set (``metrics.csv``, ``signals.npz`` when kept) and its manifest."""
    files: dict = {METRICS_FILE: metrics_csv(result.metrics).encode()}
    if result.signals is not None:
        files[SIGNALS_FILE] = result.signals
    manifest = _clean(json.loads(json.dumps(result.manifest, default=_json_default)))
    return files, manifest


def write_results(result: CampaignResult, out: str | Path | ResultSet) -> Path:
    """Write a campaign's result set: metrics.csv, signals.npz (when kept), then manifest.json listing both.

    ``out`` is a folder (locked while it is written, and cleared of a previous run's files first), or the
    :class:`~smcilc.cosim.result_set.ResultSet` the campaign already holds.  Each file is written to a temporary
    name and renamed, and the manifest comes last, so a crash never leaves a set that looks complete.
    """
    if isinstance(out, ResultSet):
        return out.write(*result_files(result))
    with ResultSet(out) as result_set:
        return result_set.write(*result_files(result))
