"""The dependency declarations: ranges in pyproject.toml, exact pins in constraints.txt, and the two agree."""

from __future__ import annotations

from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def requirements(pyproject: dict) -> list[Requirement]:
    """The dependencies and every extra's, without the package's own extras (``smcilc[test]`` in ``dev``)."""
    project = pyproject["project"]
    found = [Requirement(r) for r in project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        found += [Requirement(r) for r in extra if Requirement(r).name != project["name"]]
    return found


def pins(text: str) -> dict[str, Version]:
    """``name==version`` lines of a constraints file, by normalised name."""
    out = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            out[name.strip().lower().replace("_", "-")] = Version(version.strip())
    return out


def constraint_problems(required: list[Requirement], pinned: dict[str, Version]) -> list[str]:
    """Requirements (whose marker applies here) without a pin, or pinned outside their range."""
    problems = []
    for req in required:
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = req.name.lower().replace("_", "-")
        if name not in pinned:
            problems.append(f"{req}: not pinned in constraints.txt")
        elif not req.specifier.contains(pinned[name], prereleases=True):
            problems.append(f"{req}: constraints.txt pins {pinned[name]}, outside the range")
    return problems


def test_every_dependency_is_pinned_within_its_range():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    pinned = pins((ROOT / "constraints.txt").read_text(encoding="utf-8"))
    assert constraint_problems(requirements(pyproject), pinned) == []


def test_a_missing_pin_and_a_pin_outside_the_range_are_found():
    required = [Requirement("numpy>=1.24,<3"), Requirement("casadi~=3.6"), Requirement("tqdm~=4.60")]
    problems = constraint_problems(required, pins("numpy==3.0.1\ncasadi==3.8.2  # fine\n"))
    assert problems == ["numpy<3,>=1.24: constraints.txt pins 3.0.1, outside the range",
                        "tqdm~=4.60: not pinned in constraints.txt"]


def test_no_dependency_is_capped_by_a_date():
    """A calendar-version cap (dask<2027) lapses with the calendar; caps are on release lines (next major)."""
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    capped = [str(r) for r in requirements(pyproject) for s in r.specifier
              if s.operator in ("<", "<=") and Version(s.version).major >= 2000]
    assert capped == []
    assert "ruff" not in {r.name for r in map(Requirement, pyproject["project"]["optional-dependencies"]["test"])}
