"""The trial loop of one campaign on an open plant, in this process or in the worker that hosts the FMU.

One campaign: identify ``H`` and the free response of the open plant from impulse trials (unless the
context holds an identification), then for k = 0..K-1 run trial k with ``u_k`` and the disturbance draw
``tau_k``, compute ``e_k = y_d - y_k``, design the gains from trial 0 when they are ``auto`` (Theorem 3,
:mod:`smcilc.cosim.law_design`), and update ``u_{k+1} = u_k + du_k`` with the scenario's law.  With an
observer, a probe trial with ``u = 0`` under the same disturbance draw gives the true ``omega_k`` and hence
``theta_k = omega_k - omega_{k+1}``, so the observer's estimation error is measured on the co-simulation
itself.  :func:`smcilc.cosim.campaign.run_campaign` is the entry point; this is the loop it (or the worker
process, :mod:`smcilc.cosim.isolation`) runs.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from smcilc.cosim import mimo_design
from smcilc.cosim.campaign_context import CampaignContext, CampaignResult
from smcilc.cosim.checkpoint import CampaignState
from smcilc.cosim.errors import InputError, PlantError
from smcilc.cosim.fmi.instance import FmuInstance
from smcilc.cosim.fmi.worker import WorkerPlant
from smcilc.cosim.ilc.amplitude import InputRange
from smcilc.cosim.ilc.channel_identify import identify_channels
from smcilc.cosim.ilc.identify import AlignedPlant, Identification, NoResponseError, identify
from smcilc.cosim.ilc.laws import IlcLaw
from smcilc.cosim.ilc.lifted import LiftedOperator, energy, rms
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.law_design import build_law, design, observer_z0
from smcilc.cosim.result_layout import output_rms_column
from smcilc.cosim.scenario import REFERENCE_PER_OUTPUT, Scenario
from smcilc.cosim.signals import Disturbance, csv_column, expression_reference, gantry_reference, injection_reference

__all__ = ["DIVERGED", "identify_plant", "law_from_state", "reference", "run_on_plant"]

DIVERGED = 1e6  # a campaign stops when RMS(e_k) exceeds this multiple of RMS(e_0)


def identify_plant(scenario: Scenario, plant: FmuInstance | WorkerPlant) -> Identification:
    """Identify the scenario's plant (relative degree, H, checks) at its amplitude, seed and solver tolerance.

    The amplitude is the scenario's, or chosen from the input's declared scale (``"auto"``); the solver
    tolerance counts only for model exchange (the tool integrates; a co-simulation FMU's own solver shows in
    the measured noise floor).

    Raises
    ------
    InputError
        Naming the output and the input when the output does not respond to the input (or is constant), with
        what was tried and what to try next.
    """
    cfg, info = scenario.plant, plant.info()
    tolerance = info.tolerance if info.kind == "me" else None
    try:
        if cfg.mimo:
            ranges = tuple(InputRange.from_mapping(a) for a in info.input_attributes)
            return identify_channels(plant, scenario.horizon, ranges, cfg.identification_amplitude, seed=scenario.seed,
                                     structure=cfg.lifted_model, tolerance=tolerance, output_names=tuple(info.output))
        return identify(plant, scenario.horizon, cfg.identification_amplitude, seed=scenario.seed,
                        structure=cfg.lifted_model, tolerance=tolerance, declared_feedthrough=info.feedthrough,
                        input_range=InputRange.from_mapping(info.input_attributes))
    except NoResponseError as exc:
        if cfg.mimo:
            raise InputError(f"{scenario.path}: key 'plant.output': {exc}") from None
        raise InputError(f"{scenario.path}: key 'plant.output': output {info.output!r}, input {info.input!r}: "
                         f"{exc}") from None


def reference(scenario: Scenario, plant: FmuInstance, degree: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The reference y_d(d..N-1+d) and its sample times t = t0 + (d..N-1+d) h (``d = 1``: ``1..N``).

    With several outputs ``y_d`` is (N, p): one reference per output (a list in ``[reference]``).
    """
    n, ref = scenario.horizon, scenario.reference
    t = plant.start_time + plant.step_size * np.arange(degree, n + degree)
    if scenario.plant.mimo:
        key = REFERENCE_PER_OUTPUT[ref.kind]
        values = getattr(ref, key)
        columns = []
        for value in (values,) if isinstance(values, str) else values:
            one = dataclasses.replace(ref, **{key: value})
            columns.append(_reference(scenario, one, plant, t, n, degree))
        return np.stack(columns, axis=1), t
    return _reference(scenario, ref, plant, t, n, degree), t


