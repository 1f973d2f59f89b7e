"""The JSON Schemas shipped with the package (smcilc/cosim/schemas/), as the tests validate written files with them."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path

import jsonschema

SCHEMAS = ("certificate", "manifest")


@cache
def validator(name: str) -> jsonschema.Draft202012Validator:
    """The validator of ``<name>.schema.json``, read from the installed package's data."""
    schema = json.loads((resources.files("smcilc.cosim") / "schemas" / f"{name}.schema.json").read_text("utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def problems(document: object, name: str) -> list[str]:
    """Every place where ``document`` breaks the schema, as ``path: message`` (empty when it conforms)."""
    return [f"{'/'.join(str(p) for p in e.absolute_path) or '(top)'}: {e.message[:200]}"
            for e in sorted(validator(name).iter_errors(document), key=lambda e: list(map(str, e.absolute_path)))]


def check_file(path: Path, name: str) -> None:
    """Assert that a file smcilc wrote conforms to its schema."""
    found = problems(json.loads(Path(path).read_text(encoding="utf-8")), name)
    assert found == [], f"{path} does not conform to {name}.schema.json:\n" + "\n".join(found)
