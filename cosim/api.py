"""The public Python API of smcilc (``import smcilc``): the layers composed exactly as the CLI composes them.

Each ``smcilc`` command that runs something is one function here, and the command is that function plus
printing: ``smcilc run`` is :func:`run_campaign`, ``verify`` :func:`verify` (``--recheck``: :func:`recheck`),
``inspect`` :func:`inspect_fmu`, ``init`` :func:`init_scenario`, ``regress`` :func:`run_suite` and ``sweep``
:func:`sweep`.  Scenarios are named as on the command line: a TOML file, or the name of a bundled scenario.

Errors are the CLI's, as exceptions: :class:`~smcilc.cosim.errors.InputError` (bad input: exit status 2,
the message names the file, key or variable), :class:`~smcilc.cosim.errors.PlantError` (the plant, a worker
or the cluster failed: 3).  A verification or regression that fails is a result, not an exception
(:attr:`Certificate.passed`, :attr:`SuiteRun.exit_status`).

CasADi (verification), matplotlib (reports) and Dask (regression engine) are imported by the functions that
need them, so importing this module is cheap.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from smcilc.cosim.errors import InputError

if TYPE_CHECKING:
    from smcilc.cosim.campaign import CampaignResult
    from smcilc.cosim.init_scenario import InitialScenario
    from smcilc.cosim.regress.run import SuiteRun
    from smcilc.cosim.regress.sweep import SweepResult
    from smcilc.cosim.scenario import Scenario
    from smcilc.optim.certificate import Certificate, Recheck

__all__ = ["init_scenario", "inspect_fmu", "load_scenario", "recheck", "run_campaign", "run_suite", "sweep",
           "verify"]

PathLike = str | os.PathLike


def load_scenario(scenario: PathLike, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario.

    Parameters
    ----------
    scenario : str or path-like
        A scenario TOML file, or the name of a bundled scenario (e.g. ``"gantry_nominal_smc"``).
    overrides : mapping, optional
        Scenario keys replaced before validation, as a suite's ``set`` or ``smcilc sweep --set``:
        ``KEY`` (``"trials"``), ``SECTION.KEY`` (``"law.gamma"``) or ``SECTION.KEY.NAME``
        (``"plant.start_values.x0[1]"``) -> a TOML value.

    Returns
    -------
    Scenario
        Frozen; every path inside is absolute.

    Raises
    ------
    InputError
        (``ScenarioError``) naming the file, the key and what is allowed.
    """
    from smcilc.cosim import scenario as scenarios

    path = scenarios.resolve_scenario(str(scenario))
    return scenarios.load_scenario(path, overrides, origin=f"{path}: overrides")


