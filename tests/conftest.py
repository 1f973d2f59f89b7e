"""Shared fixtures: the bundled plant FMUs and the test plants, built once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from smcilc.fmus.build import build_fmu
from smcilc.fmus.generate import kinds_of
from smcilc.fmus.spec import bundled_specs, load_spec

TEST_PLANT_DIR = Path(__file__).parent / "data" / "plants"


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


FMU_SOURCES = Path(__file__).parent / "fmu_sources"


@pytest.fixture(scope="session")
def third_party_fmus(tmp_path_factory):
    """FMUs made by third-party exporters from tests/fmu_sources, built once per session.

    pythonfmu (FMI 2.0 co-simulation, no state get/set): ``Heater``, ``HeaterOnce`` (the same, declaring
    canBeInstantiatedOnlyOncePerProcess), ``DriftyHeater`` (reset keeps the state), ``DriftyOnce``;
    pythonfmu3 (FMI 3.0): ``Tank3`` (co-simulation, array input/output), ``SwitchedLag`` (model exchange
    with a time and a state event), ``BothKinds`` (co-simulation and model exchange).
    """
    from pythonfmu.builder import FmuBuilder as Builder2
    from pythonfmu3.builder import FmuBuilder as Builder3

    out = tmp_path_factory.mktemp("third_party")
    plan = {"Heater": (Builder2, "Heater", {}), "HeaterOnce": (Builder2, "Heater", {"only": True}),
            "DriftyHeater": (Builder2, "DriftyHeater", {}), "DriftyOnce": (Builder2, "DriftyHeater", {"only": True}),
            "Tank3": (Builder3, "Tank3", {}), "SwitchedLag": (Builder3, "SwitchedLag", {}),
            "BothKinds": (Builder3, "BothKinds", {})}
    paths = {}
    for name, (builder, source, opts) in plan.items():
        options = {"canBeInstantiatedOnlyOncePerProcess": "true"} if opts.get("only") else {}
        paths[name] = str(builder.build_FMU(FMU_SOURCES / f"{source}.py", dest=out / f"{name}.fmu", **options))
    return paths


HARD_PLANTS = {  # name: (exporter, control input, output) as a user would pass them to `smcilc init`
    "DoubleIntegrator": ("pythonfmu", "force", "position"),   # m x'' = F, h = 0.01 s: first Markov param 5e-5
    "Resonator": ("pythonfmu", "u", "x"),                     # zeta = 0.02, 1.5 Hz
    "NonMinimumPhase": ("pythonfmu3", "u", "y"),              # 2 (1 - s) / ((s + 1) (s + 2))
    "VelocityAxis": ("pythonfmu3", "velocity", "position"),   # dp/dt = 1000 v: m/s in, mm out
}


@pytest.fixture(scope="session")
def hard_plant_fmus(tmp_path_factory):
    """The hard plants of issue 18 made by third-party exporters from tests/fmu_sources, built once per session.

    pythonfmu (FMI 2.0 CS): ``DoubleIntegrator``, ``Resonator``; pythonfmu3 (FMI 3.0 CS): ``NonMinimumPhase``,
    ``VelocityAxis``.  Horizons of 50 samples from their default experiments.
    """
    from pythonfmu.builder import FmuBuilder as Builder2
    from pythonfmu3.builder import FmuBuilder as Builder3

    out = tmp_path_factory.mktemp("hard_plants")
    builders = {"pythonfmu": Builder2, "pythonfmu3": Builder3}
    return {name: str(builders[tool].build_FMU(FMU_SOURCES / f"{name}.py", dest=out / f"{name}.fmu"))
            for name, (tool, _, _) in HARD_PLANTS.items()}


@pytest.fixture(scope="session")
def array_fmu(tmp_path_factory):
    """The project-generated FMI 3 array plant (fmus/array_plant.py): u[2], y[2], structural nx = 2."""
    from smcilc.fmus.array_plant import build_array_fmu

    return str(build_array_fmu(tmp_path_factory.mktemp("array"), A=[[0.6, 0.2], [0.0, 0.5]],
                               B=[[1.0, 0.5], [0.3, 0.0]], C=[[1.0, 0.0], [0.0, 1.0]], x0=[0.0, 0.0]))


@pytest.fixture(scope="session")
def test_specs():
    """The test plant specs of ``tests/data/plants`` (not bundled: feedthrough, delay, no response), by name."""
    return {p.stem: load_spec(p) for p in sorted(TEST_PLANT_DIR.glob("*.toml"))}


@pytest.fixture(scope="session")
def test_fmu_paths(tmp_path_factory, test_specs):
    """Path of each test plant's FMU, keyed by (plant name, FMI version)."""
    out = tmp_path_factory.mktemp("test_plants")
    return {(name, v): build_fmu(spec, v, out).path for name, spec in test_specs.items() for v in (2, 3)}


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


@pytest.fixture(scope="session")
def identification_fmus(tmp_path_factory):
    """The FMUs of the identification tests (tests/identification_fmus.py), by name."""
    from identification_fmus import build_all

    return build_all(tmp_path_factory.mktemp("identification"))
