"""Identification that holds on real exports (issue 19): FMUs that break the usual assumptions.

The FMUs (tests/identification_fmus.py) are made by pythonfmu / pythonfmu3 from tests/fmu_sources, and the
rollback one from the project's generated C sources with its doStep patched; each case is what a Dymola or C++
export did to the tool before.  The responsive ones learn from the scenario ``smcilc init`` writes, unedited.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from smcilc.cosim.campaign import run_campaign
from smcilc.cosim.cli import main
from smcilc.cosim.fmi.instance import restart_tolerance
from smcilc.cosim.fmi.plant import FmuError, FmuPlant
from smcilc.cosim.ilc.lifted import markov_parameters
from smcilc.cosim.init_scenario import initial_scenario
from smcilc.cosim.scenario import load_scenario
from smcilc.cosim.summary import run_summary
from smcilc.fmus.spec import load_spec

# FMU -> (input, output) as a new user would pass them to `smcilc init`
LEARNS = {"OffsetMap": ("altitude", "temperature"), "PressureActuator": ("dp", "position"), "LateLag": ("u", "y"),
          "PerturbingRead": ("torque", "speed"), "PerturbingReadNoFeedthrough": ("torque", "speed"),
          "RollbackLag2": ("u", "y"), "RollbackLag3": ("u", "y")}


def rollback_markov(n: int) -> np.ndarray:
    """C A^i Bu of tests/data/rollback_lag.toml: what a correctly stepped RollbackLag gives."""
    from identification_fmus import ROLLBACK_SPEC

    spec = load_spec(ROLLBACK_SPEC)
    return markov_parameters(spec.A, spec.Bu, spec.C, n)


def learned(fmus, tmp_path, name):
    input, output = LEARNS[name]
    path = tmp_path / f"{name}.toml"
    path.write_text(initial_scenario(fmus[name], input, output, out=path).text)
    result = run_campaign(load_scenario(path), in_process=True, keep_signals=False)
    return result, result.manifest["identification"], result.manifest["plant"]


@pytest.mark.parametrize("name", sorted(LEARNS))
def test_export_is_identified_and_learns_from_init(identification_fmus, tmp_path, name):
    result, ident, plant = learned(identification_fmus, tmp_path, name)
    summary = result.summary
    assert summary["diverged_at"] is None and summary["final_rms"] <= 1e-6 * summary["initial_rms"]
    assert ident["linear"] and ident["structure"] == "toeplitz" and ident["stepping_check"]["status"] == "agrees"
    H = result.identification.H.markov
    text = run_summary(result)
    assert "identification amplitude" in text and "noise floor" in text and "WARNING" not in text
    if name == "OffsetMap":  # 288.15 - 0.0065 h: refused before (floor 10 x 1e-4 x 288 K = 0.29 K > 0.0065 K)
        assert ident["relative_degree"] == 0 and ident["amplitude"] == 1.0
        np.testing.assert_allclose(H, np.r_[-0.0065, np.zeros(H.size - 1)], rtol=0, atol=1e-12)  # ulps of 288 K
        assert ident["noise"]["source"] == "rounding" and ident["noise_floor"] < 1e-11
        assert ident["solver_tolerance"] is None and plant["tolerance"] == 1e-4  # a CS FMU's: not the tool's solver
        assert plant["input_attributes"]["min"] == -500.0 and plant["input_attributes"]["max"] == 11000.0
    elif name == "PressureActuator":  # FMI 3, nominal 1e4 Pa, an internal variable-step solver, 0.1 nm sensor
        assert plant["input_attributes"] == {"name": "dp", "nominal": 1e4, "min": -5e4, "max": 5e4, "unit": "Pa",
                                             "start": 0.0}
        assert ident["amplitude"] == 1e4 and ident["amplitude_source"].startswith("auto: started at the declared "
                                                                                  "nominal of 'dp'")
        assert ident["noise"]["source"] == "superposition"  # the solver's error, measured: far above rounding
        assert ident["noise"]["superposition"] > 1e3 * ident["noise"]["rounding"]
        a = math.exp(-0.01 / 0.02)
        np.testing.assert_allclose(H[:8], 1e-7 * (1 - a) * a ** np.arange(8), rtol=1e-3)  # solver error 1e-6
    elif name == "LateLag":  # y(t+1) = 0.8 y(t) + 0.5 u(t - 12)
        assert ident["relative_degree"] == 13 and ident["alignment"].startswith("u(t) -> y(t+13)")
        np.testing.assert_allclose(H, 0.5 * 0.8 ** np.arange(H.size), rtol=1e-12)
    elif name.startswith("PerturbingRead"):  # a read between set and doStep kicks the speed; end reads do not
        reads = ident["reads"]
        assert reads["perturb"] and reads["max_abs_difference"] > 1e6 * reads["allowance"]
        assert "end-of-step trials only" in reads["note"] and "start-of-step reads differ" in text
        declared = name.endswith("NoFeedthrough")
        assert ident["declared_feedthrough"] is (False if declared else None) and not ident["feedthrough_note"]
        assert ("g_0 = 0 by that declaration" if declared else "g_0 from the probes' first sample") in reads["note"]
        a = math.exp(-0.5)
        assert ident["relative_degree"] == 1
        np.testing.assert_allclose(H, (1 - a) * a ** np.arange(H.size), rtol=1e-12)
    else:  # RollbackLag: stepped with noSetFMUStatePriorToCurrentPoint = false it forgets every step
        assert plant["restart_method"] == "reset" and plant["rollback"].startswith("not honoured")
        assert "noSetFMUStatePriorToCurrentPoint = false" in plant["restart_fallbacks"][0]
        assert "does not honour noSetFMUStatePriorToCurrentPoint = false" in text
        np.testing.assert_allclose(H, rollback_markov(H.size), rtol=1e-12)
    if not name.startswith("PerturbingRead"):
        assert not ident["reads"]["perturb"] and ident["reads"]["max_abs_difference"] == 0.0


class UncheckedRollback(FmuPlant):
    """The adapter as it was before issue 19: every doStep, the restart check's too, with the snapshot path's flag."""

    def _set_no_rollback(self, value: bool) -> None:
        super()._set_no_rollback(False)


def test_stepping_self_check_catches_a_plant_that_does_not_exist(identification_fmus, tmp_path):
    """Without the rollback check the restart check passes (both trials are equally wrong) and the tool
    identifies a memoryless gain; plain fmpy stepping of a fresh instance does not, and says so."""
    from smcilc.cosim.verification import verification_data
    from smcilc.optim import VerificationData, verify

    path = tmp_path / "rollback.toml"
    path.write_text(f'trials = 20\nhorizon = 10\n[plant]\nfmu = "{identification_fmus["RollbackLag2"]}"\n'
                    '[reference]\nkind = "expression"\nexpression = "0.1 * (1 - cos(pi * t))"\n'
                    '[law]\nkind = "p"\ngamma = "auto"\n')
    scenario = load_scenario(path)
    with UncheckedRollback(identification_fmus["RollbackLag2"], input="u", disturbance=None, output="y") as plant:
        result = run_campaign(scenario, plant=plant)
    ident = result.manifest["identification"]
    assert result.manifest["plant"]["restart_method"] == "snapshot"  # fooled: both check trials forget equally
    np.testing.assert_allclose(result.identification.H.markov[:3], [0.05, 0.0, 0.0], atol=1e-15)  # memoryless
    check = ident["stepping_check"]
    assert check["status"] == "differs" and check["max_abs_difference"] > 1e10 * check["allowance"]
    assert ident["stepping_warning"] and f"WARNING: {ident['stepping_warning']}" in run_summary(result)
    kwargs, _ = verification_data(result, path)
    assert kwargs["identification"]["stepping_mismatch"] > 1.0
    certificate = verify(VerificationData(**kwargs))
    assert certificate.answers["cosim_consistent"]["answer"] == "no" and not certificate.passed
    # the same FMU through the adapter as it is: rollback checked, trials by reset, no warning
    with FmuPlant(identification_fmus["RollbackLag2"], input="u", disturbance=None, output="y") as plant:
        honest = run_campaign(scenario, plant=plant)
    assert honest.manifest["identification"]["stepping_check"]["status"] == "agrees"
    assert "stepping_mismatch" not in verification_data(honest, path)[0]["identification"]


@pytest.mark.parametrize("version", [2, 3])
def test_forced_snapshot_on_an_fmu_that_ignores_the_rollback_flag_is_a_plant_failure(identification_fmus, version):
    with pytest.raises(FmuError, match="does not honour noSetFMUStatePriorToCurrentPoint = false"), \
            FmuPlant(identification_fmus[f"RollbackLag{version}"], input="u", disturbance=None, output="y",
                     restart="snapshot") as plant:
        plant.trial(np.ones(10))


def test_constant_output_is_refused_at_two_amplitudes(identification_fmus, tmp_path, capsys):
    code = main(["init", identification_fmus["ConstantOutput"], "--input", "power", "--output", "sensor",
                 "--out", str(tmp_path / "c.toml")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "Traceback" not in err and len(err.splitlines()) == 1
    assert "output 'sensor', input 'power': the output is the same whatever the input" in err
    assert "impulses of 1 to 1e+06 (7 amplitudes)" in err and "(y = 5 throughout)" in err
    assert str(tmp_path / "c.toml") in err and "longer horizon" in err


def test_a_response_later_than_the_horizon_is_refused_with_the_next_step(identification_fmus, tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(f'trials = 2\nhorizon = 10\n[plant]\nfmu = "{identification_fmus["LateLag"]}"\n'
                    'identification_amplitude = 2.0\n[reference]\nkind = "expression"\nexpression = "t"\n'
                    '[law]\nkind = "p"\ngamma = 0.5\n')
    assert main(["run", str(path), "--in-process", "--quiet", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "key 'plant.output'" in err and "impulses of 2 and 20 at t = 0" in err and "after y(10)" in err


def test_restart_tolerance_scales_with_the_variation_not_the_offset():
    first = 288.15 + 1e-3 * np.sin(np.linspace(0.0, 3.0, 20))
    tol = restart_tolerance(first)
    assert tol < 1e-11 < 1e-12 * 288.15  # a restart off by 1e-11 K is caught; the offset rule let it pass
    assert tol >= 16 * np.spacing(288.15) and restart_tolerance(first + 1e3) > tol


def test_identification_through_a_worker_runs_the_rollback_and_stepping_checks(identification_fmus, tmp_path):
    """A plant hosted by a worker process (the paper reproduction's way): the self-check is a forwarded call."""
    from smcilc.cosim.campaign import identify_plant
    from smcilc.cosim.fmi.worker import WorkerPlant

    path = tmp_path / "rollback.toml"
    path.write_text(f'trials = 2\nhorizon = 10\n[plant]\nfmu = "{identification_fmus["RollbackLag3"]}"\n'
                    '[reference]\nkind = "expression"\nexpression = "t"\n[law]\nkind = "p"\ngamma = 0.5\n')
    scenario = load_scenario(path)
    with WorkerPlant(scenario) as worker:
        ident = identify_plant(scenario, worker)
        assert worker.info().restart_method == "reset" and worker.info().rollback.startswith("not honoured")
    assert ident.stepping_check["status"] == "agrees"
    np.testing.assert_allclose(ident.H.markov, rollback_markov(10), rtol=1e-12)
