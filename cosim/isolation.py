"""A campaign in the worker process that hosts its FMU; this process only supervises and writes.

Chosen by measurement (``smcilc bench``, section "Isolation"): with the native trial loop a trial of
N = 200 samples takes ~15 us, so a round trip to a worker per trial (the plant behind a per-trial
channel, :class:`smcilc.cosim.fmi.worker.WorkerPlant`) would cost several times the trial itself; running the
whole campaign loop next to the FMU and sharing its results costs almost nothing per trial.

The master (:func:`run_isolated`) starts a :class:`~smcilc.cosim.fmi.worker.WorkerPlant` and sends it a job
whose handler is :func:`serve_job` (the worker resolves it by its import path: the FMU adapter imports nothing
of the campaign).  In the worker, :func:`serve_job` runs :func:`smcilc.cosim.trial_loop.run_on_plant` -- the
same loop as in-process -- on arrays that live in shared memory: the metrics, the phases and the signal rows.
So whatever happens to the worker, the master holds every finished trial.  Between trials the worker
publishes, also in shared memory, how many trials are done (the progress bar); the worker layer publishes
which FMU trial is in flight, which is how the master enforces the trial timeout on each trial (identification
and probe trials alike) and names the trial and sample a crash reached.
Every few seconds the worker sends its state between two trials (u, the law's state, ...), and the master
writes the checkpoint.

The job (a dict, pickled by the worker channel): ``scenario``, ``keep_signals``, ``identification`` (or
None), ``versions``, ``state`` (None, or the scalars and ``u`` of a resumed state, its rows being in the
shared memory already), ``interval_s`` (None: no checkpoint), ``fmu_sha256`` (of a resumed checkpoint) and
``folder`` (the checkpoint's, for messages).  The updates it sends: ``{"kind": "identified", "info",
"identification"}`` once, then ``{"kind": "state", "k", "u", ..., "wall"}``; its value, and the payload of a
:class:`~smcilc.cosim.campaign_context.CampaignFailed`: ``{"manifest", "trials_run"}``.
"""

from __future__ import annotations

import contextlib
import mmap
import sys
import time
from pathlib import Path

import numpy as np

from smcilc.cosim.campaign_context import (
    OPENING,
    SIGNALS,
    CampaignContext,
    CampaignFailed,
    CampaignResult,
)
from smcilc.cosim.checkpoint import CampaignState, check_fmu
from smcilc.cosim.errors import PlantError
from smcilc.cosim.fmi.worker import WorkerPlant
from smcilc.cosim.result_layout import ResultLayout
from smcilc.cosim.scenario import Scenario
from smcilc.cosim.trial_loop import reference, run_on_plant

__all__ = ["PHASES", "PhaseColumn", "run_isolated", "serve_job"]

PHASES = ("reaching", "sliding", "mixed", "linear")  # the phases the laws report (smcilc.cosim.ilc.laws.Update)
# header: campaign trials done (the progress bar); the FMU trial in flight is the worker layer's to publish
_DONE = 0
_HEADER_WORDS = 1


class PhaseColumn:
    """The ``phase`` column of a campaign as one byte per trial (index into :data:`PHASES`), in shared memory."""

    def __init__(self, codes: np.ndarray) -> None:
        self.codes = codes

    def __setitem__(self, k: int, phase: str) -> None:
        self.codes[k] = PHASES.index(phase) + 1

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[k] for k in range(*index.indices(len(self.codes)))]
        code = int(self.codes[index])
        return PHASES[code - 1] if code else None

    def __len__(self) -> int:
        return len(self.codes)


def _numeric(layout: ResultLayout) -> tuple[str, ...]:
    return tuple(c for c in layout.metric_columns if c not in ("iteration", "phase"))