def _reference(scenario: Scenario, ref, plant, t: np.ndarray, n: int, degree: int) -> np.ndarray:
    """One output's reference at the instants ``t``."""
    if ref.kind == "paper_gantry":
        y_d = gantry_reference(n, start=degree)
    elif ref.kind == "paper_injection":
        y_d = injection_reference(n, start=degree)
    elif ref.kind == "expression":
        try:
            y_d = expression_reference(ref.expression, t)
        except InputError as exc:
            raise InputError(f"{scenario.path}: key 'reference.expression': {exc}") from None
    elif ref.kind == "result":
        from smcilc.cosim.result_file import result_reference

        y_d = result_reference(ref.file, ref.variable, t, plant.start_time, plant.step_size, ref.resample, ref.window)
    else:
        y_d = csv_column(ref.csv, ref.column)
        if y_d.size != n:
            raise InputError(f"{ref.csv}: column {ref.column!r} has {y_d.size} rows, expected {n} (the horizon)")
    if not np.all(np.isfinite(y_d)):
        raise InputError(f"{scenario.path}: reference is not finite at sample {int(np.argmin(np.isfinite(y_d))) + 1}")
    return np.asarray(y_d, dtype=float)


def run_on_plant(plant, ctx: CampaignContext) -> CampaignResult:
    """Identify the open ``plant`` (unless ``ctx`` holds an identification), then run the trials of ``ctx.state``.

    The one campaign loop, whether it runs in this process or in the worker process that hosts the FMU
    (:mod:`smcilc.cosim.isolation`); ``ctx.checkpoint`` is a :class:`~smcilc.cosim.checkpoint.Checkpoint` or
    what the worker uses to send its state to the master.  Fills in ``ctx.info``, ``ctx.identification`` and
    ``ctx.reference``.

    Raises
    ------
    CampaignFailed
        The plant failed; the exception carries the finished trials (``status: failed``).
    """
    ctx.info = plant.info()
    if ctx.checkpoint is not None and ctx.resumed:
        ctx.checkpoint.check_fmu(ctx.info.sha256)
    try:
        if ctx.identification is None:
            ctx.identification = identify_plant(ctx.scenario, plant)
    except PlantError as exc:
        raise ctx.failure(exc, "identification") from None
    if ctx.checkpoint is not None and not ctx.resumed:
        ctx.checkpoint.start(ctx.scenario, ctx.keep_signals, ctx.info, ctx.identification)
    return _run_trials(plant, ctx)


