"""The HTML pages' templates: one jinja2 environment, autoescaped (today the verification report's page).

Templates live in ``reports/templates/`` (package data).  Every value a page shows is passed to its template as text
and escaped there (``autoescape``), so a scenario name, a check's detail or an FMU's log cannot add markup;
``StrictUndefined`` makes a name the template uses but the context lacks an error, not an empty cell.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import jinja2

__all__ = ["TEMPLATES", "environment", "render"]

#: The folder of the page templates.
TEMPLATES = Path(__file__).parent / "templates"


@cache
def environment() -> jinja2.Environment:
    """The environment every page is rendered in (autoescaped, strict about undefined names)."""
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                              keep_trailing_newline=True)


def render(template: str, **context) -> str:
    """The page ``template`` (a file name in :data:`TEMPLATES`) rendered with ``context``."""
    return environment().get_template(template).render(**context)
