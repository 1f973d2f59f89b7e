"""Shared fixtures: the bundled plant FMUs and the test plants, built once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from fmus.build import build_fmu
from fmus.spec import bundled_specs, load_spec

TEST_PLANT_DIR = Path(__file__).parent / "data" / "plants"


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


@pytest.fixture(scope="session")
def test_specs():
    """The test plant specs of ``tests/data/plants`` (not bundled: feedthrough, delay, no response), by name."""
    return {p.stem: load_spec(p) for p in sorted(TEST_PLANT_DIR.glob("*.toml"))}


@pytest.fixture(scope="session")
def test_fmu_paths(tmp_path_factory, test_specs):
    """Path of each test plant's FMU, keyed by (plant name, FMI version)."""
    out = tmp_path_factory.mktemp("test_plants")
    return {(name, v): build_fmu(spec, v, out).path for name, spec in test_specs.items() for v in (2, 3)}