def _run_trials(plant, ctx: CampaignContext) -> CampaignResult:
    """Trials ``ctx.state.k .. K-1`` of a campaign whose plant is open and identified."""
    scenario, state, keep_signals, checkpoint = ctx.scenario, ctx.state, ctx.keep_signals, ctx.checkpoint
    n, trials = scenario.horizon, scenario.trials
    degree = ctx.identification.relative_degree
    H = ctx.identification.H
    y_d, t = ctx.reference = reference(scenario, plant, degree)
    fmu, plant = plant, AlignedPlant(plant, degree)  # u(t) -> y(t + d)
    dist = scenario.disturbance
    disturbance = Disturbance(dist.kind, plant.run_length(n), seed=dist.seed, csv_path=dist.csv,
                              csv_column=dist.column)
    has_observer = scenario.observer is not None
    obs_gains = _observer_gains(scenario)
    metrics, sig, phases = state.metrics, state.signals, state.metrics["phase"]
    u, v_prev, omega_next, gains, z0 = state.u, state.v_prev, state.omega_next, state.gains, state.z0
    mimo = scenario.plant.mimo
    output_columns = [output_rms_column(i) for i in range(len(scenario.plant.outputs))] if mimo else []
    law = None if state.law_state is None else law_from_state(scenario, H, state)
    diverged_at = None
    trials_run = trials
    bar = None
    if ctx.progress:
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
        checkpoint.save(boundary, ctx.wall())

    loop_start = time.perf_counter()
    design_s = 0.0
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
            if law is None and mimo:
                design_start = time.perf_counter()
                gains = mimo_design.design(scenario, H, e.reshape(-1))
                law = mimo_design.build_law(scenario, H, gains)
                design_s = time.perf_counter() - design_start
            elif law is None:
                observer = None
                theta_hat0 = None
                if has_observer:
                    z0 = observer_z0(scenario, obs_gains, e)
                    theta_hat0 = obs_gains * e - z0
                    observer = DisturbanceObserver(H, obs_gains, z0)
                design_start = time.perf_counter()
                gains = design(scenario, H, e, theta_hat0)
                law = build_law(scenario, H, gains, observer)
                design_s = time.perf_counter() - design_start
            update = law.update(e.reshape(-1) if mimo else e)  # several channels: the time-major lifted error
            v = energy(e.reshape(-1) if mimo else e)
            if v_prev is not None:
                metrics["delta_v"][k - 1] = v - v_prev  # dV(k-1) = ||e_k||^2 - ||e_{k-1}||^2
            v_prev = v
            metrics["rms"][k] = rms(e)
            metrics["max_abs_error"][k] = float(np.max(np.abs(e)))
            for i, column in enumerate(output_columns):
                metrics[column][k] = rms(e[:, i])
            phases[k] = update.phase
            if has_observer:
                theta = omega_k - omega_next
                metrics["observer_rms_error"][k] = rms(theta - update.theta_hat)
            if keep_signals:
                sig["u"][k], sig["y"][k], sig["e"][k], sig["tau"][k] = u, y, e, tau[:n]  # d >= 2: d - 1 more run
                if has_observer:
                    sig["theta_hat"][k], sig["theta"][k], sig["omega"][k] = update.theta_hat, theta, omega_k
            u = u + (update.du.reshape(u.shape) if mimo else update.du)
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
        boundary.gains = gains
        raise ctx.failure(exc, "campaign", boundary, None if law is None else law.parameters()) from None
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
    ctx.info = fmu.info()  # the restart method and its fallbacks as they ended
    result = ctx.result(state, law.parameters(), diverged_at)
    result.manifest["trials_wall_s"] = loop_s  # the trial loop of this run alone (no start, identification)
    result.manifest["design_wall_s"] = design_s  # of it, designing the law from trial 0 (0 when resumed)
    return result


def _observer_gains(scenario: Scenario) -> np.ndarray | None:
    if scenario.observer is None:
        return None
    return np.broadcast_to(np.asarray(scenario.observer.gains, dtype=float), (scenario.horizon,)).copy()


def law_from_state(scenario: Scenario, H: LiftedOperator, state: CampaignState) -> IlcLaw:
    """The law of a checkpointed campaign: built from its gains, then its trial-to-trial state restored.

    Raises
    ------
    ValueError, KeyError, TypeError
        If the state does not fit the scenario's law (a checkpoint edited, or of another campaign).
    """
    if scenario.plant.mimo:
        law = mimo_design.build_law(scenario, H, state.gains)
    else:
        observer = None if scenario.observer is None else DisturbanceObserver(H, _observer_gains(scenario), state.z0)
        law = build_law(scenario, H, state.gains, observer)
    law.restore(state.law_state)
    return law