def _scenario(scenario: Scenario | PathLike) -> Scenario:
    from smcilc.cosim.scenario import Scenario

    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def run_campaign(scenario: Scenario | PathLike, *, out: PathLike | None = None, keep_signals: bool = True,
                 resume: bool = False, checkpoint_every: float | None = None, progress: bool = False,
                 in_process: bool = False, force: bool = False) -> CampaignResult:
    """Run one ILC campaign on its FMU (``smcilc run``).

    Parameters
    ----------
    scenario : Scenario, str or path-like
        A loaded scenario, or what :func:`load_scenario` takes.
    out : str or path-like, optional
        Write the result set there (``metrics.csv``, ``signals.npz`` when kept, ``manifest.json`` last), with
        a checkpoint while the campaign runs; default: write nothing.
    keep_signals : bool
        Keep the per-trial signals (memory O(trials x horizon)); False keeps the metrics only
        (``--metrics-only``).
    resume : bool
        Continue the campaign checkpointed in ``out`` (after an interruption or a plant failure); the final
        files equal those of an uninterrupted run.  Needs ``out``.
    checkpoint_every : float, optional
        Least time in seconds between two checkpoints (default 3).
    progress : bool
        Show a progress bar on stderr.
    in_process : bool
        Load the FMU in this process (debugging): no isolation, trial timeout or memory limit.
    force : bool
        Overwrite files in ``out`` that the new set writes but no smcilc manifest lists, and replace another
        command's set there as a whole (``--force``; see :mod:`smcilc.cosim.result_set` for what is deleted).

    Returns
    -------
    CampaignResult
        Metrics, signals (or None), manifest and identification.

    Raises
    ------
    InputError
        Bad scenario, a campaign too large for the memory, an ``out`` folder in use, a checkpoint of another
        campaign.
    PlantError
        The plant failed (``CampaignFailed``, with the finished trials in ``exc.result``; with ``out`` they are
        written, manifest status ``failed``, and ``resume=True`` continues once the cause is fixed).
    KeyboardInterrupt
        With ``out``: a checkpoint is left there for ``resume``.
    """
    from smcilc.cosim import campaign
    from smcilc.cosim.checkpoint import DEFAULT_INTERVAL_S, CheckpointError
    from smcilc.cosim.result_set import OutputError, ResultSet, run_files

    scenario = _scenario(scenario)
    if out is None:
        if resume:
            raise InputError("run_campaign: resume=True needs the result folder out= of the interrupted campaign")
        return campaign.run_campaign(scenario, progress=progress, keep_signals=keep_signals, in_process=in_process)
    out = Path(out)
    campaign.check_memory(scenario, keep_signals)  # before anything is written
    interval = DEFAULT_INTERVAL_S if checkpoint_every is None else checkpoint_every
    with ResultSet(out, resume=resume, checkpoint_interval_s=interval, names=run_files(keep_signals),
                   force=force) as result_set:
        need = sum(campaign.disk_estimate(scenario, keep_signals).values()) - result_set.checkpoint.bytes()
        result_set.check_space(need, "the files of this campaign (checkpoint, signals.npz, metrics.csv, manifest.json)")
        try:
            result = campaign.run_campaign(scenario, progress=progress, keep_signals=keep_signals,
                                           in_process=in_process, checkpoint=result_set.checkpoint, resume=resume)
        except campaign.CampaignFailed as exc:
            campaign.write_results(exc.result, result_set)
            done = exc.result.summary["trials_run"]
            raise campaign.CampaignFailed(
                f"{exc}; {done} finished trial(s) written to {out} (manifest status: failed); once the cause is "
                "fixed, continue with --resume", exc.result, trial=exc.trial, sample=exc.sample,
                cause=exc.cause) from None
        except KeyboardInterrupt:
            where = "a checkpoint" if result_set.checkpoint.exists else "no checkpoint yet"
            raise KeyboardInterrupt(f"{where} in {out}; continue with --resume") from None
        except (OutputError, CheckpointError):  # a write failed (a full disk): the last checkpoint stands
            raise
        except BaseException:
            if not resume:  # bad input or a bug: nothing to resume
                result_set.checkpoint.remove()
            raise
        campaign.write_results(result, result_set)
    return result


