"""Write the generated pages of docs/ from the code: the CLI reference and the scenario keys.

``make docs`` (or ``python docs/generate.py``) rewrites them; ``python docs/generate.py --check`` exits 1 and names
the pages that differ from what the code gives (``tests/test_docs.py`` fails the same way).  The pages are built
from the argparse parser (:func:`smcilc.cosim.cli.build_parser`) and the scenario loader's key table
(:data:`smcilc.cosim.scenario.SCENARIO_KEYS`) only, with machine-dependent defaults (the FMU cache) written as
the rule that decides them, so every machine and Python version writes the same bytes.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

DOCS = Path(__file__).resolve().parent
REGENERATE = "make docs  (or: .venv/bin/python docs/generate.py)"
HEADER = ("<!-- Generated from the code by `make docs` (docs/generate.py); do not edit by hand: "
          "change the code and run `make docs`. -->\n\n")


@contextmanager
def _neutral_environment() -> Iterator[None]:
    """Defaults that depend on the machine (the FMU cache folder) shown as the rule, not this machine's path."""
    saved = {k: os.environ.get(k) for k in ("SMCILC_FMU_DIR", "XDG_CACHE_HOME")}
    os.environ.pop("SMCILC_FMU_DIR", None)
    os.environ["XDG_CACHE_HOME"] = "~/.cache"  # written as the default of every machine without XDG_CACHE_HOME
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _is_toml_value(text: str) -> bool:
    """Whether a default is written as a TOML value (shown as code) rather than described in words."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        tomllib.loads(f"x = {text}")
    except tomllib.TOMLDecodeError:
        return False
    return True


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _expanded_help(action: argparse.Action, prog: str) -> str:
    text = action.help or ""
    if "%" in text:  # argparse formats help strings with the action's attributes
        params = {k: v for k, v in vars(action).items() if v is not argparse.SUPPRESS}
        params["prog"] = prog
        if params.get("choices") is not None:
            params["choices"] = ", ".join(str(c) for c in params["choices"])
        text = text % params
    return text


def _value(action: argparse.Action) -> str:
    """What an option takes: its metavar, its choices, or nothing for a flag."""
    if action.nargs == 0 or not action.option_strings:  # a flag, or a positional (its name says it)
        return ""
    if action.choices is not None and action.metavar is None:
        return " \\| ".join(f"`{c}`" for c in action.choices)
    return f"`{action.metavar or action.dest.upper()}`"


def _usage_part(action: argparse.Action) -> str:
    if not action.option_strings:
        name = action.metavar or action.dest.upper()
        return f"[{name}]" if action.nargs == "?" else name
    option = action.option_strings[-1]
    if action.nargs != 0:
        if action.choices is not None and action.metavar is None:
            option += " " + "|".join(str(c) for c in action.choices)
        else:
            option += " " + (action.metavar or action.dest.upper())
    return option


def _usage(prog: str, parser: argparse.ArgumentParser) -> str:
    """One usage line: positionals, then options (mutually exclusive ones as ``[a | b]``), optional ones bracketed."""
    groups = {id(a): g for g in parser._mutually_exclusive_groups for a in g._group_actions}
    parts, seen = [], set()
    actions = [a for a in parser._actions if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)
               and not isinstance(a, argparse._SubParsersAction)]
    for action in [a for a in actions if not a.option_strings] + [a for a in actions if a.option_strings]:
        group = groups.get(id(action))
        if group is not None:
            if id(group) in seen:
                continue
            seen.add(id(group))
            inner = " | ".join(_usage_part(a) for a in group._group_actions)
            parts.append(f"({inner})" if group.required else f"[{inner}]")
        elif action.option_strings and not action.required:
            parts.append(f"[{_usage_part(action)}]")
        else:
            parts.append(_usage_part(action))
    return " ".join([prog, *parts])


def _subcommands(parser: argparse.ArgumentParser) -> tuple[dict[str, argparse.ArgumentParser], dict[str, str]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return dict(action.choices), helps
    return {}, {}


def _command_section(prog: str, parser: argparse.ArgumentParser, summary: str, level: int) -> list[str]:
    lines = [f"{'#' * level} `{prog}`", ""]
    text = parser.description or summary
    if text:
        lines += [" ".join(text.split()), ""]
    lines += ["```", _usage(prog, parser), "```", ""]
    rows = [a for a in parser._actions if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)
            and not isinstance(a, argparse._SubParsersAction)]
    if rows:
        lines += ["| argument | value | what |", "|---|---|---|"]
        for action in rows:
            name = ", ".join(f"`{o}`" for o in action.option_strings) or f"`{action.metavar or action.dest.upper()}`"
            what = _expanded_help(action, prog) + (" (required)" if action.option_strings and action.required else "")
            lines.append(f"| {name} | {_value(action)} | {_cell(what)} |")
        lines.append("")
    commands, helps = _subcommands(parser)
    for name, sub in commands.items():
        lines += _command_section(f"{prog} {name}", sub, helps.get(name, ""), level + 1)
    return lines


def cli_reference() -> str:
    """``docs/cli.md``: every command, its usage line and its options, from the argparse parser."""
    from smcilc.cosim.cli import build_parser

    with _neutral_environment():
        parser = build_parser()
    commands, helps = _subcommands(parser)
    lines = [HEADER + "# Command-line reference", "",
             "Every command of `smcilc`, its options and what they do, as `smcilc COMMAND --help` prints them. "
             "`--debug` may be given anywhere on the command line.", ""]
    lines += ["| command | what it does |", "|---|---|"]
    for name, sub in commands.items():
        sub_commands, sub_helps = _subcommands(sub)
        for full, text in ([(f"{name} {s}", sub_helps[s]) for s in sub_commands] or [(name, helps[name])]):
            anchor = f"smcilc-{full}".replace(" ", "-")
            lines.append(f"| [`smcilc {full}`](#{anchor}) | {_cell(text)} |")
    lines += ["", "## Exit status", "", "```", parser.epilog.strip(), "```", ""]
    lines += ["## Global options", "", "```", _usage("smcilc", parser) + " COMMAND ...", "```", ""]
    lines += ["| argument | value | what |", "|---|---|---|"]
    for action in parser._actions:
        if action.option_strings and not isinstance(action, argparse._HelpAction):
            lines.append(f"| {', '.join(f'`{o}`' for o in action.option_strings)} | {_value(action)} | "
                         f"{_cell(_expanded_help(action, 'smcilc'))} |")
    lines.append("")
    for name, sub in commands.items():
        lines += _command_section(f"smcilc {name}", sub, helps[name], 2)
    return "\n".join(lines).rstrip() + "\n"


def scenario_keys() -> str:
    """``docs/scenario-keys.md``: every key the scenario loader accepts, from its key table."""
    from smcilc.cosim.scenario import SCENARIO_KEYS, SCENARIO_SECTIONS

    lines = [HEADER + "# Scenario keys", "",
             "Every key of a scenario file (TOML), from the loader's own table "
             "(`smcilc.cosim.scenario.SCENARIO_KEYS`): a key not listed here is refused with one line naming it "
             "(exit 2). Suites' `set` and `smcilc sweep --set` name the same keys as `KEY`, `SECTION.KEY` or "
             "`SECTION.KEY.NAME` (inside a table-valued key: `plant.start_values.x0[1]`). How the keys work "
             "together: [scenarios.md](scenarios.md).", ""]
    for section in SCENARIO_SECTIONS:
        lines += [f"## {'[' + section + ']' if section else 'Top level'}", "",
                  "| key | value | default | what |", "|---|---|---|---|"]
        for key in (k for k in SCENARIO_KEYS if k.section == section):
            default = f"`{key.default}`" if _is_toml_value(key.default) else key.default
            lines.append(f"| `{key.name}` | {_cell(key.value)} | {_cell(default)} | {_cell(key.meaning)} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


PAGES: dict[str, Callable[[], str]] = {"cli.md": cli_reference, "scenario-keys.md": scenario_keys}


def stale_pages(docs: Path = DOCS) -> list[str]:
    """The generated pages whose file differs from what the code gives now."""
    return [name for name, render in PAGES.items()
            if not (docs / name).is_file() or (docs / name).read_text(encoding="utf-8") != render()]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args == ["--check"]:
        stale = stale_pages()
        for name in stale:
            print(f"docs/{name} is out of date with the code; regenerate with: {REGENERATE}", file=sys.stderr)
        return 1 if stale else 0
    if args:
        print("usage: python docs/generate.py [--check]", file=sys.stderr)
        return 2
    for name, render in PAGES.items():
        (DOCS / name).write_text(render(), encoding="utf-8")
        print(f"wrote docs/{name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
