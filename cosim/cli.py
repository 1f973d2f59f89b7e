"""Command-line interface: ``smcilc SUBCOMMAND ...``.

Every subcommand returns an exit status: 0 success, 1 a failed verification
or regression, 2 bad input (a message naming the file, key or variable is
printed, never a traceback).  Subcommands that need CasADi or matplotlib
import them lazily, so the ILC master itself stays free of both.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cosim.summary import format_table
from fmus.build import BuildError, build_fmu, default_fmu_dir, fmu_path, read_built
from fmus.generate import FMI_VERSIONS
from fmus.spec import SpecError, bundled_specs


def _versions(choice: str) -> tuple[int, ...]:
    return FMI_VERSIONS if choice == "all" else (int(choice),)


def cmd_fmus_build(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_fmu_dir()
    for spec in bundled_specs():
        for version in _versions(args.fmi):
            start = time.perf_counter()
            record = build_fmu(spec, version, out, force=args.force)
            print(f"{spec.name:<20} FMI {version}.0  validated  {time.perf_counter() - start:6.2f} s  {record.path}")
    return 0


def cmd_fmus_list(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_fmu_dir()
    rows, missing = [], 0
    for spec in bundled_specs():
        for version in _versions(args.fmi):
            path = fmu_path(spec, version, out)
            record = read_built(path)
            if record is None:
                missing += 1
                rows.append([spec.name, f"{version}.0", str(spec.nx), f"{spec.sample_time:g} {spec.time_unit}",
                             "-", "not built", str(path)])
            else:
                rows.append([spec.name, f"{version}.0", str(record.nx), f"{record.sample_time:g} {spec.time_unit}",
                             record.sha256[:16], "validated" if record.validated else "INVALID", record.path])
    print(format_table(["name", "FMI", "states", "sample time", "sha256", "status", "path"], rows))
    if missing:
        print(f"\n{missing} FMU(s) not built yet: run `smcilc fmus build`", file=sys.stderr)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from cosim.campaign import run_campaign, write_results
    from cosim.scenario import load_scenario, resolve_scenario
    from cosim.summary import run_summary, summary_table

    scenario = load_scenario(resolve_scenario(args.scenario))
    if args.trials is not None:
        scenario = scenario.replace(trials=args.trials)
    out = Path(args.out) if args.out else Path("results") / scenario.name
    result = run_campaign(scenario, progress=not args.quiet, keep_signals=not args.metrics_only)
    write_results(result, out)
    print(summary_table([result]))
    print("\n" + run_summary(result))
    print(f"results: {out}/metrics.csv, {'signals.npz, ' if result.signals is not None else ''}manifest.json")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from cosim.paper.reproduce import run_reproduction, write_summary
    from cosim.summary import summary_table

    out = Path(args.out)
    start = time.perf_counter()
    rep = run_reproduction(out, progress=not args.quiet)
    from reports.paper_figures import render_paper_figures

    figures = render_paper_figures(out)
    summary = write_summary(rep, figures)
    print(summary_table(rep.campaigns.values()))
    print()
    for claim in rep.claims:
        mark = "reproduced    " if claim["reproduced"] else "NOT reproduced"
        print(f"{mark}  {claim['figure']:<8} {claim['claim']}")
    print(f"\n{len(figures)} figures and {summary} written in {time.perf_counter() - start:.1f} s")
    return 0


def _answer_rows(certificate) -> list[list[str]]:
    rows = []
    for name, a in certificate.answers.items():
        if name == "transient_growth":
            continue
        mark = "required" if name in certificate.required else ""
        rows.append([name, a["answer"], mark, a["detail"]])
    return rows


def _growth_line(certificate) -> str:
    g = certificate.answers["transient_growth"]
    if g.get("trial") is None:
        return ("transient growth: unbounded (the learning diverges)" if g["factor"] == float("inf")
                else "transient growth: not applicable")
    return (f"transient growth: max_k ||(I - gamma H)^k||_2 = {g['factor']:.4g} at trial {g['trial']}"
            + (" (lower bound)" if g.get("lower_bound") else ""))


def cmd_verify(args: argparse.Namespace) -> int:
    # casadi and matplotlib are needed here only: imported lazily so the ILC master stays free of them
    if args.recheck:
        return _recheck(args)
    if not args.scenario:
        raise ValueError("verify needs a scenario (a TOML file or bundled name), or --recheck CERTIFICATE")
    from cosim.campaign import run_campaign
    from cosim.scenario import load_scenario, resolve_scenario
    from cosim.verification import check_verifiable, verification_data
    from optim import VerificationData, verify
    from reports.verification_report import render_report, write_report

    path = resolve_scenario(args.scenario)
    scenario = load_scenario(path)
    check_verifiable(scenario, path)
    out = Path(args.out) if args.out else Path("results") / scenario.name / "verification"
    result = run_campaign(scenario, progress=not args.quiet)
    kwargs, theta_note = verification_data(result, path)
    data = VerificationData(**kwargs)
    certificate = verify(data, scenario.verify.require)
    html = render_report(certificate, data, title=f"Gain verification: {scenario.name}", theta_note=theta_note)
    cert_path = certificate.save(out, data)
    write_report(out / "report.html", html)
    rows = [[c.name, c.equation, c.status + ("" if c.decided else " (undecided)"), c.detail]
            for c in certificate.checks]
    print(format_table(["check", "eq.", "status", "detail"], rows))
    print()
    print(format_table(["answer", "", "", "decided by"], _answer_rows(certificate)))
    print(_growth_line(certificate))
    verdict = "PASS" if certificate.passed else "FAIL (" + "; ".join(certificate.failures()) + ")"
    print(f"\n{scenario.name}: gamma = {data.gamma:.6g}" + ("" if data.l is None else f", l = {data.l:.6g}")
          + f"; required {', '.join(certificate.required)}: {verdict}")
    print(f"certificate: {cert_path} (arrays: {out / 'arrays.npz'})\nreport:      {out / 'report.html'}")
    return 0 if certificate.passed else 1


def _recheck(args: argparse.Namespace) -> int:
    from optim import recheck

    if args.scenario:
        raise ValueError("give either a scenario or --recheck CERTIFICATE, not both")
    r = recheck(args.recheck)
    if r.problems:
        print("\n".join(f"TAMPERED: {p}" for p in r.problems))
        print(f"recheck of {args.recheck}: FAILED, the saved inputs are not the certified ones")
        return 1
    stored = {c.name: c for c in r.stored.checks}
    rows = [[c.name, stored[c.name].status if c.name in stored else "-", c.status] for c in r.recomputed.checks]
    print(format_table(["check", "stored", "recomputed"], rows))
    for d in r.differences:
        print(f"NOT REPRODUCED: {d}")
    if r.differences:
        print(f"recheck of {args.recheck}: FAILED ({len(r.differences)} difference(s))")
        return 1
    print(f"recheck of {args.recheck}: every status and answer reproduced from the saved arrays "
          f"(passed = {str(r.recomputed.passed).lower()})")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from cosim.bench import main as bench_main

    return bench_main((["--quick"] if args.quick else []) + (["--json", args.json] if args.json else []))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="smcilc", description=(
        "FMU-in-the-loop iterative learning control: SMC-based ILC with a disturbance observer, "
        "co-simulated trial by trial through fmpy, with CasADi gain verification."))
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    fmus = sub.add_parser("fmus", help="build and list the bundled plant FMUs")
    fsub = fmus.add_subparsers(dest="fmus_command", metavar="ACTION", required=True)
    for name, func, help_text in (("build", cmd_fmus_build, "generate, compile and validate the plant FMUs"),
                                  ("list", cmd_fmus_list, "print a table of the built FMUs")):
        p = fsub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--fmi", choices=["2", "3", "all"], default="all", help="FMI version(s) (default: all)")
        p.add_argument("--out", metavar="DIR", help=f"FMU folder (default: $SMCILC_FMU_DIR or {default_fmu_dir()})")
        if name == "build":
            p.add_argument("--force", action="store_true", help="rebuild even when a cached FMU is up to date")
        p.set_defaults(func=func)

    run = sub.add_parser("run", help="run one ILC campaign (a scenario) on its FMU",
                         description="Run a scenario trial by trial on its FMU and write metrics.csv, "
                                     "signals.npz and manifest.json.")
    run.add_argument("scenario", help="scenario TOML file, or the name of a bundled scenario "
                                      "(e.g. gantry_nominal_smc)")
    run.add_argument("--out", metavar="DIR", help="result folder (default: results/<scenario name>)")
    run.add_argument("--trials", type=int, help="override the number of trials")
    run.add_argument("--metrics-only", action="store_true", help="keep only metrics (no signals.npz), "
                                                                 "for long campaigns")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    rep = sub.add_parser("reproduce", help="rerun both paper examples: figures 1-10 and summary.md",
                         description="Rerun the paper's examples on the bundled FMUs and write PNG figures "
                                     "equivalent to Figs. 1-10 and summary.md.")
    rep.add_argument("--out", metavar="DIR", default="results/reproduce", help="output folder "
                                                                                 "(default: results/reproduce)")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=cmd_reproduce)

    ver = sub.add_parser("verify", help="verify a scenario's gains with CasADi: certificate.json and report.html",
                         description="Co-simulate the scenario, then check its gains: optimal (closed form (32) "
                                     "vs CasADi/ipopt), converges (Theorem 1, diagonal vs matrix powers), "
                                     "monotone (||I - gamma H|| < 1), well-posed design, co-simulation consistent "
                                     "(predicted vs co-simulated error), the paper's conditions as printed. Exit 0 "
                                     "if every required answer is yes (default: optimal, converges, well_posed, "
                                     "cosim_consistent; set [verify] require = [...] in the scenario), 1 otherwise, "
                                     "2 for bad input. --recheck recomputes a saved certificate without the FMU.")
    ver.add_argument("scenario", nargs="?", help="scenario TOML file or bundled scenario name")
    ver.add_argument("--recheck", metavar="CERTIFICATE", help="recompute DIR/certificate.json from DIR/arrays.npz "
                                                               "(sha256 verified); exit 0 only if every status "
                                                               "and answer is reproduced")
    ver.add_argument("--out", metavar="DIR", help="output folder (default: results/<scenario>/verification)")
    ver.add_argument("--quiet", action="store_true", help="no progress bar")
    ver.set_defaults(func=cmd_verify)

    bench = sub.add_parser("bench", help="benchmark trial throughput against the raw FMI call floor",
                           description="Measure, side by side, a raw ctypes loop, our trial runner, "
                                       "fmpy.simulate_fmu per trial and the numpy lifted model; whole campaigns "
                                       "of every law; scaling slopes. See benchmarks/README.md.")
    bench.add_argument("--quick", action="store_true", help="fewer rounds and sizes (within a minute)")
    bench.add_argument("--json", metavar="PATH", help="also save every measured number as JSON")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (SpecError, BuildError, ValueError, KeyError, OSError, RuntimeError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"smcilc: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
