"""docs/: the generated pages match the code, the links between pages resolve, the scenario key table is the loader's.

The CLI reference (docs/cli.md) and the scenario keys (docs/scenario-keys.md) are written by ``make docs``
(docs/generate.py) from the argparse parser and the scenario loader's key table; a new option or key fails here
until the pages are regenerated.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from smcilc.cosim.scenario import SCENARIO_KEYS, ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _generator():
    spec = importlib.util.spec_from_file_location("docs_generate", DOCS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


generate = _generator()


@pytest.mark.parametrize("page", sorted(generate.PAGES))
def test_generated_page_matches_the_code(page):
    written = (DOCS / page).read_text(encoding="utf-8")
    assert written == generate.PAGES[page](), (
        f"docs/{page} is out of date with the code (a CLI option or scenario key changed); regenerate it with "
        f"`{generate.REGENERATE}` and commit the result")


def test_check_mode_names_a_stale_page_and_fails(tmp_path):
    for name, render in generate.PAGES.items():
        (tmp_path / name).write_text(render(), encoding="utf-8")
    assert generate.stale_pages(tmp_path) == []
    (tmp_path / "cli.md").write_text(generate.cli_reference().replace("--metrics-only", "--metrics"), encoding="utf-8")
    (tmp_path / "scenario-keys.md").unlink()
    assert generate.stale_pages(tmp_path) == ["cli.md", "scenario-keys.md"]
    done = subprocess.run([sys.executable, str(DOCS / "generate.py"), "--check"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr  # the repository's own pages are current


def test_the_cli_reference_lists_every_option_of_every_command():
    from smcilc.cosim.cli import build_parser

    text = (DOCS / "cli.md").read_text(encoding="utf-8")
    parser = build_parser()
    commands, _ = generate._subcommands(parser)
    for name, sub in commands.items():
        inner, _ = generate._subcommands(sub)
        for full, command in [(f"{name} {s}", p) for s, p in inner.items()] or [(name, sub)]:
            section = text.split(f"`smcilc {full}`\n", 1)[1].split("\n#", 1)[0]
            for action in command._actions:
                for option in action.option_strings:
                    if option not in ("-h", "--help"):
                        assert f"`{option}`" in section, (full, option)


def test_the_scenario_keys_are_the_loaders(tmp_path):
    """Every key of the table is accepted where the table puts it, and a key the table lacks is refused."""
    text = (DOCS / "scenario-keys.md").read_text(encoding="utf-8")
    for key in SCENARIO_KEYS:
        heading = f"## [{key.section}]" if key.section else "## Top level"
        assert f"| `{key.name}` |" in text.split(heading, 1)[1].split("\n## ", 1)[0], (key.section, key.name)
    base = ('trials = 1\nhorizon = 3\n[plant]\nbundled = "injection_molding"\n[reference]\nkind = "paper_injection"\n'
            '[law]\nkind = "p"\n')
    path = tmp_path / "s.toml"
    path.write_text(base)
    load_scenario(path)
    for section in ("", "plant", "law"):
        with pytest.raises(ScenarioError, match=re.escape(f"'{section + '.' if section else ''}undocumented'")):
            load_scenario(path, {f"{section + '.' if section else ''}undocumented": 1})


LINK = re.compile(r"\]\(([^)#\s]*)(?:#([^)\s]*))?\)")


def anchors(page: Path) -> set[str]:
    """The heading anchors of a Markdown page, as GitHub makes them (lower case, punctuation dropped, - for blanks)."""
    text = re.sub(r"(?ms)^```.*?^```", "", page.read_text(encoding="utf-8"))
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-")
            for h in re.findall(r"(?m)^#+ (.*)$", text)}


def broken_links(pages: list[Path]) -> list[str]:
    """Links of the pages to files that do not exist, or to headings the page linked to does not have."""
    broken = []
    for page in pages:
        for target, anchor in LINK.findall(page.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            path = (page.parent / target) if target else page
            if not path.exists():
                broken.append(f"{page.name} -> {target}")
            elif anchor and path.suffix == ".md" and anchor not in anchors(path):
                broken.append(f"{page.name} -> {target}#{anchor}")
    return broken


def test_links_between_the_pages_resolve():
    pages = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
    assert len(pages) > 5
    assert broken_links(pages) == []


def test_a_broken_link_or_anchor_is_found(tmp_path):
    (tmp_path / "a.md").write_text("# A page\n\n## Long trials (`smcilc bench --scale`)\n\n```\n# not a heading\n```\n"
                                   "[ok](#a-page) [ok](b.md#b) [gone](c.md) [no heading](b.md#not-a-heading) "
                                   "[code](#not-a-heading)\n")
    (tmp_path / "b.md").write_text("# B\n[ok](a.md#long-trials-smcilc-bench---scale)\n")
    assert anchors(tmp_path / "a.md") == {"a-page", "long-trials-smcilc-bench---scale"}
    assert broken_links([tmp_path / "a.md", tmp_path / "b.md"]) == [
        "a.md -> c.md", "a.md -> b.md#not-a-heading", "a.md -> #not-a-heading"]
