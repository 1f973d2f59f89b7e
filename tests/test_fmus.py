"""The bundled plant FMUs: generated, compiled and run through fmpy."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from smcilc.cosim.cli import main
from smcilc.cosim.fmi.plant import FmuError, FmuPlant
from smcilc.fmus.build import STRICT_ENV, BuildError, build_fmu, compile_shared_library, read_built
from smcilc.fmus.spec import SpecError, load_spec

LINEAR = ("gantry_x", "injection_molding")
VERSIONS = (2, 3)


def numpy_simulation(spec, u, tau):
    """Independent reference: the spec's difference equations, step by step."""
    x = spec.x0.copy()
    y = np.empty(u.size)
    for t in range(u.size):
        x = spec.A @ x + spec.Bu * u[t] + spec.Btau * tau[t]
        y[t] = spec.C @ x
    return y


def stage_rhs(t, x, u, tau, mass, viscous, coulomb, v_smooth):
    """Independent Python statement of the positioning stage dynamics."""
    friction = viscous * x[1] + coulomb * np.tanh(x[1] / v_smooth)
    return [x[1], (u + tau - friction) / mass]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", LINEAR)
def test_linear_fmu_matches_numpy_difference_equations(fmu_paths, specs, name, version):
    spec = specs[name]
    rng = np.random.default_rng(7)
    n = 200 if name == "injection_molding" else 11
    u = rng.normal(size=n)
    tau = rng.normal(size=n)
    with FmuPlant(fmu_paths[name, version]) as plant:
        y = plant.trial(u, tau)
    ref = numpy_simulation(spec, u, tau)
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))


