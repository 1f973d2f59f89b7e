"""Shared fixtures: the bundled plant FMUs and the test plants, built once per test run.

Rules for tests, so that the default suite stays under two minutes (docs/development.md, "Tests"):

- An FMU comes from a fixture here (``fmu_paths``, ``me_fmu_paths``, ``test_fmu_paths``, ``third_party_fmus``,
  ``array_fmu``, ``faulty_fmu``, ``identification_fmus``, ``hard_plant_fmus``, ``saturating_fmu``): built once per
  run into a temporary folder, shared by the pytest-xdist workers (:func:`shared_build`), never per test.
  Bundled scenarios find their FMUs in the run's temporary FMU cache (``$SMCILC_FMU_DIR`` is set to it for the
  whole run).  A new FMU several tests use gets a session fixture built with :func:`shared_build`.
- Campaigns run in this process (``run_campaign(..., in_process=True)``, ``smcilc run --in-process``,
  ``smcilc regress --in-process``) unless the worker process, its limits or the CLI's own isolation are what the
  test checks; use short horizons and few trials.
- ``smcilc verify`` renders an HTML report (seconds at N = 200): where only the certificate matters, verify
  through ``smcilc.verify(scenario_or_result)`` without ``out``, or on a short campaign.
- A long end-to-end case (a whole bundled suite, many full-length campaigns) is marked ``@pytest.mark.nightly``
  (``make nightly`` runs it), with a cheaper test of the same property left in the default suite.
- Measure: ``pytest --durations=20 tests/test_x.py``; a new test file should cost a few seconds.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable
from pathlib import Path

# The exporters' own packages are imported here, before any test loads one of their FMUs in this process: such an
# FMU puts its embedded copy of pythonfmu / pythonfmu3 (from its extracted, later deleted, folder) into
# sys.modules, and a builder imported after that makes FMUs without binaries.
import pytest
import pythonfmu.builder  # noqa: F401
import pythonfmu3.builder  # noqa: F401

from smcilc.fmus.build import build_fmu
from smcilc.fmus.example import EXAMPLE
from smcilc.fmus.generate import kinds_of
from smcilc.fmus.spec import bundled_specs, load_spec

TEST_PLANT_DIR = Path(__file__).parent / "data" / "plants"
FMU_SOURCES = Path(__file__).parent / "fmu_sources"


def shared_build(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], object]):
    """``build(folder)`` once per test run -- by whichever pytest-xdist worker asks first, the others wait for
    it -- and its JSON-able value (paths as strings) for every caller.  Without xdist: once per session."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # pytest-N/, the parent of every worker's popen-gwK/
    folder, record = root / f"shared-{name}", root / f"shared-{name}.json"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not record.exists():
            folder.mkdir(exist_ok=True)
            record.write_text(json.dumps(build(folder)))
    return json.loads(record.read_text())


@pytest.fixture(scope="session", autouse=True)
def fmu_cache(tmp_path_factory):
    """The run's FMU cache, ``$SMCILC_FMU_DIR`` for every test and the processes they start (FMU workers, Dask
    workers, ``smcilc`` commands): bundled plants and the native trial loop are built there once per run."""
    folder = shared_build(tmp_path_factory, "fmu-cache", lambda path: str(path))
    before = os.environ.get("SMCILC_FMU_DIR")
    os.environ["SMCILC_FMU_DIR"] = folder
    yield Path(folder)
    if before is None:
        os.environ.pop("SMCILC_FMU_DIR", None)
    else:
        os.environ["SMCILC_FMU_DIR"] = before


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory, fmu_cache):
    """The run's FMU cache with all bundled plants built for FMI 2.0 and 3.0 (and the model exchange variants)."""

    def build(_folder: Path) -> str:
        for spec in bundled_specs():
            for version in (2, 3):
                for kind in kinds_of(spec):
                    build_fmu(spec, version, fmu_cache, kind=kind)
        return str(fmu_cache)

    return Path(shared_build(tmp_path_factory, "bundled-fmus", build))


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


