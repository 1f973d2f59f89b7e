"""Shared fixtures: the bundled plant FMUs, built once per test session."""

from __future__ import annotations

import pytest

from fmus.build import build_fmu
from fmus.generate import kinds_of
from fmus.spec import bundled_specs


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with all bundled plants built for FMI 2.0 and 3.0 (and the model exchange variants)."""
    out = tmp_path_factory.mktemp("fmus")
    for spec in bundled_specs():
        for version in (2, 3):
            for kind in kinds_of(spec):
                build_fmu(spec, version, out, kind=kind)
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
def me_fmu_paths(fmu_dir, specs):
    """Path of each model exchange variant, keyed by (plant name, FMI version)."""
    return {(name, v): build_fmu(spec, v, fmu_dir, kind="me").path for name, spec in specs.items()
            if "me" in kinds_of(spec) for v in (2, 3)}