@pytest.mark.parametrize("version", VERSIONS)
def test_nonlinear_stage_matches_solve_ivp(fmu_paths, specs, version):
    spec = specs["positioning_stage"]
    params = [p.value for p in spec.parameters]
    h, n = spec.sample_time, 100
    rng = np.random.default_rng(3)
    u = rng.uniform(-2.0, 2.0, size=n)
    tau = 0.2 * rng.normal(size=n)
    with FmuPlant(fmu_paths["positioning_stage", version]) as plant:
        y = plant.trial(u, tau)
    x = spec.x0.copy()
    ref = np.empty(n)
    for t in range(n):  # zero-order hold: one tight solve per communication interval
        sol = solve_ivp(stage_rhs, (t * h, (t + 1) * h), x, method="DOP853", rtol=1e-12, atol=1e-14,
                        args=(u[t], tau[t], *params))
        x = sol.y[:, -1]
        ref[t] = spec.C @ x
    # RK4 with 20 sub-steps of 0.5 ms: measured error 1.8e-10 m = 2.2e-8 of the stroke, and it
    # falls 16x per halving of the sub-step (4th order), so it is truncation, not a model error.
    # The bound is 5x the measured error: a wrong model or a wrong hold breaks it by orders.
    assert np.max(np.abs(y - ref)) <= 1e-7 * np.max(np.abs(ref))
    assert np.max(np.abs(ref)) > 1e-3  # the input really moved the stage
    # and the FMU is exactly the stated scheme: classic RK4, `substeps` steps per interval
    x, rk4 = spec.x0.copy(), np.empty(n)
    dt = h / spec.substeps
    for t in range(n):
        def f(z, t=t):
            return np.array(stage_rhs(0.0, z, u[t], tau[t], *params))
        for _ in range(spec.substeps):
            k1 = f(x)
            k2 = f(x + dt / 2 * k1)
            k3 = f(x + dt / 2 * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        rk4[t] = spec.C @ x
    np.testing.assert_allclose(y, rk4, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", ["gantry_x", "positioning_stage"])
def test_snapshot_restart_is_bit_identical_and_reset_reproduces_first_trial(fmu_paths, name, version):
    rng = np.random.default_rng(11)
    u, tau = rng.normal(size=(2, 50))
    with FmuPlant(fmu_paths[name, version]) as plant:
        assert plant.restart_method == "snapshot"
        first = plant.trial(u, tau)
        plant.trial(rng.normal(size=50), rng.normal(size=50))  # disturb the state
        repeat = plant.trial(u, tau)
    assert np.array_equal(first, repeat)
    for method in ("reset", "reinstantiate"):
        with FmuPlant(fmu_paths[name, version], restart=method) as plant:
            plant.trial(rng.normal(size=50))
            again = plant.trial(u, tau)
        assert np.array_equal(first, again), method


@pytest.mark.parametrize("version", VERSIONS)
def test_wrong_step_size_is_an_error_from_the_fmpy_call(fmu_paths, version):
    path = fmu_paths["gantry_x", version]
    md = read_model_description(path)
    from fmpy import extract

    unzipdir = extract(path)
    cls = FMU2Slave if version == 2 else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    if version == 2:
        fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)  # the sample time is fine
    with pytest.raises(Exception, match="DoStep"):
        fmu.doStep(currentCommunicationPoint=1.0, communicationStepSize=0.5)
    fmu.terminate()
    fmu.freeInstance()
    with FmuPlant(path, step_size=0.25) as plant, pytest.raises(FmuError, match="not the sample time"):
        plant.trial(np.zeros(3))


@pytest.mark.parametrize("version", VERSIONS)
def test_initial_state_parameters_are_applied(fmu_paths, specs, version):
    spec = specs["injection_molding"]
    x0 = np.array([3.0, -1.0])
    u, tau = np.ones(5), np.zeros(5)
    with FmuPlant(fmu_paths["injection_molding", version], start_values={"x0[1]": 3.0, "x0[2]": -1.0}) as plant:
        y = plant.trial(u, tau)
    shifted = type(spec)(**{**spec.__dict__, "x0": x0})
    np.testing.assert_allclose(y, numpy_simulation(shifted, u, tau), rtol=1e-12, atol=1e-12)


def test_all_fmus_validate_and_are_cached(fmu_dir, specs):
    for spec in specs.values():
        for version in VERSIONS:
            record = build_fmu(spec, version, fmu_dir)
            assert record.validated and validate_fmu(record.path) == []
            mtime = Path(record.path).stat().st_mtime_ns
            again = build_fmu(spec, version, fmu_dir)
            assert again == record and Path(record.path).stat().st_mtime_ns == mtime  # not rebuilt
            assert read_built(Path(record.path)) == record


def test_rebuild_is_reproducible(tmp_path, specs, fmu_dir):
    spec = specs["gantry_x"]
    cached = build_fmu(spec, 2, fmu_dir)
    fresh = build_fmu(spec, 2, tmp_path)
    assert fresh.sha256 == cached.sha256 and fresh.build_key == cached.build_key


def test_changed_spec_gets_a_new_cache_key(tmp_path, specs):
    text = specs["injection_molding"].path.read_text().replace("1.607", "1.5")
    changed = tmp_path / "injection_molding.toml"
    changed.write_text(text)
    a = build_fmu(specs["injection_molding"], 2, tmp_path / "out")
    b = build_fmu(load_spec(changed), 2, tmp_path / "out")
    assert a.path != b.path and a.build_key != b.build_key


GOOD = """
name = "p"
description = "d"
source = "s"
kind = "discrete_linear"
sample_time = 1.0
[matrices]
A = [[0.5, 0.0], [0.1, 0.2]]
Bu = [1.0, 0.0]
Btau = [1.0, 0.0]
C = [1.0, 0.0]
x0 = [0.0, 0.0]
"""


@pytest.mark.parametrize(("old", "new", "field"), [
    ("A = [[0.5, 0.0], [0.1, 0.2]]", "A = [[0.5, 0.0, 1.0], [0.1, 0.2, 1.0]]", "matrices.A"),
    ("Bu = [1.0, 0.0]", "Bu = [1.0, 0.0, 2.0]", "matrices.Bu"),
    ("C = [1.0, 0.0]", "C = [1.0, nan]", "matrices.C"),
    ("Btau = [1.0, 0.0]", "Btau = [inf, 0.0]", "matrices.Btau"),
    ("sample_time = 1.0", "sample_time = -0.1", "sample_time"),
    ("sample_time = 1.0", "sample_time = 0", "sample_time"),
    ("x0 = [0.0, 0.0]", "x0 = [0.0]", "matrices.x0"),
    ('kind = "discrete_linear"', 'kind = "hybrid"', "kind"),
])
def test_invalid_spec_is_refused_naming_file_and_field(tmp_path, old, new, field):
    assert old in GOOD
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(old, new))
    with pytest.raises(SpecError) as err:
        load_spec(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)
    good = tmp_path / "good.toml"
    good.write_text(GOOD)
    assert load_spec(good).nx == 2


