"""The ILC master: run a scenario trial by trial on its FMU, and write its result set.

:func:`run_campaign` runs one campaign in a worker process that hosts the FMU (:mod:`smcilc.cosim.isolation`)
or, with an open plant or ``in_process``, here; both run the one trial loop of
:mod:`smcilc.cosim.trial_loop`, carrying a :class:`~smcilc.cosim.campaign_context.CampaignContext`.
:func:`write_results` writes a :class:`CampaignResult` (or the finished trials of a :class:`CampaignFailed`).
"""

from __future__ import annotations

import contextlib
import platform
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import psutil

from smcilc.cosim.campaign_context import (
    METRIC_COLUMNS,
    OPENING,
    SIGNALS,
    CampaignContext,
    CampaignFailed,
    CampaignResult,
    fresh_state,
)
from smcilc.cosim.checkpoint import Checkpoint, CheckpointError
from smcilc.cosim.errors import InputError, PlantError
from smcilc.cosim.fmi.instance import FmuInstance
from smcilc.cosim.fmi.worker import WorkerPlant, open_plant
from smcilc.cosim.ilc.identify import Identification
from smcilc.cosim.io import to_json_data
from smcilc.cosim.isolation import run_isolated
from smcilc.cosim.result_set import METRICS_FILE, SIGNALS_FILE, ResultSet
from smcilc.cosim.scenario import Scenario
from smcilc.cosim.trial_loop import identify_plant, law_from_state, reference, run_on_plant
from smcilc.cosim.version import code_version

# the campaign's public names, wherever they are defined
__all__ = ["METRIC_COLUMNS", "CampaignFailed", "CampaignResult", "check_memory", "disk_estimate", "identify_plant",
           "memory_estimate", "metrics_csv", "open_plant", "reference", "result_files", "run_campaign", "write_results"]