@pytest.fixture(scope="session")
def third_party_fmus(tmp_path_factory):
    """FMUs made by third-party exporters, built once per run.

    pythonfmu (FMI 2.0 co-simulation, no state get/set): ``Heater`` (from the example the package ships,
    ``smcilc fmus example``), ``HeaterOnce`` (the same, declaring canBeInstantiatedOnlyOncePerProcess),
    ``DriftyHeater`` (reset keeps the state), ``DriftyOnce``; pythonfmu3 (FMI 3.0), from tests/fmu_sources:
    ``Tank3`` (co-simulation, array input/output), ``SwitchedLag`` (model exchange with a time and a state event),
    ``BothKinds`` (co-simulation and model exchange).
    """

    def build(out: Path) -> dict[str, str]:
        from pythonfmu.builder import FmuBuilder as Builder2
        from pythonfmu3.builder import FmuBuilder as Builder3

        plan = {"Heater": (Builder2, EXAMPLE, {}), "HeaterOnce": (Builder2, EXAMPLE, {"only": True}),
                "DriftyHeater": (Builder2, FMU_SOURCES / "DriftyHeater.py", {}),
                "DriftyOnce": (Builder2, FMU_SOURCES / "DriftyHeater.py", {"only": True}),
                "Tank3": (Builder3, FMU_SOURCES / "Tank3.py", {}),
                "SwitchedLag": (Builder3, FMU_SOURCES / "SwitchedLag.py", {}),
                "BothKinds": (Builder3, FMU_SOURCES / "BothKinds.py", {})}
        paths = {}
        for name, (builder, source, opts) in plan.items():
            options = {"canBeInstantiatedOnlyOncePerProcess": "true"} if opts.get("only") else {}
            paths[name] = str(builder.build_FMU(source, dest=out / f"{name}.fmu", **options))
        return paths

    return shared_build(tmp_path_factory, "third-party", build)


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

    builders = {"pythonfmu": Builder2, "pythonfmu3": Builder3}
    return shared_build(tmp_path_factory, "hard-plants", lambda out: {
        name: str(builders[tool].build_FMU(FMU_SOURCES / f"{name}.py", dest=out / f"{name}.fmu"))
        for name, (tool, _, _) in HARD_PLANTS.items()})


@pytest.fixture(scope="session")
def saturating_fmu(tmp_path_factory):
    """Issue 23's saturating actuator (tests/fmu_sources/SaturatingActuator.py, pythonfmu, FMI 2.0 CS): the command
    clipped to the range [-1, 1] it declares as the input's min/max, driving a lag."""
    from pythonfmu.builder import FmuBuilder

    return shared_build(tmp_path_factory, "saturating", lambda out: str(FmuBuilder.build_FMU(
        FMU_SOURCES / "SaturatingActuator.py", dest=out / "SaturatingActuator.fmu")))


@pytest.fixture(scope="session")
def array_fmu(tmp_path_factory):
    """The project-generated FMI 3 array plant (fmus/array_plant.py): u[2], y[2], structural nx = 2."""
    from smcilc.fmus.array_plant import build_array_fmu

    return shared_build(tmp_path_factory, "array", lambda out: str(build_array_fmu(
        out, A=[[0.6, 0.2], [0.0, 0.5]], B=[[1.0, 0.5], [0.3, 0.0]], C=[[1.0, 0.0], [0.0, 1.0]], x0=[0.0, 0.0])))


@pytest.fixture(scope="session")
def test_specs():
    """The test plant specs of ``tests/data/plants`` (not bundled: feedthrough, delay, no response), by name."""
    return {p.stem: load_spec(p) for p in sorted(TEST_PLANT_DIR.glob("*.toml"))}


@pytest.fixture(scope="session")
def test_fmu_paths(tmp_path_factory, test_specs):
    """Path of each test plant's FMU, keyed by (plant name, FMI version)."""

    def build(out: Path) -> list:
        return [[name, v, build_fmu(spec, v, out).path] for name, spec in test_specs.items() for v in (2, 3)]

    return {(name, v): path for name, v, path in shared_build(tmp_path_factory, "test-plants", build)}


@pytest.fixture(scope="session")
def faulty_library(tmp_path_factory):
    """The shared library of tests/hostile/faulty_fmu.c, compiled once per run."""
    from hostile import compile_faulty

    return Path(shared_build(tmp_path_factory, "faulty-build", lambda out: str(compile_faulty(out))))


@pytest.fixture(scope="session")
def faulty_fmu(tmp_path_factory, faulty_library):
    """The faulty FMU (FMI 2.0 co-simulation): misbehaves as its parameters ``fault``, ``fault_step``... say."""
    from hostile import faulty_entries, pack_fmu

    return Path(shared_build(tmp_path_factory, "faulty",
                             lambda out: str(pack_fmu(out / "faulty.fmu", faulty_entries(faulty_library)))))


@pytest.fixture(scope="session")
def identification_fmus(tmp_path_factory):
    """The FMUs of the identification tests (tests/identification_fmus.py), by name."""
    from identification_fmus import build_all

    return shared_build(tmp_path_factory, "identification",
                        lambda out: {name: str(path) for name, path in build_all(out).items()})