class _Region:
    """The campaign's shared arrays, laid out in ``buffer`` (uint8): header, metrics, phases, signals."""

    def __init__(self, buffer: np.ndarray, trials: int, layout: ResultLayout, keep_signals: bool) -> None:
        words = buffer[: self.bytes(trials, layout, keep_signals)].view(np.int64)
        self.header = words[:_HEADER_WORDS]
        start = _HEADER_WORDS
        floats = buffer.view(np.float64)
        self.numeric = _numeric(layout)
        self.metrics = {name: floats[start + i * trials: start + (i + 1) * trials]
                        for i, name in enumerate(self.numeric)}
        self.metrics["iteration"] = np.arange(trials)
        start += len(self.numeric) * trials
        self.metrics["phase"] = PhaseColumn(buffer[8 * start: 8 * start + trials])
        start += -(-trials // 8)
        rows = trials if keep_signals else 0
        self.signals = {}
        for name in SIGNALS:
            size = rows * layout.row_size(name)
            self.signals[name] = floats[start: start + size].reshape(rows, *layout.signal_shape(name))
            start += size

    @staticmethod
    def bytes(trials: int, layout: ResultLayout, keep_signals: bool) -> int:
        words = _HEADER_WORDS + len(_numeric(layout)) * trials + -(-trials // 8)
        signals = sum(trials * layout.row_size(name) for name in SIGNALS) if keep_signals else 0
        return 8 * (words + signals)

    def fill(self, state: CampaignState) -> None:
        """Start from ``state``: the rows of its finished trials, NaN after them."""
        for name in self.numeric:
            self.metrics[name][:] = state.metrics[name]
        phases = self.metrics["phase"]
        phases.codes[:] = 0
        for k in range(state.k):
            phases[k] = state.metrics["phase"][k]
        for name, rows in self.signals.items():
            rows[:] = state.signals[name]

    def state(self, k: int, update: dict | None) -> CampaignState:
        """The state between trials ``k - 1`` and ``k``: the worker's last update and the shared rows."""
        update = update or {}
        return CampaignState(k=k, u=update.get("u"), v_prev=update.get("v_prev"), omega_next=update.get("omega_next"),
                             gains=update.get("gains", {}), z0=update.get("z0"), law_state=update.get("law_state"),
                             metrics=self.metrics, signals=self.signals, wall_s=update.get("wall", 0.0))

    def copy(self, k: int) -> tuple[dict, dict]:
        metrics = {name: np.array(column[:k]) for name, column in self.metrics.items() if name != "phase"}
        metrics["phase"] = np.asarray(self.metrics["phase"][:k], dtype=str)
        return metrics, {name: np.array(rows[:k]) for name, rows in self.signals.items()}


# -- the worker's side -------------------------------------------------------------------------------------
class _Updates:
    """What the campaign loop takes for a checkpoint, in the worker: its state goes to the master."""

    def __init__(self, send, header: np.ndarray, interval_s: float | None, fmu_sha256: str | None,
                 folder: str) -> None:
        self._send, self._header, self._interval = send, header, interval_s
        self._fmu, self._folder = fmu_sha256, folder
        self._last = time.monotonic()

    def check_fmu(self, sha256: str) -> None:
        check_fmu(Path(self._folder), self._fmu, sha256)

    def start(self, scenario, keep_signals, info, identification) -> None:
        self._send({"kind": "identified", "info": info, "identification": identification})

    def due(self, k: int) -> bool:
        self._header[_DONE] = k
        return self._interval is not None and time.monotonic() - self._last >= self._interval

    def save(self, state: CampaignState, wall: float) -> None:
        self._header[_DONE] = state.k
        if self._interval is None:
            return
        self._send({"kind": "state", **_scalars(state, wall)})
        self._last = time.monotonic()


def serve_job(plant, job: dict, buffer: np.ndarray, progress: np.ndarray | None, send) -> dict:
    """Run a campaign job in the worker process: the handler :func:`run_isolated` names (see the module docstring).

    Called by :func:`smcilc.cosim.fmi.worker.serve` with the open ``plant``, the ``job``, the shared ``buffer``
    (uint8, laid out by the master), the shared output array the plant writes sample by sample (``progress``,
    or None) and ``send`` (one update to the master).
    """
    scenario: Scenario = job["scenario"]
    keep = job["keep_signals"]
    buffer[:: mmap.PAGESIZE].sum()  # map the shared pages now, not one page fault at a time in the trial loop
    layout = ResultLayout.of(scenario)
    region = _Region(buffer, scenario.trials, layout, keep)
    resumed = job["state"]  # None: a fresh campaign, u_0 = 0
    start = resumed or {"k": 0, "u": np.zeros(layout.signal_shape("u"))}
    state = region.state(start["k"], start)
    updates = _Updates(send, region.header, job["interval_s"], job["fmu_sha256"], job["folder"])
    ctx = CampaignContext(scenario=scenario, state=state, keep_signals=keep, checkpoint=updates,
                          resumed=resumed is not None, versions=job["versions"], identification=job["identification"])
    try:
        result = run_on_plant(plant, ctx)
    except CampaignFailed as exc:
        exc.payload = {"manifest": exc.result.manifest, "trials_run": exc.result.summary["trials_run"]}
        raise
    return {"manifest": result.manifest, "trials_run": result.summary["trials_run"]}


# -- the master's side -------------------------------------------------------------------------------------
def run_isolated(ctx: CampaignContext, worker: WorkerPlant | None = None) -> CampaignResult:
    """Run a campaign in a worker process; see :func:`smcilc.cosim.campaign.run_campaign`.

    ``worker``: an open worker of this scenario's plant to run it in (the benchmark runs many campaigns in
    one); by default a worker is started for the campaign and ended after it.  Fills in ``ctx.info`` and
    ``ctx.identification`` as the worker reports them, and ``ctx.reference``.
    """
    scenario, checkpoint, keep_signals = ctx.scenario, ctx.checkpoint, ctx.keep_signals
    n, trials = scenario.horizon, scenario.trials
    layout = ResultLayout.of(scenario)
    region: _Region | None = None
    last_update: dict = {}
    bar = None
    if ctx.progress:
        from tqdm import tqdm

        bar = tqdm(total=trials, initial=ctx.state.k, desc=scenario.name, unit="trial", leave=False, file=sys.stderr)

    def setup(buffer: np.ndarray) -> None:
        nonlocal region
        region = _Region(buffer, trials, layout, keep_signals)
        region.header[:] = 0
        region.fill(ctx.state)

    def poll() -> None:
        if bar is not None:
            bar.update(int(region.header[_DONE]) - bar.n)

    def on_update(update: dict) -> None:
        if update["kind"] == "identified":
            ctx.info, ctx.identification = update["info"], update["identification"]
            if checkpoint is not None and not ctx.resumed:
                checkpoint.start(scenario, keep_signals, ctx.info, ctx.identification)
        else:
            last_update.update(update)
            if checkpoint is not None:
                checkpoint.save(region.state(update["k"], update), update["wall"])

    job = {"scenario": scenario, "keep_signals": keep_signals, "identification": ctx.identification,
           "versions": ctx.versions, "state": _scalars(ctx.state) if ctx.resumed else None,
           "interval_s": None if checkpoint is None else checkpoint.interval_s,
           "fmu_sha256": checkpoint.fmu_sha256 if checkpoint is not None and ctx.resumed else None,
           "folder": str(checkpoint.folder) if checkpoint is not None else ""}
    try:
        with contextlib.nullcontext(worker) if worker is not None else WorkerPlant(scenario, capacity=max(1024, n)) \
                as worker:
            try:
                value = worker.run_job(serve_job, job, samples=n,
                                       region_bytes=_Region.bytes(trials, layout, keep_signals),
                                       setup=setup, on_update=on_update, poll=poll, what="running the campaign")
            except PlantError as exc:
                raise _failed(ctx, worker, region, last_update, exc) from None
            return _collected(ctx, worker, region, value["trials_run"], value["manifest"])
    except PlantError as exc:
        if isinstance(exc, CampaignFailed):
            raise
        raise ctx.failure(exc, OPENING) from None  # the worker could not open the FMU: no trials
    finally:
        if bar is not None:
            bar.close()


def _scalars(state: CampaignState, wall_s: float | None = None) -> dict:
    """A state without its metric and signal rows (which are in shared memory), as the job and updates carry it."""
    return {"k": state.k, "u": state.u, "v_prev": state.v_prev, "omega_next": state.omega_next, "gains": state.gains,
            "z0": state.z0, "law_state": state.law_state, "wall": state.wall_s if wall_s is None else wall_s}


def _collected(ctx: CampaignContext, worker: WorkerPlant, region: _Region, k: int, manifest: dict) -> CampaignResult:
    """The result of trials ``0 .. k-1`` in the master: the shared rows copied, the reference computed here."""
    metrics, rows = region.copy(k)
    signals = None
    if ctx.keep_signals:
        ident = ctx.identification
        ctx.reference = y_d, t = reference(ctx.scenario, worker, ident.relative_degree if ident else 1)
        signals = {**rows, "y_d": y_d, "t": t}
    return CampaignResult(scenario=ctx.scenario, metrics=metrics, signals=signals, manifest=manifest,
                          identification=ctx.identification)


def _failed(ctx: CampaignContext, worker: WorkerPlant, region: _Region, last_update: dict,
            exc: PlantError) -> CampaignFailed:
    """The campaign's finished trials after its worker failed: from the shared rows and the last update."""
    payload = getattr(exc, "payload", None)
    if payload is not None:  # the FMU failed cleanly; the worker built the manifest
        k, manifest = payload["trials_run"], payload["manifest"]
    else:  # the worker crashed, hung or ran out of memory: what the master knows
        k = int(region.header[_DONE])
        state = region.state(k, last_update)
        state.gains = last_update.get("gains") or {}
        stage = "identification" if ctx.identification is None else "campaign"
        manifest = ctx.failure(exc, stage, state).result.manifest
    return CampaignFailed(str(exc), _collected(ctx, worker, region, k, manifest), trial=exc.trial, sample=exc.sample,
                          cause=exc.cause)