def _versions() -> dict:
    """Versions of the code (``smcilc``: :func:`smcilc.cosim.version.code_version`), its libraries and Python."""
    out = {"python": sys.version.split()[0], "platform": platform.platform(), "smcilc": code_version()}
    for dist in ("fmpy", "numpy", "scipy", "casadi"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


# what one campaign holds in memory, besides the plant: per trial 7 signals of N float64 (kept signals)
# and 6 metrics; the identified H (dense: N^2, Toeplitz: N); norm-optimal ILC by Cholesky: three dense N^2
def memory_estimate(scenario: Scenario, keep_signals: bool) -> dict[str, float]:
    """Bytes a campaign will hold in memory, by part (an estimate, checked before the campaign starts)."""
    from smcilc.cosim.ilc.laws import CHOLESKY_MAX_N

    n, k = float(scenario.horizon), float(scenario.trials)
    if scenario.plant.mimo:
        return _channels_memory(scenario, keep_signals)
    parts = {"metrics (6 x trials x 8 B)": 6 * k * 8}
    if keep_signals:
        parts[f"signals ({len(SIGNALS)} x trials x horizon x 8 B)"] = len(SIGNALS) * k * n * 8
    dense = scenario.plant.lifted_model == "dense"
    parts["lifted model H (" + ("N^2" if dense else "Toeplitz, a few N") + " x 8 B)"] = (n * n if dense else 8 * n) * 8
    if scenario.law.kind in ("norm_optimal", "model_inverse") and n <= CHOLESKY_MAX_N:
        parts["norm-optimal factorisation (3 N^2 x 8 B)"] = 3 * n * n * 8
    return parts


def _channels_memory(scenario: Scenario, keep_signals: bool) -> dict[str, float]:
    """:func:`memory_estimate` of a plant with m inputs and p outputs (H block-Toeplitz: N m p, dense: N^2 m p)."""
    from smcilc.cosim.ilc.laws import CHOLESKY_MAX_N
    from smcilc.cosim.result_layout import ResultLayout

    layout = ResultLayout.of(scenario)
    n, k, m, p = float(scenario.horizon), float(scenario.trials), layout.inputs, layout.outputs
    parts = {f"metrics ({len(layout.metric_columns)} x trials x 8 B)": len(layout.metric_columns) * k * 8}
    if keep_signals:
        parts["signals (trials x horizon x channels x 8 B)"] = sum(k * layout.row_size(s) for s in SIGNALS) * 8
    dense = scenario.plant.lifted_model == "dense"
    parts["lifted model H (" + ("(N p) x (N m)" if dense else "block-Toeplitz, a few N m p") + " x 8 B)"] = (
        n * n * m * p if dense else 8 * n * m * p) * 8
    if scenario.law.kind == "norm_optimal" and n * m <= CHOLESKY_MAX_N:
        parts["norm-optimal factorisation (3 (N m)^2 x 8 B)"] = 3 * (n * m) ** 2 * 8
    return parts


def disk_estimate(scenario: Scenario, keep_signals: bool) -> dict[str, float]:
    """Bytes a campaign will write to its ``--out`` folder at most, by file (checked before it starts).

    Its checkpoint (signal rows, two states while one replaces the other, the identification) and its result
    set (``signals.npz`` when kept, ``metrics.csv``, ``manifest.json``), all on disk together just before the
    set is committed, when the previous set is still there too.
    """
    from smcilc.cosim.result_layout import ResultLayout

    layout = ResultLayout.of(scenario)  # m inputs, p outputs (1 and 1 for a SISO plant)
    n, k, m, p = float(scenario.horizon), float(scenario.trials), layout.inputs, layout.outputs
    rows = sum(k * layout.row_size(s) for s in SIGNALS) * 8 if keep_signals else 0.0
    dense = scenario.plant.lifted_model == "dense"
    columns = len(layout.metric_columns)
    parts = {"checkpoint signal rows": rows,
             "checkpoint states": 2 * ((8 * n * m + columns * k) * 8 + 16 * k + 8192),
             "checkpoint identification": ((n * n if dense else 8 * n) * m * p + 8 * n * p) * 8 + 8192,
             "metrics.csv": 27 * columns * k + 128,
             "manifest.json": 65536 + 32 * n * p}
    if keep_signals:
        parts[SIGNALS_FILE] = (1.001 * (rows + (n * p + n) * 8) + 300 * (len(SIGNALS) + 2)
                               + 1024)  # as npz_bytes bounds
    return parts


def available_memory() -> float:
    """Memory available to new processes without swapping, in bytes (:func:`psutil.virtual_memory`'s
    ``available``: ``MemAvailable`` on Linux, free plus inactive pages on macOS)."""
    return float(psutil.virtual_memory().available)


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
        if state.law_state is not None:  # the law restores here, before the plant is opened: else bad input
            try:
                law_from_state(scenario, identification.H, state)
            except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
                raise CheckpointError(f"{checkpoint.folder}: the law's state does not fit this campaign "
                                      f"({type(exc).__name__}: {exc}); run without --resume to start afresh") from None
    ctx = CampaignContext(scenario=scenario, state=state or fresh_state(scenario, keep_signals),
                          keep_signals=keep_signals, progress=progress, checkpoint=checkpoint,
                          resumed=state is not None, versions=_versions(), identification=identification)
    if (plant is None and not in_process) or isinstance(plant, WorkerPlant):
        return run_isolated(ctx, plant)
    with contextlib.ExitStack() as stack:
        try:
            if plant is None:
                plant = stack.enter_context(open_plant(scenario))
        except PlantError as exc:
            raise ctx.failure(exc, OPENING) from None
        return run_on_plant(plant, ctx)


def metrics_csv(metrics: dict[str, np.ndarray]) -> str:
    """Text of ``metrics.csv`` (``nan`` where a value does not exist); with several outputs the columns
    ``rms_1 .. rms_p`` follow (:mod:`smcilc.cosim.result_layout`)."""
    outputs = sorted((c for c in metrics if c.startswith("rms_")), key=lambda c: int(c[4:]))
    lines = [",".join((*METRIC_COLUMNS, *outputs))]
    for k in range(len(metrics["iteration"])):
        row = [str(int(metrics["iteration"][k]))]
        row += [repr(float(metrics[c][k])) for c in ("rms", "max_abs_error")]
        row.append(str(metrics["phase"][k]))
        row += [repr(float(metrics[c][k])) for c in ("delta_v", "observer_rms_error", *outputs)]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def result_files(result: CampaignResult) -> tuple[dict, dict]:
    """The files of a campaign's result set (``metrics.csv``, ``signals.npz`` when kept) and its manifest."""
    files: dict = {METRICS_FILE: metrics_csv(result.metrics).encode()}
    if result.signals is not None:
        files[SIGNALS_FILE] = result.signals
    manifest = to_json_data(result.manifest)
    return files, manifest


def write_results(result: CampaignResult, out: str | Path | ResultSet) -> Path:
    """Write a campaign's result set: metrics.csv, signals.npz (when kept), then manifest.json listing both.

    ``out`` is a folder (locked while it is written; a previous run's set there is replaced, nothing else), or
    the :class:`~smcilc.cosim.result_set.ResultSet` the campaign already holds.  The files are written to
    temporary names, then renamed into place, and the manifest comes last, so a crash never leaves a set that
    looks complete.
    """
    files, manifest = result_files(result)
    if isinstance(out, ResultSet):
        return out.write(files, manifest)
    with ResultSet(out, names=files) as result_set:
        return result_set.write(files, manifest)
