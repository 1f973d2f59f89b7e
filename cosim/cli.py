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

from fmus.build import BuildError, build_fmu, default_fmu_dir, fmu_path, read_built
from fmus.generate import FMI_VERSIONS
from fmus.spec import SpecError, bundled_specs


def _versions(choice: str) -> tuple[int, ...]:
    return FMI_VERSIONS if choice == "all" else (int(choice),)


def format_table(header: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with left-aligned columns."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (SpecError, BuildError, ValueError, KeyError, OSError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"smcilc: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