def verify(campaign: CampaignResult | Scenario | PathLike, *, out: PathLike | None = None, progress: bool = False,
           in_process: bool = False, force: bool = False) -> Certificate:
    """Certify a campaign's law and what it did (``smcilc verify``): every law, from its trial map.

    Parameters
    ----------
    campaign : CampaignResult, Scenario, str or path-like
        A campaign that ran with its signals kept, or a scenario (what :func:`load_scenario` takes), whose
        campaign is run first.
    out : str or path-like, optional
        Write ``certificate.json``, ``arrays.npz`` (what :func:`recheck` recomputes it from), ``report.html`` and
        ``manifest.json`` there, a result set (:mod:`smcilc.cosim.result_set`: locked while the verification
        runs, never mixed with another command's set); default: write nothing.
    progress : bool
        Show a progress bar while the campaign runs.
    in_process : bool
        Run the campaign's FMU in this process (debugging).
    force : bool
        As for :func:`run_campaign` (``--force``).

    Returns
    -------
    Certificate
        Checks, answers and margins; :attr:`Certificate.passed` is True when every answer the scenario's
        ``[verify] require`` names (default: the law's) is ``yes`` and the campaign did not end above its
        initial RMS (the exit status 0 of ``smcilc verify``).

    Raises
    ------
    InputError
        Fewer than 2 trials, a gain beyond the float range, a campaign without signals.
    PlantError
        The campaign's plant failed.
    """
    from smcilc.cosim.campaign import CampaignResult
    from smcilc.cosim.campaign import run_campaign as run
    from smcilc.cosim.regress.case import certify
    from smcilc.cosim.result_set import ResultSet
    from smcilc.cosim.verification import check_verifiable, verification_files

    if isinstance(campaign, CampaignResult):
        check_verifiable(campaign.scenario, Path(campaign.scenario.path))
        if campaign.signals is None:
            raise InputError(f"{campaign.scenario.path}: verify needs the campaign's signals; it ran with "
                             "keep_signals=False (--metrics-only)")
    else:
        campaign = _scenario(campaign)
        check_verifiable(campaign, Path(campaign.path))
    # the folder is taken (or refused) before the campaign runs, and held until its set is written
    with contextlib.nullcontext() if out is None else ResultSet(Path(out), command="verify", force=force) as folder:
        result = campaign if isinstance(campaign, CampaignResult) else run(campaign, progress=progress,
                                                                            in_process=in_process)
        certificate, data, theta_note = certify(result)
        if folder is not None:
            from smcilc.reports.verification_report import render_report

            title = f"Verification of the {certificate.law['name']} law: {result.scenario.name}"
            html = render_report(certificate, data, title=title, theta_note=theta_note)
            folder.write(*verification_files(certificate, data, html))
    return certificate


def recheck(certificate: PathLike) -> Recheck:
    """Recompute a saved certificate from the arrays beside it, without the FMU (``smcilc verify --recheck``).

    Parameters
    ----------
    certificate : str or path-like
        ``DIR/certificate.json`` written by :func:`verify`.

    Returns
    -------
    Recheck
        :attr:`Recheck.ok` is True when the files are intact (sha256 of every array and input) and every
        status and answer is reproduced; otherwise ``problems`` (integrity) and ``differences`` say why.

    Raises
    ------
    InputError
        The certificate or its arrays cannot be read.
    """
    from smcilc.optim import recheck as recompute

    try:
        return recompute(certificate)
    except ValueError as exc:  # unreadable certificate or arrays: bad input
        raise InputError(str(exc)) from None


def inspect_fmu(fmu: PathLike) -> dict[str, Any]:
    """What an FMU offers, from its model description only: no binary is loaded (``smcilc inspect``).

    Parameters
    ----------
    fmu : str or path-like
        The ``.fmu`` file.

    Returns
    -------
    dict
        JSON-able: FMI version, kinds, generation tool and date, capability flags per kind, default
        experiment, ``variables``, output ``dependencies`` (direct feedthrough marked) and the variables that
        can serve as control input, disturbance and output (``candidates``).

    Raises
    ------
    InputError
        An archive or model description that is broken or refused.
    """
    from smcilc.cosim.fmi.inspect import inspect_fmu as inspect

    return inspect(fmu)


