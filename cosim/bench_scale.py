"""Long-trial benchmark: ``smcilc bench --scale``.

On the bundled injection plant (FMI 2.0) it measures

1. **per-step cost**, side by side in interleaved rounds at N = ``step_n``: the runner
   (:meth:`FmuPlant.trial <smcilc.cosim.fmi.plant.FmuPlant.trial>`) with its native trial loop, the
   runner with the ctypes loop, and the bare C loop (:class:`~smcilc.cosim.fmi.floor.BareCLoop`: three
   calls per sample through the FMU's function pointers and no status check, the floor for this FMU);
2. **whole campaigns** for every N of ``sizes`` and every law of ``laws`` (P law, and SMC with the
   disturbance observer; ``trials`` trials, metrics only, the gains of ``smcilc bench``), each in a
   fresh Python process, as ``smcilc run`` runs them (the campaign loop in the worker process that
   hosts the FMU, :mod:`smcilc.cosim.isolation`): wall time of ``run_campaign`` (starting the worker, opening
   the FMU, identification, every trial and update), peak memory (the peak resident set of the master
   plus that of its worker, ``ru_maxrss``: an upper bound of their sum), and the fitted log-log exponent
   of wall time against N;
3. the **target campaign**: ``target_trials`` trials with the observer at N = ``target_n``, once as is
   and once with BLAS single-threaded (``OPENBLAS_NUM_THREADS=1`` etc. in the child's environment):
   on a loaded machine the BLAS worker threads woken by the vector products compete for the cores;
4. the **laws for real plants** (``robust_laws``: Q-filtered and model-inverse ILC, designs as given) in
   the campaign table above (their own fitted exponent: O(N log N) per trial above the FFT threshold), and
   at N = ``target_n`` for ``target_trials`` trials side by side with the P law: ``robust_rounds`` rounds,
   alternating the order, medians; the ratio of each law's wall time and of its cost per trial (the trial
   loop without the law's design from trial 0, ``manifest["design_wall_s"]``) to the P law's;
5. **several channels** (``mimo_n``): norm-optimal ILC on the bundled two-axis stage (2 inputs, 2 outputs,
   block-Toeplitz H, the scenario ``two_axis_norm_optimal``) and the SISO norm-optimal law on this plant at the
   same N, ``mimo_trials`` trials each, side by side (BLAS single-threaded), with the ratio of their times.

The exponent is fitted twice, on the whole campaign and on its trial loop alone
(``manifest["trials_wall_s"]``: without worker start-up and identification, which are constant in N
and would flatten the fit).  It ends with the three lines ``scale exponent time: X`` (the largest of
the laws' exponents, both fits),
``peak memory at N=<target_n>: Y MB`` (the largest peak of the campaigns at that N; MB = 2^20 bytes)
and ``ratio runner/native per step at N=<step_n>: Z`` (runner with the native loop over the bare
C loop).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.bench_common import LAW_TOML, fmt_time, reps_for, slope, table, timed
from smcilc.cosim.io import dumps, loads

__all__ = ["SCALE", "ScaleConfig", "run_scale"]

TARGET_SECONDS = 60.0
TARGET_MEMORY_MB = 1024.0
TARGET_EXPONENT = 1.2
TARGET_RUNNER_BARE = 2.0
TARGET_ROBUST_SECONDS = 10.0
TARGET_MIMO_SECONDS = 10.0
"""A 2 x 2 plant: ``mimo_trials`` trials of norm-optimal ILC at N = ``mimo_n`` within this wall time."""
"""The laws for real plants: ``target_trials`` trials at N = ``target_n`` within this wall time."""
STEP_VARIANTS = ("runner_native", "runner_ctypes", "bare_c")
SINGLE_THREAD_ENV = {name: "1" for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}


@dataclass(frozen=True)
class ScaleConfig:
    """Sizes of one ``bench --scale`` run.

    Attributes
    ----------
    sizes : tuple of int
        Horizons N of the campaign table (the exponent is fitted over all of them).
    trials : int
        Trials of each campaign of the table.
    laws : tuple of str
        Laws of the table (keys of :data:`smcilc.cosim.bench_common.LAW_TOML`).
    target_n, target_trials : int
        The target campaign (SMC with observer).
    step_n : int
        N of the per-step comparison.
    rounds : int
        Interleaved rounds of the per-step comparison (medians are shown).
    min_block_s : float
        A variant is repeated within a round until one timed block lasts this long.
    fmu : str
        Bundled plant.
    fmi : int
        Its FMI version.
    robust_laws : tuple of str
        The laws for real plants measured beside the P law (keys of :data:`smcilc.cosim.bench_common.LAW_TOML`).
    robust_rounds : int
        Rounds of the side-by-side comparison at ``target_n`` (order alternating; medians).
    mimo_n, mimo_trials : int
        The MIMO campaign and its SISO twin (0: not run).
    """

    sizes: tuple[int, ...] = (1000, 10_000, 100_000)
    trials: int = 10
    laws: tuple[str, ...] = ("p", "smc_observer")
    target_n: int = 100_000
    target_trials: int = 100
    step_n: int = 20_000
    rounds: int = 7
    min_block_s: float = 0.1
    fmu: str = "injection_molding"
    fmi: int = 2
    robust_laws: tuple[str, ...] = ("qfilter", "model_inverse")
    robust_rounds: int = 2
    mimo_n: int = 10_000
    mimo_trials: int = 100


SCALE = ScaleConfig()


def _scenario_text(cfg: ScaleConfig, n: int, law: str, trials: int) -> str:
    return (f'name = "scale_{law}_{n}"\ntrials = {trials}\nhorizon = {n}\nseed = 1\n'
            f'[plant]\nbundled = "{cfg.fmu}"\nfmi = {cfg.fmi}\n[reference]\nkind = "paper_injection"\n'
            '[disturbance]\nkind = "paper_example2"\nseed = 7\n' + LAW_TOML[law])


def _peak_rss_mb(who: int = resource.RUSAGE_SELF) -> float:
    peak = resource.getrusage(who).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes on macOS, KiB on Linux


def campaign_child(scenario_path: str) -> dict:
    """Run one campaign (metrics only) in this process and return its cost; used by the child process."""
    from smcilc.cosim.campaign import run_campaign
    from smcilc.cosim.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    before = _peak_rss_mb()
    start = time.perf_counter()
    result = run_campaign(scenario, keep_signals=False)
    wall = time.perf_counter() - start
    ident, plant = result.manifest["identification"], result.manifest["plant"]
    master, worker = _peak_rss_mb(), _peak_rss_mb(resource.RUSAGE_CHILDREN)
    return {"N": scenario.horizon, "trials": scenario.trials, "wall_s": wall, "peak_rss_mb": master + worker,
            "peak_rss_master_mb": master, "peak_rss_worker_mb": worker, "rss_before_mb": before,
            "trials_run": result.summary["trials_run"], "loop_s": result.manifest["trials_wall_s"],
            "design_s": result.manifest["design_wall_s"],
            "update_loop_s": result.manifest["trials_wall_s"] - result.manifest["design_wall_s"],
            "initial_rms": result.summary["initial_rms"], "final_rms": result.summary["final_rms"],
            "structure": ident["structure"], "H_bytes": ident["H_bytes"], "identification_trials": ident["trials"],
            "trial_loop": plant["trial_loop"], "fmu_trials": result.manifest["fmu_trials"]}


def _mimo_text(n: int, trials: int) -> str:
    """The bundled ``two_axis_norm_optimal`` scenario at horizon ``n`` and ``trials`` trials."""
    from smcilc.cosim.scenario import bundled_scenarios

    text = bundled_scenarios()["two_axis_norm_optimal"].read_text(encoding="utf-8")
    head = f'name = "scale_mimo_{n}"\ntrials = {trials}\nhorizon = {n}\nseed = 1\n'
    return head + text[text.index("[plant]"):]


def _campaign(cfg: ScaleConfig, folder: Path, n: int, law: str, trials: int, single_thread: bool = False) -> dict:
    path = folder / f"scale_{law}_{n}_{trials}.toml"
    path.write_text(_mimo_text(n, trials) if law == "mimo_norm_optimal" else _scenario_text(cfg, n, law, trials),
                    encoding="utf-8")
    env = {**os.environ, **(SINGLE_THREAD_ENV if single_thread else {})}
    proc = subprocess.run([sys.executable, "-m", "smcilc.cosim.bench_scale", str(path)], capture_output=True, text=True,
                          env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"bench --scale: campaign {law} at N={n} failed:\n{proc.stderr.strip()}")
    label = law + (" (BLAS 1 thread)" if single_thread else "")
    return {"law": label, "single_thread_blas": single_thread, **loads(proc.stdout.strip().splitlines()[-1])}


def _step_costs(cfg: ScaleConfig, path: str, out) -> dict:
    from smcilc.cosim.fmi.floor import BareCLoop
    from smcilc.cosim.fmi.plant import FmuPlant

    n = cfg.step_n
    rng = np.random.default_rng(0)
    u, tau = rng.standard_normal((2, n))
    with FmuPlant(path, trial_loop="native") as native, FmuPlant(path, trial_loop="ctypes") as ctypes_plant:
        bare = BareCLoop(native)
        fns = {"runner_native": lambda: native.trial(u, tau), "runner_ctypes": lambda: ctypes_plant.trial(u, tau),
               "bare_c": lambda: bare.trial(u, tau)}
        outputs = {name: fn() for name, fn in fns.items()}
        for name, y in outputs.items():
            if y.tobytes() != outputs["runner_native"].tobytes():
                raise RuntimeError(f"bench --scale: {name} disagrees with the runner at N={n}")
        reps = {name: reps_for(fn, cfg.min_block_s) for name, fn in fns.items()}
        samples: dict[str, list[float]] = {name: [] for name in fns}
        names = list(fns)
        for r in range(cfg.rounds):
            for name in names[r % len(names):] + names[: r % len(names)]:
                samples[name].append(timed(fns[name], reps[name]))
    med = {name: float(np.median(s)) for name, s in samples.items()}
    per_step = {name: t / n for name, t in med.items()}
    ratios = {"runner_native/bare_c": med["runner_native"] / med["bare_c"],
              "runner_ctypes/bare_c": med["runner_ctypes"] / med["bare_c"],
              "runner_ctypes/runner_native": med["runner_ctypes"] / med["runner_native"]}
    print(f"\n== Per-step cost at N = {n}: median of {cfg.rounds} interleaved rounds (outputs bit-identical) ==",
          file=out)
    print(table(["variant", "per trial", "ns per step"],
                 [[name, fmt_time(med[name]), f"{per_step[name] * 1e9:.1f}"] for name in STEP_VARIANTS]), file=out)
    print("ratios: " + ", ".join(f"{k} {v:.3g}" for k, v in ratios.items()), file=out)
    return {"N": n, "median_s": med, "samples_s": samples, "reps": reps, "per_step_s": per_step, "ratios": ratios}


def _print_campaigns(rows: list[dict], title: str, out) -> None:
    print(f"\n== {title} ==", file=out)
    print(table(["law", "N", "trials", "wall", "trial loop", "peak memory", "H held", "ident. trials", "loop",
                  "RMS first -> last"],
                 [[r["law"], str(r["N"]), str(r["trials_run"]), f"{r['wall_s']:.2f} s", f"{r['loop_s']:.3f} s",
                   f"{r['peak_rss_mb']:.0f} MB",
                   f"{r['structure']} {r['H_bytes'] / 2**20:.2f} MB", str(r["identification_trials"]),
                   r["trial_loop"], f"{r['initial_rms']:.3g} -> {r['final_rms']:.3g}"] for r in rows]), file=out)


def _side_by_side(cfg: ScaleConfig, folder: Path, out) -> dict:
    """The P law and the laws for real plants at N = target_n, target_trials trials, in alternating rounds."""
    laws = ("p", *cfg.robust_laws)
    runs: dict[str, list[dict]] = {law: [] for law in laws}
    for r in range(cfg.robust_rounds):
        for law in laws if r % 2 == 0 else laws[::-1]:
            runs[law].append(_campaign(cfg, folder, cfg.target_n, law, cfg.target_trials))

    def median(law: str, key: str) -> float:
        return float(np.median([run[key] for run in runs[law]]))

    rows = {law: {"wall_s": median(law, "wall_s"), "loop_s": median(law, "loop_s"), "design_s": median(law, "design_s"),
                  "per_trial_s": median(law, "update_loop_s") / cfg.target_trials,
                  "wall_ratio_to_p": median(law, "wall_s") / median("p", "wall_s"),
                  "loop_ratio_to_p": median(law, "update_loop_s") / median("p", "update_loop_s"), "runs": runs[law]}
            for law in laws}
    print(f"\n== Laws for real plants beside the P law: {cfg.target_trials} trials at N = {cfg.target_n}, "
          f"{cfg.robust_rounds} alternating rounds, medians ==", file=out)
    print(table(["law", "wall", "trial loop", "of it design", "per trial", "wall / P", "per trial / P",
                  "RMS first -> last"],
                 [[law, f"{row['wall_s']:.2f} s", f"{row['loop_s']:.2f} s", f"{row['design_s']:.2f} s",
                   fmt_time(row["per_trial_s"]), f"{row['wall_ratio_to_p']:.2f}", f"{row['loop_ratio_to_p']:.2f}",
                   f"{row['runs'][0]['initial_rms']:.3g} -> {row['runs'][0]['final_rms']:.3g}"]
                  for law, row in rows.items()]), file=out)
    return rows


def _mimo_side_by_side(cfg: ScaleConfig, folder: Path, out) -> dict:
    """Norm-optimal ILC on the 2 x 2 stage and on this SISO plant at N = mimo_n (BLAS single-threaded)."""
    mimo = _campaign(cfg, folder, cfg.mimo_n, "mimo_norm_optimal", cfg.mimo_trials, single_thread=True)
    siso = _campaign(cfg, folder, cfg.mimo_n, "norm_optimal", cfg.mimo_trials, single_thread=True)
    _print_campaigns([mimo, siso], f"Several channels: norm-optimal ILC, {cfg.mimo_trials} trials at N = {cfg.mimo_n}, "
                                   "the 2 x 2 two-axis stage beside this SISO plant", out)
    return {"mimo": mimo, "siso": siso, "wall_ratio": mimo["wall_s"] / siso["wall_s"],
            "loop_ratio": mimo["loop_s"] / siso["loop_s"]}


def run_scale(out=sys.stdout, config: ScaleConfig | None = None) -> dict:
    """Run ``bench --scale``, print its tables and the three closing lines to ``out``; return the numbers.

    Parameters
    ----------
    out : file-like
        Where the tables go.
    config : ScaleConfig, optional
        Sizes (default :data:`SCALE`; the tests pass tiny ones).

    Returns
    -------
    dict
        Every measured number (JSON-able), with ``scale_exponent_time``, ``peak_memory_mb_at_target_n``
        and ``ratio_runner_native_per_step``.
    """
    import platform

    from smcilc.fmus.build import ensure_bundled_fmu

    cfg = config or SCALE
    start = time.perf_counter()
    path = str(ensure_bundled_fmu(cfg.fmu, cfg.fmi).path)
    print(f"smcilc bench --scale: {cfg.fmu} FMI {cfg.fmi}.0 ({path}), {platform.python_implementation()} "
          f"{platform.python_version()}, {platform.machine()}", file=out)
    report: dict = {"config": asdict(cfg), "fmu": path, "python": platform.python_version(),
                    "platform": platform.platform()}
    report["steps"] = _step_costs(cfg, path, out)
    with tempfile.TemporaryDirectory(prefix="smcilc-scale-") as tmp:
        rows = [_campaign(cfg, Path(tmp), n, law, cfg.trials) for law in (*cfg.laws, *cfg.robust_laws)
                for n in cfg.sizes]
        _print_campaigns(rows, f"Whole campaigns, {cfg.trials} trials each, one fresh process per campaign "
                               "(wall time of run_campaign; peak resident memory of the process)", out)
        target = _campaign(cfg, Path(tmp), cfg.target_n, "smc_observer", cfg.target_trials)
        target_1t = _campaign(cfg, Path(tmp), cfg.target_n, "smc_observer", cfg.target_trials, single_thread=True)
        _print_campaigns([target, target_1t], f"Target campaign: {cfg.target_trials} trials with observer at "
                                              f"N = {cfg.target_n}", out)
        robust = _side_by_side(cfg, Path(tmp), out) if cfg.robust_laws else {}
        channels = _mimo_side_by_side(cfg, Path(tmp), out) if cfg.mimo_n else {}

    def fit(key: str, sizes, laws=cfg.laws) -> dict[str, float]:
        return {law: slope(list(sizes), [next(r[key] for r in rows if r["law"] == law and r["N"] == n)
                                          for n in sizes]) for law in laws}

    top = sorted(cfg.sizes)[-2:]
    exponents, loop_exponents = fit("wall_s", cfg.sizes), fit("loop_s", cfg.sizes)
    local = fit("wall_s", top)
    print("fitted exponent vs N, whole campaign: " + ", ".join(f"{law} {e:.2f}" for law, e in exponents.items())
          + "; trial loop alone: " + ", ".join(f"{law} {e:.2f}" for law, e in loop_exponents.items())
          + f"; whole campaign between N={top[0]} and {top[1]} only: "
          + ", ".join(f"{law} {e:.2f}" for law, e in local.items()), file=out)
    robust_exponents = fit("update_loop_s", cfg.sizes, cfg.robust_laws)
    if robust_exponents:
        print("fitted exponent vs N, trial loop without the design of the laws for real plants: "
              + ", ".join(f"{law} {e:.2f}" for law, e in robust_exponents.items()), file=out)
    exponent = max(*exponents.values(), *loop_exponents.values())
    peak = max(r["peak_rss_mb"] for r in [*rows, target] if r["N"] == cfg.target_n)
    ratio = report["steps"]["ratios"]["runner_native/bare_c"]
    report.update(campaigns=rows, target=target, target_single_thread_blas=target_1t, exponents=exponents,
                  loop_exponents=loop_exponents, local_exponents=local,
                  scale_exponent_time=exponent, peak_memory_mb_at_target_n=peak, ratio_runner_native_per_step=ratio,
                  robust_laws=robust, robust_loop_exponents=robust_exponents, channels=channels,
                  wall_s=time.perf_counter() - start)

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    print("\n== Targets ==", file=out)
    print(f"{cfg.target_trials}-trial campaign with observer at N={cfg.target_n}: {target['wall_s']:.1f} s "
          f"(< {TARGET_SECONDS:g} s: {verdict(target['wall_s'] < TARGET_SECONDS)}), {target['peak_rss_mb']:.0f} MB "
          f"(< {TARGET_MEMORY_MB:g} MB: {verdict(target['peak_rss_mb'] < TARGET_MEMORY_MB)})", file=out)
    print(f"time exponent <= {TARGET_EXPONENT:g} from N={min(cfg.sizes)} to {max(cfg.sizes)}: {exponent:.2f} "
          f"({verdict(exponent <= TARGET_EXPONENT)})", file=out)
    print(f"runner within {TARGET_RUNNER_BARE:g}x of the bare C loop per step: {ratio:.2f} "
          f"({verdict(ratio <= TARGET_RUNNER_BARE)})", file=out)
    for law in cfg.robust_laws:
        row = robust[law]
        print(f"{law}: {cfg.target_trials} trials at N={cfg.target_n}: {row['wall_s']:.1f} s (< "
              f"{TARGET_ROBUST_SECONDS:g} s: {verdict(row['wall_s'] < TARGET_ROBUST_SECONDS)}), "
              f"{row['wall_ratio_to_p']:.2f}x the P law's wall time, {row['loop_ratio_to_p']:.2f}x its cost per trial "
              f"(design {row['design_s']:.2f} s)",
              file=out)
    if channels:
        mimo = channels["mimo"]
        print(f"2 x 2 norm-optimal: {cfg.mimo_trials} trials at N={cfg.mimo_n}: {mimo['wall_s']:.1f} s (< "
              f"{TARGET_MIMO_SECONDS:g} s: {verdict(mimo['wall_s'] < TARGET_MIMO_SECONDS)}), {mimo['peak_rss_mb']:.0f} "
              f"MB, {channels['wall_ratio']:.2f}x the SISO campaign's wall time, {channels['loop_ratio']:.2f}x its "
              "trial loop", file=out)
    print(f"bench wall time: {report['wall_s']:.1f} s", file=out)
    print(f"scale exponent time: {exponent:.2f}", file=out)
    print(f"peak memory at N={cfg.target_n}: {peak:.0f} MB", file=out)
    print(f"ratio runner/native per step at N={cfg.step_n}: {ratio:.2f}", file=out)
    return report


if __name__ == "__main__":  # the child process of one campaign: python -m smcilc.cosim.bench_scale SCENARIO
    print(dumps(campaign_child(sys.argv[1]), indent=None))
