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


@pytest.fixture(scope="session")
def faulty_library(tmp_path_factory):
    """The shared library of tests/hostile/faulty_fmu.c, compiled once per session."""
    from hostile import compile_faulty

    return compile_faulty(tmp_path_factory.mktemp("faulty-build"))


@pytest.fixture(scope="session")
def faulty_fmu(tmp_path_factory, faulty_library):
    """The faulty FMU (FMI 2.0 co-simulation): misbehaves as its parameters ``fault``, ``fault_step``... say."""
    from hostile import faulty_entries, pack_fmu

    return pack_fmu(tmp_path_factory.mktemp("faulty") / "faulty.fmu", faulty_entries(faulty_library))