def init_scenario(fmu: PathLike, input: str | Sequence[str], output: str | Sequence[str], *,
                  disturbance: str | None = None,
                  out: PathLike = "scenario.toml", kind: str | None = None, allow_local_output: bool = False,
                  force: bool = False) -> InitialScenario:
    """Write a commented, runnable starting scenario for an FMU (``smcilc init``).

    The variables are checked against the model description, the FMU is probed with two short trials (zero
    input and a step), and the scenario takes its step size and horizon from the default experiment, a smooth
    reference of a size the plant reaches, P-type ILC with ``gamma = "auto"`` and a predicted number of trials.

    Parameters
    ----------
    fmu : str or path-like
        The ``.fmu`` file.
    input, output : str or sequence of str
        Control input and output variable (an FMI 3 array element as ``"u[1]"``); several of either write a
        scenario with several channels (lists in ``plant.input`` / ``plant.output``, one reference per output,
        norm-optimal ILC on the block-lifted H).
    disturbance : str, optional
        Disturbance input variable (default: none).
    out : str or path-like
        The scenario file to write (the FMU path in it is relative to its folder).
    kind : {"cs", "me"}, optional
        Co-simulation or model exchange (default: co-simulation when the FMU has it).
    allow_local_output : bool
        Accept a local variable as the output.
    force : bool
        Overwrite an existing ``out``.

    Returns
    -------
    InitialScenario
        The text written and what it was derived from (kind, step size, horizon, reference, notes).

    Raises
    ------
    InputError
        ``out`` exists (without ``force``), a wrong variable choice (naming the key and the valid choices).
    PlantError
        The FMU failed during the probe trials.
    """
    from smcilc.cosim.init_scenario import initial_scenario
    from smcilc.cosim.io import write_text_atomic

    out = Path(out)
    if out.exists() and not force:
        raise InputError(f"{out} exists; choose another --out or pass --force")
    scenario = initial_scenario(fmu, input, output, disturbance or None, out, kind=kind,
                                allow_local_output=allow_local_output)
    write_text_atomic(out, scenario.text)
    return scenario


def _engine(workers: int, scheduler: str | None, retries: int | None, recycle_after: int | None, progress: bool,
            cluster_wait: float | None = None):
    from smcilc.cosim.regress.engine import EngineConfig

    given = {k: v for k, v in (("retries", retries), ("recycle_after", recycle_after), ("cluster_wait", cluster_wait))
             if v is not None}
    return EngineConfig(workers=workers or 0, scheduler=scheduler, progress=progress, **given)


def run_suite(suite: PathLike, *, out: PathLike | None = None, baseline: PathLike | None = None,
              update_baseline: bool | str = False, cases: Sequence[str] | None = None,
              junit: PathLike | None = None, html: PathLike | None = None, workers: int = 0,
              scheduler: str | None = None, retries: int | None = None, recycle_after: int | None = None,
              progress: bool = False, in_process: bool = False, cluster_wait: float | None = None) -> SuiteRun:
    """Run a regression suite against its baseline (``smcilc regress``).

    Parameters
    ----------
    suite : str or path-like
        A suite TOML file, or the name of a bundled suite (``"nightly"``, ``"paper"``).
    out : str or path-like, optional
        Result folder: ``regress.json``, ``cases/``, ``timing.json``, ``history.jsonl`` (default:
        ``results/regress/<suite name>``).
    baseline : str or path-like, optional
        Baseline folder (default: the suite's, beside the suite file).
    update_baseline : bool or {"changed", "all"}
        Rewrite the baseline of the cases whose verdict is not pass (True or ``"changed"``: fail, stale, new) or
        of every case that ran without error (``"all"``); never a baseline inside an installed package unless
        ``baseline`` is given.  False: no update.
    cases : sequence of str, optional
        Run only the cases whose names match one of these glob patterns.
    junit : str or path-like, optional
        JUnit XML file (default: ``OUT/junit.xml``).
    html : str or path-like, optional
        Folder of the HTML summary ``index.html`` (default: ``OUT``).
    workers : int
        Run on a local Dask cluster of this many worker processes (0: serially in this process).
    scheduler : str, optional
        Run on an existing Dask cluster at this address instead (``"tcp://host:8786"``).
    retries, recycle_after : int, optional
        Extra attempts when a worker dies; cases a worker runs before it is restarted (defaults: the engine's).
    cluster_wait : float, optional
        Seconds to wait for a worker when none is left and for a lost scheduler (3 reconnect attempts) before
        the cases not run become errors (default: the engine's, 60).
    progress : bool
        Show a progress bar on stderr.
    in_process : bool
        Open each FMU in the process running its case (debugging).

    Returns
    -------
    SuiteRun
        The verdicts (``record``, the content of ``regress.json``), timing, history and the files written;
        :attr:`SuiteRun.exit_status` is ``smcilc regress``'s: 0 pass, 1 a case failed or a baseline is stale,
        3 a case is an error (plant, worker, cluster, version skew).

    Raises
    ------
    InputError
        (``SuiteError``, ``BaselineError``) before anything runs: a bad suite, selection or baseline.
    """
    from smcilc.cosim.regress import run as regress
    from smcilc.cosim.regress.suite import load_suite, resolve_suite
    from smcilc.reports.regress_html import write_regress_html
    from smcilc.reports.regress_junit import write_junit

    loaded = load_suite(resolve_suite(str(suite)))
    out = Path(out) if out is not None else Path("results") / "regress" / loaded.name
    mode = {False: None, None: None, True: "changed"}.get(update_baseline, update_baseline)
    run = regress.run_suite(loaded, out, _engine(workers, scheduler, retries, recycle_after, progress, cluster_wait),
                            baseline=baseline, update_baseline=mode,
                            patterns=list(cases) if cases else None, in_process=in_process)
    junit_path = write_junit(Path(junit) if junit is not None else out / "junit.xml", run.record, run.timing)
    html_path = write_regress_html(Path(html) if html is not None else out, run.record, run.timing, run.history,
                                   run.pairs)
    return dataclasses.replace(run, junit=junit_path, html=html_path)


