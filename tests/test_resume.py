"""Checkpoints and --resume: a campaign stopped by a plant failure, Ctrl-C or SIGKILL continues to the same bytes."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hostile import scenario_text

from smcilc.cosim.cli import main
from smcilc.cosim.ilc.filtered_laws import ModelInverseIlc, QFilterIlc
from smcilc.cosim.ilc.fir import Fir, zero_phase_lowpass
from smcilc.cosim.ilc.laws import ArmstrongIlc, NormOptimalIlc, PIlc, SmcIlc
from smcilc.cosim.ilc.lifted import lifted_matrix
from smcilc.cosim.ilc.observer import DisturbanceObserver
from smcilc.cosim.scenario import LAW_KINDS

LAWS = {
    "p": 'kind = "p"\ngamma = 0.5',
    "armstrong": 'kind = "armstrong"\nalpha = 0.5',
    "smc_lyapunov": 'kind = "smc"\nalpha = 0.5',
    "smc_boundary": 'kind = "smc"\nalpha = 0.5\nswitching = "boundary_layer"\nrho = 0.05\ngamma = 0.5',
    "norm_optimal": 'kind = "norm_optimal"\nr_weight = 0.1',
    "norm_optimal_s": 'kind = "norm_optimal"\nr_weight = 0.1\ns_weight = 0.05',
    "qfilter": 'kind = "qfilter"\nlearning_filter = "lead"\nlead = 1\nlearning_gain = 0.4\nq_cutoff = 0.5',
    "model_inverse": 'kind = "model_inverse"\nlearning_rate = 0.5\nq_cutoff = 0.6',
    "auto": 'kind = "auto"',
    "smc_observer": 'kind = "smc"\nalpha = 0.5\n[observer]\ngains = 0.5\nl = 0.2\n'
                    '[disturbance]\nkind = "paper_example1"',
}


def test_every_law_kind_is_covered():
    assert {text.split('"')[1] for text in LAWS.values()} == set(LAW_KINDS)


def _files(out: Path) -> dict[str, bytes]:
    return {name: (out / name).read_bytes() for name in ("metrics.csv", "signals.npz")}


NIGHTLY_RESUME = ("armstrong", "smc_boundary", "norm_optimal_s", "model_inverse", "auto")


@pytest.mark.parametrize("law", [pytest.param(law, marks=pytest.mark.nightly) if law in NIGHTLY_RESUME
                                 else law for law in LAWS])  # every law's state: test_law_state_restores_...
def test_plant_failure_writes_finished_trials_and_resume_gives_identical_files(tmp_path, faulty_fmu, law, capsys):
    """The FMU returns an error status in a campaign trial; a fresh worker on --resume does not hit it again."""
    clean, faulty = tmp_path / "clean.toml", tmp_path / "faulty.toml"
    clean.write_text(scenario_text(faulty_fmu, "none", trials=8, law=LAWS[law]))
    faulty.write_text(scenario_text(faulty_fmu, "error", after=21, trials=8, law=LAWS[law]))  # 13 ident. + 1 self-check
    assert main(["run", str(clean), "--out", str(tmp_path / "a"), "--quiet", "--in-process"]) == 0
    out = tmp_path / "b"
    assert main(["run", str(faulty), "--out", str(out), "--quiet"]) == 3
    err = capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    failed = manifest["failed_at"]
    assert manifest["status"] == "failed" and failed["cause"] == "status" and failed["sample"] == 2
    assert 1 <= failed["trial"] < 8 and f"trial {failed['trial']}, sample t=2: doStep returned Error" in err
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + failed["trial"] == 1 + manifest["summary"]["trials_run"]  # the finished trials
    assert f"{failed['trial']} finished trial(s) written to {out}" in err
    # the same numbers as the clean run, but delta_v of the last finished trial needs the next one (nan)
    assert rows[:-1] == (tmp_path / "a" / "metrics.csv").read_text().splitlines()[: len(rows) - 1]
    assert main(["run", str(faulty), "--out", str(out), "--quiet", "--resume"]) == 0
    assert _files(out) == _files(tmp_path / "a")
    assert json.loads((out / "manifest.json").read_text())["status"] == "completed"
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "metrics.csv", "signals.npz"]


def _law_runs(make, n=6, updates=9, rng=None):
    """Errors for a law, then the same law rebuilt from its state after `cut` updates: du sequences."""
    rng = rng or np.random.default_rng(4)
    errors = rng.standard_normal((updates, n)) * np.linspace(1, 0.1, updates)[:, None]
    reference = make()
    expected = [reference.update(e).du for e in errors]
    for cut in range(1, updates):
        law = make()
        for e in errors[:cut]:
            law.update(e)
        state = law.state()
        resumed = make()
        resumed.restore(state)
        assert [resumed.update(e).du.tobytes() for e in errors[cut:]] == [d.tobytes() for d in expected[cut:]]


def test_law_state_restores_every_law_bit_for_bit():
    H = lifted_matrix(0.5 ** np.arange(6))
    _law_runs(lambda: PIlc(0.5))
    _law_runs(lambda: ArmstrongIlc(0.5, 0.5))
    _law_runs(lambda: SmcIlc(0.5, 0.5, switching="lyapunov", observer=DisturbanceObserver(H, 0.5), l=0.2))
    _law_runs(lambda: SmcIlc(0.5, 0.5, rho=0.3, switching="boundary_layer"))
    _law_runs(lambda: NormOptimalIlc(H, 1.0, 0.1, observer=DisturbanceObserver(H, 0.3), l=0.1))
    _law_runs(lambda: NormOptimalIlc(H, 1.0, 0.1, 0.05))
    q = zero_phase_lowpass(2, 0.4, 6)
    _law_runs(lambda: QFilterIlc(6, q, Fir((0.3, 0.1), 1), observer=DisturbanceObserver(H, 0.3), l=0.1))
    _law_runs(lambda: ModelInverseIlc(H, 0.7, 1e-3, q))


def test_a_law_state_that_is_not_declared_is_caught():
    """The check above fails for a law whose trial-to-trial state is not in ``trial_state``."""

    class Forgetful(SmcIlc):
        trial_state = ()

    with pytest.raises(AssertionError):
        _law_runs(lambda: Forgetful(0.5, 0.5, switching="lyapunov"))

    class ForgetsInput(QFilterIlc):
        trial_state = ()

    with pytest.raises(AssertionError):
        _law_runs(lambda: ForgetsInput(6, zero_phase_lowpass(2, 0.4, 6), Fir((0.3,), 0)))


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "smcilc", "run", *args], **kwargs)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, "the campaign ended before its first checkpoint"
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_ctrl_c_then_sigkill_then_resume_give_the_uninterrupted_files(tmp_path, faulty_fmu):
    """Stop a campaign with Ctrl-C, resume it, kill -9 it at a random point, resume again: same bytes."""
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    scenario = tmp_path / "long.toml"  # SMC with observer, latched phase; the FMU sleeps 2 ms in each trial
    scenario.write_text(scenario_text(faulty_fmu, "slow", step=1, after=0, trials=250, seconds=0.002,
                                      law=LAWS["smc_observer"]))
    args = ["--quiet", "--checkpoint-every", "0.05"]
    reference = tmp_path / "reference"
    assert main(["run", str(scenario), "--out", str(reference), *args, "--in-process"]) == 0
    assert json.loads((reference / "manifest.json").read_text())["summary"]["diverged_at"] is None
    out = tmp_path / "out"
    # the interrupted runs use the ctypes trial loop (bit-identical to the native one, ~60x slower per step), so
    # that the campaign is still running when the signals arrive
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "SMCILC_TRIAL_LOOP": "ctypes"}
    proc = _cli(str(scenario), "--out", str(out), *args, stderr=subprocess.PIPE, text=True, env=env)
    _wait_for(out / "checkpoint" / "state.json", proc)
    time.sleep(rng.uniform(0.0, 0.3))
    start = time.monotonic()
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 130, (seed, err)
    assert time.monotonic() - start < 1.0, seed
    assert err.count("\n") == 1 and "--resume" in err and "Traceback" not in err
    assert (out / "checkpoint" / "state.json").exists() and not (out / "manifest.json").exists()
    proc = _cli(str(scenario), "--out", str(out), *args, "--resume", stderr=subprocess.DEVNULL, env=env)
    first = json.loads((out / "checkpoint" / "state.json").read_text())["k"]
    deadline = time.monotonic() + 60
    while json.loads((out / "checkpoint" / "state.json").read_text())["k"] <= first:  # it made progress
        assert proc.poll() is None and time.monotonic() < deadline, seed
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 0.5))
    proc.kill()
    proc.wait()
    assert main(["run", str(scenario), "--out", str(out), *args, "--resume"]) == 0, seed
    assert _files(out) == _files(reference), seed
    assert not (out / "checkpoint").exists() and not list(out.glob(".*"))


def test_resume_refuses_another_scenario_or_fmu(tmp_path, faulty_fmu, capsys):
    fmu = tmp_path / "plant.fmu"
    shutil.copy(faulty_fmu, fmu)
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(fmu, "error", after=18, trials=8))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 3
    capsys.readouterr()
    other = tmp_path / "other.toml"
    other.write_text(scenario_text(fmu, "error", after=18, trials=9))
    assert main(["run", str(other), "--out", str(out), "--quiet", "--resume"]) == 2
    assert "the checkpoint is of another campaign" in capsys.readouterr().err
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume", "--metrics-only"]) == 2
    assert "another campaign" in capsys.readouterr().err
    with open(fmu, "ab") as fh:  # same scenario, another FMU file
        fh.write(b"\0")
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 2
    assert "the checkpoint was made with an FMU of sha256" in capsys.readouterr().err
    assert (out / "checkpoint" / "state.json").exists()  # a refused resume keeps the checkpoint
    assert main(["run", str(path), "--out", str(tmp_path / "fresh"), "--quiet", "--resume"]) == 2
    assert "no checkpoint to resume" in capsys.readouterr().err
    assert not (tmp_path / "fresh").exists()


def test_changed_limits_do_not_block_a_resume(tmp_path, faulty_fmu):
    """A trial that timed out continues once the timeout is raised: the limits are not part of the campaign."""
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(faulty_fmu, "slow", after=18, trials=6, seconds=0.6,
                                  extra_plant="trial_timeout = 0.3"))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 3
    assert json.loads((out / "manifest.json").read_text())["failed_at"]["cause"] == "timeout"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume", "--trial-timeout", "5"]) == 0
    clean = tmp_path / "clean.toml"
    clean.write_text(scenario_text(faulty_fmu, "none", trials=6))
    assert main(["run", str(clean), "--out", str(tmp_path / "ref"), "--quiet", "--in-process"]) == 0
    assert _files(out) == _files(tmp_path / "ref")


def test_a_save_cut_off_before_its_commit_point_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    """Killed between the arrays and ``state.json`` of a save: the checkpoint is still the previous save, whole."""
    import types

    from smcilc.cosim import checkpoint as cp
    from smcilc.cosim.ilc.identify import identify
    from smcilc.cosim.scenario import bundled_scenarios, load_scenario

    class Static:  # y = 2 u, enough to give the checkpoint an identification to store
        def trial(self, u, tau=None, k=0, sample="end"):  # the plant interface since 9b
            return 2.0 * np.asarray(u, dtype=float)

    n, trials = 4, 6
    scenario = load_scenario(bundled_scenarios()["gantry_nominal_p"])

    def state(k: int) -> cp.CampaignState:
        metrics = {"iteration": np.arange(trials), "rms": np.arange(trials) + 0.5, "phase": ["linear"] * trials}
        return cp.CampaignState(k=k, u=np.full(n, float(k)), v_prev=float(k), omega_next=None, gains={},
                                z0=None, law_state=None, metrics=metrics, signals={})

    ck = cp.Checkpoint(tmp_path / "checkpoint")
    ck.start(scenario, False, types.SimpleNamespace(sha256="0" * 64), identify(Static(), n))
    ck.save(state(2), 1.0)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cp, "write_json", killed)
    with pytest.raises(KeyboardInterrupt):
        ck.save(state(4), 2.0)
    monkeypatch.undo()
    loaded, _ = cp.Checkpoint(tmp_path / "checkpoint").load(scenario, False, trials, n)
    assert loaded.k == 2 and loaded.u.tolist() == [2.0] * n
    np.testing.assert_array_equal(loaded.metrics["rms"][:2], [0.5, 1.5])
    assert np.isnan(loaded.metrics["rms"][2:]).all()
