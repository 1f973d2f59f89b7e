"""Shared fixtures: the bundled plant FMUs, built once per test session."""

from __future__ import annotations

import pytest

from fmus.build import build_fmu
from fmus.spec import bundled_specs


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with all bundled plants built for FMI 2.0 and 3.0."""
    out = tmp_path_factory.mktemp("fmus")
    for spec in bundled_specs():
        for version in (2, 3):
            build_fmu(spec, version, out)
    return out


@pytest.fixture(scope="session")
def specs():
    """The bundled plant specs by name."""
    return {s.name: s for s in bundled_specs()}


@pytest.fixture(scope="session")
def fmu_paths(fmu_dir, specs):
    """Path of each built FMU, keyed by (plant name, FMI version)."""
    return {(name, v): build_fmu(spec, v, fmu_dir).path for name, spec in specs.items() for v in (2, 3)}