def sweep(scenario: PathLike, sets: Mapping[str, Any] | Sequence[str], *, out: PathLike | None = None,
          verify: bool = False, workers: int = 0, scheduler: str | None = None, retries: int | None = None,
          recycle_after: int | None = None, progress: bool = False, in_process: bool = False,
          cluster_wait: float | None = None) -> SweepResult:
    """Run a scenario at every point of a grid over scenario keys (``smcilc sweep``).

    Parameters
    ----------
    scenario : str or path-like
        A scenario TOML file or bundled scenario name.
    sets : mapping or sequence of str
        The grid: scenario key -> list of values (``{"law.gamma": [200.0, 400.0], "seed": range(1, 11)}``), or
        ``--set`` options (``["law.gamma=200:600:3", "seed=1..10"]``).  The points are the Cartesian product,
        in this order; keys ``seed`` / ``*.seed`` are the Monte Carlo dimension of the figures.
    out : str or path-like, optional
        Output folder: ``sweep.csv``, ``curves.csv``, ``sweep.json`` and the figures (default:
        ``results/sweep/<scenario name>``).
    verify : bool
        Also verify each point's gains (the ``certificate`` column).
    workers, scheduler, retries, recycle_after, progress, in_process, cluster_wait
        Where and how the points run, as in :func:`run_suite`.

    Returns
    -------
    SweepResult
        Points, their results, the rows of ``sweep.csv`` and the figures written.  A diverging campaign is a
        result; a point whose plant failed has its ``error`` row (``smcilc sweep`` then exits 3).

    Raises
    ------
    InputError
        Before anything runs: a bad key or value, too many points, two points that are one campaign.
    """
    from smcilc.cosim.regress.sweep import run_sweep
    from smcilc.cosim.scenario import load_scenario as load
    from smcilc.cosim.scenario import resolve_scenario
    from smcilc.reports.sweep_figures import write_sweep_figures

    path = resolve_scenario(str(scenario))
    name = load(path).name
    out = Path(out) if out is not None else Path("results") / "sweep" / name
    result = run_sweep(path, sets, out, _engine(workers, scheduler, retries, recycle_after, progress, cluster_wait),
                       verify=verify, in_process=in_process)
    curves = {p.index: d.rms for p, d in zip(result.points, result.data, strict=True) if d.ok}
    figures = write_sweep_figures(out, result.rows, curves, result.keys, name) if curves else []
    return dataclasses.replace(result, figures=figures)