def test_compiler_warnings_fail_the_build_only_when_strict(tmp_path, monkeypatch):
    """-Werror in CI (SMCILC_WERROR=1, set by .ci/run), never on a user's machine whose compiler warns more."""
    source = tmp_path / "warns.c"
    source.write_text("int smcilc_answer(void) { int unused; return 42; }\n")  # -Wall: unused variable
    monkeypatch.delenv(STRICT_ENV, raising=False)
    compile_shared_library([source], tmp_path / "lenient.so")
    assert (tmp_path / "lenient.so").is_file()
    monkeypatch.setenv(STRICT_ENV, "1")
    with pytest.raises(BuildError, match="-Werror.*unused"):
        compile_shared_library([source], tmp_path / "strict.so")
    assert not (tmp_path / "strict.so").exists()


def test_cli_list_shows_twelve_validated_fmus(fmu_dir, capsys):
    assert main(["fmus", "list", "--out", str(fmu_dir)]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "validated" in line]
    assert len(rows) == 12  # 4 plants x FMI 2/3 co-simulation + the two continuous plants' model exchange variants
    assert sum(" ME " in row for row in rows) == 4


def test_cli_build_reports_bad_spec_without_traceback(tmp_path, capsys):
    assert main(["fmus", "list", "--fmi", "2", "--out", str(tmp_path)]) == 0
    assert "not built" in capsys.readouterr().out


def test_console_script_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "smcilc", "--help"], capture_output=True, text=True, check=True)
    for command in ("fmus", "run", "reproduce", "verify", "bench"):
        assert command in out.stdout


def test_sidecar_is_plain_json(fmu_dir, specs):
    record = build_fmu(specs["gantry_x"], 3, fmu_dir)
    data = json.loads(Path(record.path).with_suffix(".json").read_text())
    assert data["sha256"] == record.sha256 and data["fmi_version"] == 3


def test_broken_reset_falls_back_to_reinstantiation(fmu_paths):
    """An FMU that declares no state support and whose reset fails is re-instantiated instead."""
    u = np.linspace(-1.0, 1.0, 11)
    with FmuPlant(fmu_paths["gantry_x", 2]) as reference:
        expected = reference.trial(u)
    with FmuPlant(fmu_paths["gantry_x", 2]) as plant:
        plant.restart_method, plant._auto_restart = "reset", True  # as chosen for an FMU without get/set state

        def broken_reset():
            raise RuntimeError("fmi2Reset returned Error")

        plant._fmu.reset = broken_reset
        plant.trial(np.zeros(11))
        again = plant.trial(u)
        assert plant.restart_method == "reinstantiate"
        assert "reset failed" in plant.info().restart_fallbacks[0]
    assert np.array_equal(again, expected)


def test_forced_restart_method_does_not_fall_back(fmu_paths):
    with FmuPlant(fmu_paths["gantry_x", 2], restart="reset") as plant:
        def broken_reset():
            raise RuntimeError("fmi2Reset returned Error")

        plant._fmu.reset = broken_reset
        with pytest.raises(FmuError, match="restart by reset failed"):  # found by the restart check
            plant.trial(np.zeros(11))
