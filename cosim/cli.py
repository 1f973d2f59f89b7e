"""Command-line interface: ``smcilc SUBCOMMAND ...``, a thin layer over :mod:`smcilc.cosim.api`.

A command parses its options, calls the API function of the same job (``run`` -> ``run_campaign``, ``verify``
-> ``verify`` / ``recheck``, ``inspect``, ``init``, ``regress`` -> ``run_suite``, ``sweep``), prints, and returns
an exit status (:data:`EXIT_STATUS`, shown by ``smcilc --help``): 0 success, 1 a failed verification or
regression check, 2 bad input, 3 the plant failed, 4 internal error, 130 / 143 / 129 stopped by SIGINT
(Ctrl-C) / SIGTERM / SIGHUP; it composes no layers itself.  :func:`main` maps exceptions to them and prints one
line, never a traceback (except the traceback of an internal error with ``--debug``).  CasADi, matplotlib and
Dask are imported by the API functions that need them, so ``smcilc fmus list`` or ``--help`` start quickly.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
import traceback
from pathlib import Path

from smcilc.cosim import api
from smcilc.cosim.checkpoint import DEFAULT_INTERVAL_S
from smcilc.cosim.errors import (
    EXIT_CHECK_FAILED,
    EXIT_HANGUP,
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PLANT,
    EXIT_TERMINATED,
    ClusterError,
    InputError,
    PlantError,
)
from smcilc.cosim.scenario import DEFAULT_MEMORY_LIMIT, DEFAULT_TRIAL_TIMEOUT, MIN_MEMORY_LIMIT
from smcilc.cosim.stop_signals import StopSignals, stop_on_signals
from smcilc.cosim.summary import format_table, terminal_width, use_colour, verify_summary
from smcilc.fmus.build import BuildError, build_fmu, default_fmu_dir, fmu_path, read_built
from smcilc.fmus.generate import FMI_VERSIONS, kinds_of
from smcilc.fmus.spec import SpecError, bundled_specs

EXIT_STATUS = f"""exit status:
  {EXIT_OK:<4} success
  {EXIT_CHECK_FAILED:<4} a verification or regression check failed, or a stale baseline (needs review)
  {EXIT_INPUT:<4} bad input: scenario, suite, baseline file, command line, FMU archive or model description,
       output folder
  {EXIT_PLANT:<4} the plant failed (FMI error status, non-finite output, crash, exit, timeout, memory limit), or a
       worker or the cluster (lost, unreachable, no workers, version skew)
  {EXIT_INTERNAL:<4} internal error: please report it (--debug shows the traceback)
  {EXIT_INTERRUPTED:<4} interrupted by Ctrl-C (SIGINT); the checkpoint of `run` stands: continue with --resume
  {EXIT_TERMINATED:<4} stopped by SIGTERM, handled like Ctrl-C
  {EXIT_HANGUP:<4} stopped by SIGHUP (the terminal closed), handled like Ctrl-C"""


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, found {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, found {value}")
    return value


def positive_float(text: str, low: float = 0.0) -> float:
    """argparse type: a finite number > ``low``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > {low:g}, found {text!r}") from None
    if not (low < value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > {low:g}, found {text}")
    return value


def memory_mb(text: str) -> float:
    """argparse type: a memory limit in MB, at least the worker's own footprint."""
    value = positive_float(text)
    if value < MIN_MEMORY_LIMIT:
        raise argparse.ArgumentTypeError(f"expected at least {MIN_MEMORY_LIMIT:g} MB, found {text}")
    return value


def _versions(choice: str) -> tuple[int, ...]:
    return FMI_VERSIONS if choice == "all" else (int(choice),)


def cmd_fmus_build(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_fmu_dir()
    for spec in bundled_specs():
        for version in _versions(args.fmi):
            for kind in kinds_of(spec):
                start = time.perf_counter()
                record = build_fmu(spec, version, out, force=args.force, kind=kind)
                print(f"{spec.name:<20} FMI {version}.0 {kind.upper()}  validated  "
                      f"{time.perf_counter() - start:6.2f} s  {record.path}")
    return 0


def cmd_fmus_list(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_fmu_dir()
    rows, missing = [], 0
    for spec in bundled_specs():
        for version in _versions(args.fmi):
            for kind in kinds_of(spec):
                path = fmu_path(spec, version, out, kind)
                record = read_built(path)
                if record is None:
                    missing += 1
                    rows.append([spec.name, f"{version}.0", kind.upper(), str(spec.nx),
                                 f"{spec.sample_time:g} {spec.time_unit}", "-", "not built", str(path)])
                else:
                    rows.append([spec.name, f"{version}.0", kind.upper(), str(record.nx),
                                 f"{record.sample_time:g} {spec.time_unit}", record.sha256[:16],
                                 "validated" if record.validated else "INVALID", record.path])
    print(format_table(["name", "FMI", "kind", "states", "sample time", "sha256", "status", "path"], rows))
    if missing:
        print(f"\n{missing} FMU(s) not built yet: run `smcilc fmus build`", file=sys.stderr)
    return 0


def cmd_fmus_example(args: argparse.Namespace) -> int:
    from smcilc.fmus.example import write_example

    path = write_example(args.out, force=args.force)
    print(f"{path}: the example plant of \"Bring your own FMU\" (README); its FMU: "
          f"pythonfmu build -f {path} -d build   (pip install pythonfmu)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from smcilc.cosim.scenario import folder_name
    from smcilc.cosim.summary import run_summary, summary_table

    overrides = {key: value for key, value in (("trials", args.trials), ("plant.trial_timeout", args.trial_timeout),
                                               ("plant.memory_limit", args.memory_limit)) if value is not None}
    scenario = api.load_scenario(args.scenario, overrides)
    out = Path(args.out) if args.out else Path("results") / folder_name(scenario.name)
    result = api.run_campaign(scenario, out=out, keep_signals=not args.metrics_only, resume=args.resume,
                              checkpoint_every=args.checkpoint_every, progress=not args.quiet,
                              in_process=args.in_process, force=args.force)
    print(summary_table([result]))
    print("\n" + run_summary(result))
    print(f"results: {out}/metrics.csv, {'signals.npz, ' if result.signals is not None else ''}manifest.json")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from smcilc.cosim.paper.reproduce import run_reproduction, write_summary
    from smcilc.cosim.summary import summary_table

    out = Path(args.out)
    start = time.perf_counter()
    rep = run_reproduction(out, progress=not args.quiet)
    from smcilc.reports.paper_figures import render_paper_figures

    figures = render_paper_figures(out)
    summary = write_summary(rep, figures)
    print(summary_table(rep.campaigns.values()))
    print()
    for claim in rep.claims:
        mark = claim["verdict"] if claim["reproduced"] else claim["verdict"].upper()
        print(f"{mark:<16}  {claim['figure']:<8} {claim['claim']}")
    print(f"\n{len(figures)} figures and {summary} written in {time.perf_counter() - start:.1f} s")
    return 0


def _growth(certificate) -> str:
    from smcilc.optim.growth import describe_growth

    return describe_growth(certificate.answers["transient_growth"], certificate.law.get("map_symbol", "M"))


def cmd_verify(args: argparse.Namespace) -> int:
    if args.recheck:
        return _recheck(args)
    if not args.scenario:
        raise InputError("verify needs a scenario (a TOML file or bundled name), or --recheck CERTIFICATE")
    from smcilc.cosim.scenario import folder_name

    scenario = api.load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("results") / folder_name(scenario.name) / "verification"
    certificate = api.verify(scenario, out=out, progress=not args.quiet, force=args.force)
    sys.stderr.flush()  # the progress bar (stderr) is closed; nothing of it runs into the summary
    print(verify_summary(certificate, scenario.name, out, _growth(certificate), terminal_width(),
                         use_colour(sys.stdout)))
    return 0 if certificate.passed else 1


def _recheck(args: argparse.Namespace) -> int:
    if args.scenario:
        raise InputError("give either a scenario or --recheck CERTIFICATE, not both")
    r = api.recheck(args.recheck)
    if r.problems:
        print("\n".join(f"TAMPERED: {p}" for p in r.problems))
        print(f"recheck of {args.recheck}: FAILED, the saved inputs are not the certified ones")
        return 1
    stored = {c.name: c for c in r.stored.checks}
    rows = [[c.name, stored[c.name].status if c.name in stored else "-", c.status] for c in r.recomputed.checks]
    print(format_table(["check", "stored", "recomputed"], rows, terminal_width()))
    for d in r.differences:
        print(f"NOT REPRODUCED: {d}")
    if r.differences:
        print(f"recheck of {args.recheck}: FAILED ({len(r.differences)} difference(s))")
        return 1
    print(f"recheck of {args.recheck}: every status and answer reproduced from the saved arrays "
          f"(passed = {str(r.recomputed.passed).lower()})")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from smcilc.cosim.fmi.inspect import format_inspection
    from smcilc.cosim.io import dumps

    info = api.inspect_fmu(args.fmu)
    print(dumps(info) if args.json else format_inspection(info))
    return 0


def cmd_init(args: argparse.Namespace) -> int:
    one = len(args.input) == len(args.output) == 1  # else a scenario with several channels
    scenario = api.init_scenario(args.fmu, args.input[0] if one else args.input,
                                 args.output[0] if one else args.output, disturbance=args.disturbance or None,
                                 out=args.out, kind=args.kind, allow_local_output=args.allow_local_output,
                                 force=args.force)
    for note in scenario.notes:
        print(f"note: {note}")
    print(f"wrote {args.out}: {scenario.kind.upper()}, step {scenario.step_size:g}, horizon {scenario.horizon}, "
          f"reference {scenario.reference}")
    print(f"next: smcilc run {args.out}   (then: smcilc verify {args.out})")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from smcilc.cosim.export import export

    done = export(args.result_dir, args.format, trial=args.trial, out=args.out, fmi_version=args.fmi)
    print("\n".join(done.lines))
    return 0


def _engine_options(args: argparse.Namespace) -> dict:
    return {"workers": args.workers or 0, "scheduler": args.scheduler, "retries": args.retries,
            "recycle_after": args.recycle_after, "progress": not args.quiet, "in_process": args.in_process,
            "cluster_wait": args.cluster_wait}


def cmd_regress(args: argparse.Namespace) -> int:
    from smcilc.cosim.regress.run import summary_table

    patterns = [p.strip() for p in args.cases.split(",") if p.strip()] if args.cases else None
    run = api.run_suite(args.suite, out=args.out, baseline=args.baseline, update_baseline=args.update_baseline,
                        cases=patterns, junit=args.junit, html=args.html, **_engine_options(args))
    print(summary_table(run))
    if args.update_baseline:
        written = run.record["baseline_rewritten"]
        which = "every case that ran" if args.update_baseline == "all" else "cases whose verdict was not pass"
        print(f"baseline: {len(written)} of {len(run.record['cases'])} case(s) rewritten ({which}) in "
              f"{run.record['baseline']}" + (": " + ", ".join(written) if written else "")
              + ("; review the change (git diff)" if written else ""))
    print(f"results: {run.out / 'regress.json'}\nJUnit:   {run.junit}\nHTML:    {run.html}")
    return run.exit_status


def cmd_sweep(args: argparse.Namespace) -> int:
    from smcilc.cosim.regress.sweep import sweep_table

    result = api.sweep(args.scenario, args.set, out=args.out, verify=args.verify, **_engine_options(args))
    print(sweep_table(result))
    print(f"results: {result.out / 'sweep.csv'}, curves.csv, sweep.json"
          + "".join(f"\nfigure:  {f}" for f in result.figures))
    return EXIT_PLANT if result.record["errors"] else 0


def cmd_bench(args: argparse.Namespace) -> int:
    from smcilc.cosim.bench import bench

    bench(quick=args.quick, scale=args.scale, json_path=args.json)
    return 0


def _engine_arguments(parser: argparse.ArgumentParser) -> None:
    from smcilc.cosim.regress.engine import CLUSTER_WAIT, RECYCLE_AFTER, RETRIES

    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="run on a local Dask cluster of N worker processes (default: serially in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://host:8786")
    parser.add_argument("--retries", type=int, default=RETRIES,
                        help=f"extra attempts when a worker dies, local cluster (default {RETRIES})")
    parser.add_argument("--recycle-after", type=int, default=RECYCLE_AFTER, metavar="N",
                        help=f"restart a worker after N cases, 0 never (default {RECYCLE_AFTER})")
    parser.add_argument("--cluster-wait", type=positive_float, default=CLUSTER_WAIT, metavar="SECONDS",
                        help=f"wait this long for a worker when none is left, and for a lost scheduler (3 reconnect "
                             f"attempts); then the cases not run are errors (default {CLUSTER_WAIT:g})")
    parser.add_argument("--in-process", action="store_true",
                        help="open each FMU in the process running its case, not in a worker process of its own "
                             "(debugging; a crashing FMU then takes that process with it)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Version(argparse.Action):
    """``--version``: the release and, from a checkout, the commit (git is asked only when the option is given)."""

    def __init__(self, option_strings, dest, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from smcilc.cosim.version import describe

        print(describe())
        parser.exit(0)


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (naming the option) instead of the whole usage block."""

    def error(self, message: str):
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="smcilc", description=(
        "FMU-in-the-loop iterative learning control: SMC-based ILC with a disturbance observer, "
        "co-simulated trial by trial through fmpy, with CasADi gain verification."),
        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=_Version, help="print the release and, from a git checkout, the commit "
                                                          "and whether tracked files are modified")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an internal error (may be given anywhere on the command line)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    fmus = sub.add_parser("fmus", help="build and list the bundled plant FMUs; write the example plant's source")
    fsub = fmus.add_subparsers(dest="fmus_command", metavar="ACTION", required=True)
    for name, func, help_text in (("build", cmd_fmus_build, "generate, compile and validate the plant FMUs"),
                                  ("list", cmd_fmus_list, "print a table of the built FMUs")):
        p = fsub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--fmi", choices=["2", "3", "all"], default="all", help="FMI version(s) (default: all)")
        p.add_argument("--out", metavar="DIR", help=f"FMU folder (default: $SMCILC_FMU_DIR or {default_fmu_dir()})")
        if name == "build":
            p.add_argument("--force", action="store_true", help="rebuild even when a cached FMU is up to date")
        p.set_defaults(func=func)
    example_help = "write Heater.py, the pythonfmu source of the README's Bring your own FMU example"
    example = fsub.add_parser("example", help=example_help, description=example_help + " (no clone needed).")
    example.add_argument("--out", metavar="DIR", default=".", help="folder to write it to (default: .)")
    example.add_argument("--force", action="store_true", help="replace a different Heater.py there")
    example.set_defaults(func=cmd_fmus_example)

    run = sub.add_parser("run", help="run one ILC campaign (a scenario) on its FMU",
                         description="Run a scenario trial by trial on its FMU and write metrics.csv, "
                                     "signals.npz and manifest.json.")
    run.add_argument("scenario", help="scenario TOML file, or the name of a bundled scenario "
                                      "(e.g. gantry_nominal_smc)")
    run.add_argument("--out", metavar="DIR", help="result folder (default: results/<scenario name>)")
    run.add_argument("--trials", type=positive_int, help="override the number of trials (>= 1)")
    run.add_argument("--metrics-only", action="store_true", help="keep only metrics (no signals.npz), "
                                                                 "for long campaigns")
    run.add_argument("--trial-timeout", type=positive_float, metavar="SECONDS",
                     help=f"kill the FMU's worker process when one trial takes longer (default: [plant] "
                          f"trial_timeout, else {DEFAULT_TRIAL_TIMEOUT:g})")
    run.add_argument("--memory-limit", type=memory_mb, metavar="MB",
                     help=f"kill the FMU's worker process when its resident memory exceeds this (default: "
                          f"[plant] memory_limit, else {DEFAULT_MEMORY_LIMIT:g})")
    run.add_argument("--resume", action="store_true",
                     help="continue the campaign checkpointed in --out (after Ctrl-C, a kill or a plant failure "
                          "that was fixed); the final files equal those of an uninterrupted run")
    run.add_argument("--checkpoint-every", type=positive_float, metavar="SECONDS", default=DEFAULT_INTERVAL_S,
                     help=f"least time between two checkpoints (default: {DEFAULT_INTERVAL_S:g})")
    run.add_argument("--force", action="store_true",
                     help="overwrite files in --out that the new result set must write but no smcilc manifest "
                          "lists (the user's metrics.csv, a checkpoint/ folder...), and replace the set of "
                          "another command (verify) there as a whole")
    run.add_argument("--in-process", action="store_true",
                     help="run the FMU in this process (debugging, benchmark floor): no isolation, "
                          "timeout or memory limit")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    rep = sub.add_parser("reproduce", help="rerun both paper examples: figures 1-10 and summary.md",
                         description="Rerun the paper's examples on the bundled FMUs and write PNG figures "
                                     "equivalent to Figs. 1-10 and summary.md.")
    rep.add_argument("--out", metavar="DIR", default="results/reproduce", help="output folder "
                                                                                 "(default: results/reproduce)")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=cmd_reproduce)

    ver = sub.add_parser("verify", help="certify a scenario's law and campaign: certificate.json and report.html",
                         description="Co-simulate the scenario, then certify the law that ran (every law, from its "
                                     "trial map M): optimal (gamma-laws: closed form (32) vs CasADi/ipopt for the law "
                                     "that runs), converges (rho(M) < 1; Theorem 1 for the gamma-laws), monotone "
                                     "(||M||_2 < 1), learns (the campaign reached [verify] tolerance, default 1e-3 of "
                                     "its initial RMS, and never exceeded growth_bound, default 10 x), well-posed "
                                     "design, co-simulation consistent (every trial follows H and the law), the "
                                     "paper's conditions as printed. Exit 0 if every required answer is yes (default: "
                                     "optimal (gamma-laws), converges, learns, well_posed, cosim_consistent; set "
                                     "[verify] require = [...] in the scenario) and the campaign did not end above its "
                                     "initial RMS, 1 otherwise, 2 for bad input. --recheck recomputes a saved "
                                     "certificate without the FMU.")
    ver.add_argument("scenario", nargs="?", help="scenario TOML file or bundled scenario name")
    ver.add_argument("--recheck", metavar="CERTIFICATE", help="recompute DIR/certificate.json from DIR/arrays.npz "
                                                               "(sha256 verified); exit 0 only if every status "
                                                               "and answer is reproduced")
    ver.add_argument("--out", metavar="DIR", help="output folder (default: results/<scenario>/verification)")
    ver.add_argument("--force", action="store_true",
                     help="overwrite files in --out that the verification writes but no smcilc manifest lists, "
                          "and replace the set of another command (run) there as a whole")
    ver.add_argument("--quiet", action="store_true", help="no progress bar")
    ver.set_defaults(func=cmd_verify)

    ins = sub.add_parser("inspect", help="show what an FMU offers: kinds, capabilities, variables, dependencies",
                         description="Read an FMU's model description (no binary is loaded): FMI version, kinds, "
                                     "generation tool, capability flags, default experiment, variables, output "
                                     "dependencies (direct feedthrough marked) and which variables can serve as "
                                     "control input, disturbance and output.")
    ins.add_argument("fmu", help="the .fmu file")
    ins.add_argument("--json", action="store_true", help="print the same as JSON")
    ins.set_defaults(func=cmd_inspect)

    ini = sub.add_parser("init", help="write a commented starting scenario for an FMU",
                         description="Check the variables, probe the FMU with two short trials and write a "
                                     "runnable scenario (step size, horizon, a reference of sensible size, P-type "
                                     "ILC with gamma = auto) to edit.")
    ini.add_argument("fmu", help="the .fmu file")
    ini.add_argument("--input", required=True, action="append",
                     help="control input variable (FMI 3 array element as u[1]); repeat it for several inputs")
    ini.add_argument("--output", required=True, action="append",
                     help="output variable; repeat it for several outputs (then one reference per output)")
    ini.add_argument("--disturbance", default="", help="disturbance input variable (default: none)")
    ini.add_argument("--kind", choices=["cs", "me"], help="co-simulation or model exchange (default: cs if the FMU "
                                                          "has it)")
    ini.add_argument("--allow-local-output", action="store_true", help="accept a local variable as the output")
    ini.add_argument("--out", default="scenario.toml", help="scenario file to write (default: scenario.toml)")
    ini.add_argument("--force", action="store_true", help="overwrite an existing file")
    ini.set_defaults(func=cmd_init)

    exp = sub.add_parser("export", help="export a campaign's learned input: Modelica table, .mat, CSV or an FMU",
                         description="Write the learned input of one trial (default: the last) of a result folder "
                                     "with its time axis t0 + t h and the plant's sample time, held between samples "
                                     "(zero-order hold): modelica = CombiTimeTable text file (and the Modelica line "
                                     "that loads it), mat = MATLAB v4 file CombiTimeTable reads, csv = time and value "
                                     "columns, fmu = a feedforward FMU (co-simulation) whose output plays it.")
    exp.add_argument("result_dir", metavar="RESULT_DIR", help="a result folder written by smcilc run --out")
    exp.add_argument("--format", required=True, choices=["modelica", "mat", "csv", "fmu"], help="what to write")
    exp.add_argument("--trial", type=int, metavar="K", help="the trial whose input is exported (default: the last)")
    exp.add_argument("--out", metavar="FILE", help="file to write (default: RESULT_DIR/feedforward.txt|.mat|.csv|.fmu)")
    exp.add_argument("--fmi", type=int, choices=[2, 3], help="FMI version of the FMU (default: the plant's)")
    exp.set_defaults(func=cmd_export)

    reg = sub.add_parser("regress", help="run a regression suite against its baseline: JUnit XML, HTML, exit 0/1/2/3",
                         description="Run every case of a suite (campaign, and verification where asked), compare "
                                     "with the baseline (RMS tube, learned input, gains, trials to 10 % / 1 %, "
                                     "certificate statuses, plant fingerprint) and the case's expectations. Exit 0 "
                                     "all pass, 1 a case failed or its baseline is stale (review), 2 bad suite, "
                                     "baseline file or option, 3 a case is an error (plant, worker, cluster, "
                                     "version skew).")
    reg.add_argument("suite", help="suite TOML file, or the name of a bundled suite (nightly, paper)")
    reg.add_argument("--baseline", metavar="DIR", help="baseline folder (default: the suite's, beside the suite file)")
    reg.add_argument("--update-baseline", nargs="?", const="changed", choices=("changed", "all"), metavar="all",
                     help="rewrite the baseline of the cases whose verdict is not pass (fail, stale, new); "
                          "--update-baseline=all rewrites every case that ran; never a baseline inside an "
                          "installed package unless --baseline DIR is given")
    reg.add_argument("--junit", metavar="FILE", help="JUnit XML file (default: OUT/junit.xml)")
    reg.add_argument("--html", metavar="DIR", help="folder of the HTML summary index.html (default: OUT)")
    reg.add_argument("--out", metavar="DIR", help="result folder: regress.json, cases/, timing.json, history.jsonl "
                                                  "(default: results/regress/<suite>)")
    reg.add_argument("--cases", metavar="PATTERN", help="run only the cases matching these comma-separated globs")
    _engine_arguments(reg)
    reg.set_defaults(func=cmd_regress)

    swp = sub.add_parser("sweep", help="grid / Monte Carlo over scenario keys: sweep.csv and robustness figures",
                         description="Run a scenario at every point of a grid over scenario keys (Cartesian product "
                                     "of the --set options) on the regression engine. VALUES: lo:hi:n (n points, "
                                     "linear), lo:hi:n:log (geometric), a..b (integers), v1,v2,... or one value. "
                                     "Keys seed / *.seed are the Monte Carlo dimension (bands in the figures). "
                                     "Exit 0, or 3 if a point's plant failed (diverging campaigns are results).")
    swp.add_argument("scenario", help="scenario TOML file or bundled scenario name")
    swp.add_argument("--set", action="append", required=True, metavar="KEY=VALUES",
                     help="a scenario key and its values, e.g. law.gamma=100:2000:20 or seed=1..50 (repeatable)")
    swp.add_argument("--verify", action="store_true", help="also verify each point's gains (certificate column)")
    swp.add_argument("--out", metavar="DIR", help="output folder (default: results/sweep/<scenario>)")
    _engine_arguments(swp)
    swp.set_defaults(func=cmd_sweep)

    bench = sub.add_parser("bench", help="benchmark trial throughput against the raw FMI call floor",
                           description="Measure, side by side, a bare C loop, a raw ctypes loop, our trial "
                                       "runner (native and ctypes loops), fmpy.simulate_fmu per trial and the "
                                       "lifted model; whole campaigns of every law; scaling slopes; --scale for "
                                       "long trials. See benchmarks/README.md.")
    bench_mode = bench.add_mutually_exclusive_group()
    bench_mode.add_argument("--quick", action="store_true", help="fewer rounds and sizes (within a minute)")
    bench_mode.add_argument("--scale", action="store_true", help="long trials: per-step cost of the native and "
                            "ctypes loops and the bare C loop at N = 20000, campaigns at N = 1e3, 1e4, 1e5 in fresh "
                            "processes, fitted exponent, peak memory (about a minute)")
    bench.add_argument("--json", metavar="PATH", help="also save every measured number as JSON")
    bench.set_defaults(func=cmd_bench)
    return parser


def _os_error(exc: OSError) -> str:
    names = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
    return f"{names}: {exc.strerror or exc}" if names else str(exc)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (see :data:`EXIT_STATUS`).

    Bad input prints one line naming the file, key or variable (2); a plant failure one line naming
    the cause, trial and sample (3); Ctrl-C, SIGTERM and SIGHUP one line each (130, 143, 129; all handled
    like Ctrl-C: :mod:`smcilc.cosim.stop_signals`); anything else is an internal error (4), with its
    traceback only under ``--debug``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args([a for a in argv if a != "--debug"])
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed by argparse)
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    with stop_on_signals() as stop:
        try:
            return _run(args, debug, stop)
        except KeyboardInterrupt:  # a signal just as the command ended
            return stop.exit_status


def _say(line: str) -> None:
    """One line on stderr (which may be gone: SIGHUP after the terminal closed)."""
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr)


def _run(args: argparse.Namespace, debug: bool, stop: StopSignals) -> int:
    try:
        return args.func(args)
    except KeyboardInterrupt as exc:
        by = "" if stop.received in (None, signal.SIGINT) else f" by {stop.name}"
        _say(f"smcilc: interrupted{by}{': ' + str(exc) if str(exc) else ''}")
        return stop.exit_status
    except (InputError, SpecError, BuildError) as exc:
        print(f"smcilc: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except PlantError as exc:
        print(f"smcilc: plant failed: {exc}", file=sys.stderr)
        return EXIT_PLANT
    except ClusterError as exc:
        print(f"smcilc: cluster failed: {exc}", file=sys.stderr)
        return EXIT_PLANT
    except OSError as exc:
        print(f"smcilc: error: {_os_error(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:  # noqa: BLE001 - the one place that turns a bug into exit status 4
        if debug:
            traceback.print_exc()
        print(f"smcilc: internal error ({type(exc).__name__}: {exc}); please report it with the command line"
              + ("" if debug else "; rerun with --debug for the traceback"), file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
