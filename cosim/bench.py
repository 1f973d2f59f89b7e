"""Benchmark of the ILC master: ``smcilc bench [--quick | --scale] [--json PATH]``.

On one FMU (``injection_molding``, FMI 2.0, h = 1 by default) it measures
side by side, interleaved in rounds so that machine noise hits every variant
alike, the cost of one trial of N samples for

(a) ``raw``: a bare ctypes loop calling the FMU's set-input, doStep and
    get-output C functions directly, with preallocated arguments and no status
    checks -- the floor for any Python master;
(a') ``raw_argtypes``: the same loop through fmpy's ``dll.fmi2SetReal`` etc.,
    whose argtypes convert every argument on every call;
(b) ``runner``: :meth:`smcilc.cosim.fmi.plant.FmuPlant.trial` (status checks, restart,
    non-finite check included) with its native trial loop, and ``runner_ctypes``, the same
    with the ctypes loop (the runner before the native loop);
(b') ``bare_c``: a C loop over the same FMU functions without status checks, the floor
    for this FMU;
(c) ``simulate_fmu``: :func:`fmpy.simulate_fmu` called once per trial with an
    input signal, the approach a new fmpy user writes first;
(d) ``lifted``: the lifted model ``y = H u + omega`` with Toeplitz operators, the
    arithmetic alone;

then whole campaigns of every law on the FMU (runner), on the raw loop and on
the lifted model, how campaign cost grows with N and with the number of
trials (fitted log-log slopes), the cost of one ILC update of each law versus
N, and the peak memory of a campaign with and without kept signals.

The last printed line is ``ratio runner/raw per step at N=2000: <ratio>``.  ``--scale`` runs
:func:`smcilc.cosim.bench_scale.run_scale` instead (long trials, N up to 10^5).
"""

from __future__ import annotations

import gc
import math
import platform
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from smcilc.cosim.bench_common import LAW_TOML, fmt_time, reps_for, slope, table, timed
from smcilc.cosim.fmi.floor import BareCLoop, RawLoop, simulate_fmu_trial
from smcilc.cosim.io import write_json

__all__ = ["BenchConfig", "FULL", "QUICK", "bench", "run_bench"]

VARIANTS = ("raw", "raw_simple", "raw_argtypes", "runner", "runner_ctypes", "bare_c", "simulate_fmu", "lifted")
LAWS = ("p", "armstrong", "smc", "smc_observer", "norm_optimal")
TARGET_RUNNER_RAW = 1.25
TARGET_SIMULATE_RUNNER = 10.0
TARGET_ISOLATION_OVERHEAD = 0.10  # the FMU in a worker process may cost at most 10 % more per trial
@dataclass(frozen=True)
class BenchConfig:
    """Sizes and repetitions of one benchmark run.

    Attributes
    ----------
    sizes : tuple of int
        Trial lengths N of the trial-cost table.
    rounds : int
        Interleaved rounds per N (the table shows medians over rounds).
    min_block_s : float
        A variant is repeated within a round until one timed block lasts this long.
    simulate_max_n, simulate_rounds : int
        ``simulate_fmu`` is measured for N up to this size, in this many rounds (one round above N = 2000).
    lifted_max_n : int
        The lifted (Toeplitz) model is measured for N up to this size.
    campaign_n, campaign_trials : int
        Horizon and trial count of the per-law campaigns.
    scaling_n : tuple of int
        Horizons of the campaign-cost-versus-N fit (P law, ``scaling_n_trials`` trials).
    scaling_trials : tuple of int
        Trial counts of the campaign-cost-versus-K fit (P law, N = ``scaling_trials_n``).
    update_sizes, update_sizes_quadratic : tuple of int
        N of the per-update costs: O(N) laws, and laws that apply H (observer, norm-optimal).
    memory_n, memory_trials : int
        Campaign whose tracemalloc peak is measured with and without kept signals.
    isolation_sizes : tuple of int
        N of the isolation overhead: the FMU in a worker process vs in this process, per trial.
    isolation_rounds : int
        Interleaved rounds of the isolation overhead (medians; each round one block per variant).
    fmu : str
        Bundled plant.
    fmi : int
        FMI version of the bundled plant.
    """

    sizes: tuple[int, ...] = (11, 200, 2000, 20000)
    rounds: int = 7
    min_block_s: float = 0.05
    simulate_max_n: int = 20000
    simulate_rounds: int = 3
    lifted_max_n: int = 20000
    campaign_n: int = 200
    campaign_trials: int = 500
    scaling_n: tuple[int, ...] = (11, 200, 2000, 20000)
    scaling_n_trials: int = 50
    scaling_trials: tuple[int, ...] = (50, 100, 200, 500)
    scaling_trials_n: int = 200
    update_sizes: tuple[int, ...] = (11, 200, 2000, 20000)
    update_sizes_quadratic: tuple[int, ...] = (11, 200, 2000, 5000)
    memory_n: int = 2000
    memory_trials: int = 500
    isolation_sizes: tuple[int, ...] = (200, 2000)
    isolation_rounds: int = 15
    fmu: str = "injection_molding"
    fmi: int = 2


FULL = BenchConfig()
QUICK = BenchConfig(rounds=3, min_block_s=0.02, simulate_max_n=2000, simulate_rounds=2, lifted_max_n=2000,
                    scaling_n=(11, 200, 2000), scaling_n_trials=20,
                    update_sizes_quadratic=(11, 200, 2000), memory_n=200, isolation_rounds=7)


# -- the plants being compared ----------------------------------------------------------------------------
class _LiftedPlant:
    """The lifted model ``y = H u + Htau tau + H0 x0`` of a linear plant spec (Toeplitz operators).

    Parameters
    ----------
    spec : PlantSpec
        A discrete linear plant spec.
    n : int
        Trial length.
    """

    def __init__(self, spec, n: int) -> None:
        from smcilc.cosim.ilc.lifted import ToeplitzOperator, free_response_matrix, markov_parameters

        self.spec = spec
        self.H = ToeplitzOperator(markov_parameters(spec.A, spec.Bu, spec.C, n))
        self.H_tau = ToeplitzOperator(markov_parameters(spec.A, spec.Btau, spec.C, n))
        self.omega0 = free_response_matrix(spec.A, spec.C, n) @ spec.x0
        self.start_time, self.step_size = 0.0, float(spec.sample_time)

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int = 0) -> np.ndarray:
        """``H u + Htau tau + H0 x0`` (two Toeplitz products)."""
        y = self.H @ u + self.omega0
        if tau is not None:
            y += self.H_tau @ tau
        return y

    def info(self):
        """A :class:`~smcilc.cosim.fmi.plant.FmuInfo` describing the numpy model."""
        from smcilc.cosim.fmi.plant import FmuInfo

        return FmuInfo(path="(lifted model)", sha256="", fmi_version="-", model_name=self.spec.name,
                       step_size=self.step_size, restart_method="none", can_get_set_state=False)


class _TimedPlant:
    """Proxy that adds up the time spent in ``trial`` (the rest of a campaign is the master)."""

    def __init__(self, plant) -> None:
        self._plant = plant
        self.seconds = 0.0
        self.trials = 0

    def trial(self, u, tau=None, k=0):
        start = time.perf_counter()
        try:
            return self._plant.trial(u, tau, k)
        finally:
            self.seconds += time.perf_counter() - start
            self.trials += 1

    def __getattr__(self, name):
        return getattr(self._plant, name)


def _fmt_ratio(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.3g}"


# -- sections ----------------------------------------------------------------------------------------------
def _trial_costs(cfg: BenchConfig, plant, ctypes_plant, path: str, spec, out) -> dict:
    raws = {name: RawLoop(plant, mode) for name, mode in
            (("raw", "floor"), ("raw_simple", "simple"), ("raw_argtypes", "argtypes"))}
    raws["bare_c"] = BareCLoop(plant)
    rng = np.random.default_rng(0)
    results: dict = {}
    for n in cfg.sizes:
        u, tau = rng.standard_normal((2, n))
        lifted = None
        if n <= cfg.lifted_max_n:
            lifted = _LiftedPlant(spec, n)
            omega = lifted.H_tau @ tau + lifted.omega0  # the lifted model's omega for this draw
        fns: dict[str, Callable[[], np.ndarray]] = {
            **{name: (lambda u=u, tau=tau, loop=loop: loop.trial(u, tau)) for name, loop in raws.items()},
            "runner": lambda u=u, tau=tau: plant.trial(u, tau),
            "runner_ctypes": lambda u=u, tau=tau: ctypes_plant.trial(u, tau),
        }
        if n <= cfg.simulate_max_n:
            fns["simulate_fmu"] = lambda u=u, tau=tau: simulate_fmu_trial(path, plant.step_size, u, tau)
        if lifted is not None:
            fns["lifted"] = lambda u=u, H=lifted.H, omega=omega: H @ u + omega
        reference = plant.trial(u, tau)
        agreement = {}
        for name, fn in fns.items():
            y = fn()
            agreement[name] = float(np.max(np.abs(y - reference)) / max(1.0, float(np.max(np.abs(reference)))))
            if (name in raws or name == "runner_ctypes") and agreement[name] != 0.0:
                raise RuntimeError(f"bench: {name} loop disagrees with the runner at N={n}")
        reps = {name: 1 if name == "simulate_fmu" else reps_for(fn, cfg.min_block_s) for name, fn in fns.items()}
        samples: dict[str, list[float]] = {name: [] for name in fns}
        names = list(fns)
        for r in range(cfg.rounds):
            order = names[r % len(names):] + names[: r % len(names)]
            for name in order:
                if name == "simulate_fmu" and r >= (cfg.simulate_rounds if n <= 2000 else 1):
                    continue
                samples[name].append(timed(fns[name], reps[name]))
        med = {name: float(np.median(s)) for name, s in samples.items()}
        results[n] = {"median_s": med, "samples_s": samples, "reps": reps, "max_rel_diff_vs_runner": agreement}
        del lifted, fns
        gc.collect()
    return results


def _print_trial_costs(results: dict, cfg: BenchConfig, out) -> None:
    rows, ratio_rows = [], []
    for n, res in results.items():
        med = res["median_s"]

        def per_step(name, med=med, n=n):
            return med[name] / n if name in med else None

        rows.append([str(n)] + [fmt_time(med.get(v)) for v in VARIANTS]
                    + [f"{per_step(v) * 1e9:.1f}" if per_step(v) else "-" for v in ("raw", "runner", "bare_c")])
        r = {
            "runner/raw": med["runner"] / med["raw"],
            "runner/bare_c": med["runner"] / med["bare_c"],
            "runner_ctypes/runner": med["runner_ctypes"] / med["runner"],
            "runner/raw_simple": med["runner"] / med["raw_simple"],
            "runner/raw_argtypes": med["runner"] / med["raw_argtypes"],
            "simulate_fmu/runner": med["simulate_fmu"] / med["runner"] if "simulate_fmu" in med else None,
            "runner/lifted": med["runner"] / med["lifted"] if "lifted" in med else None,
        }
        res["ratios"] = r
        ratio_rows.append([str(n)] + [_fmt_ratio(v) for v in r.values()])
    print(f"\n== Trial cost: median per trial over {cfg.rounds} interleaved rounds "
          f"(simulate_fmu: {cfg.simulate_rounds} rounds, 1 above N=2000, N <= {cfg.simulate_max_n}; "
          f"lifted: N <= {cfg.lifted_max_n}) ==", file=out)
    print(table(["N", *VARIANTS, "raw ns/step", "runner ns/step", "bare_c ns/step"], rows), file=out)
    print("\n== Ratios measured side by side (same rounds) ==", file=out)
    header = ["N", "runner/raw", "runner/bare_c", "runner_ctypes/runner", "runner/raw_simple", "runner/raw_argtypes",
              "simulate_fmu/runner", "runner/lifted"]
    print(table(header, ratio_rows), file=out)


def _write_scenarios(folder: Path, cfg: BenchConfig, n: int, trials: int, laws=LAWS) -> dict:
    paths = {}
    for law in laws:
        text = (f'name = "bench_{law}"\ntrials = {trials}\nhorizon = {n}\nseed = 1\n'
                f'[plant]\nbundled = "{cfg.fmu}"\nfmi = {cfg.fmi}\n'
                '[reference]\nkind = "paper_injection"\n'
                '[disturbance]\nkind = "paper_example2"\nseed = 7\n' + LAW_TOML[law])
        path = folder / f"bench_{law}_{n}_{trials}.toml"
        path.write_text(text, encoding="utf-8")
        paths[law] = path
    return paths


def _identification(lifted: _LiftedPlant):
    """An :class:`~smcilc.cosim.ilc.identify.Identification` from the spec (no FMU identification trials)."""
    from smcilc.cosim.ilc.identify import Identification

    return Identification(H=lifted.H, free_response=lifted.omega0, amplitude=1.0, h0=float(lifted.H.markov[0]),
                          repeatability=0.0, superposition_error=0.0, prediction_error=0.0, causality_error=0.0,
                          toeplitz_error=0.0, trials=0)


def _campaign(scenario_path: Path, plant, ident, keep_signals: bool = True) -> dict:
    from smcilc.cosim.campaign import run_campaign
    from smcilc.cosim.scenario import load_scenario

    timed_plant = _TimedPlant(plant)
    start = time.perf_counter()
    result = run_campaign(load_scenario(scenario_path), plant=timed_plant, identification=ident,
                          keep_signals=keep_signals)
    wall = time.perf_counter() - start
    trials_run = int(np.count_nonzero(np.isfinite(result.metrics["rms"])))
    return {"wall_s": wall, "plant_s": timed_plant.seconds, "plant_trials": timed_plant.trials,
            "trials_run": trials_run, "final_rms": result.summary["final_rms"]}


def _campaigns(cfg: BenchConfig, plant, spec, trial_results: dict, folder: Path, out) -> list[dict]:
    n, trials = cfg.campaign_n, cfg.campaign_trials
    lifted = _LiftedPlant(spec, n)
    ident = _identification(lifted)
    paths = _write_scenarios(folder, cfg, n, trials)
    raw = RawLoop(plant, "floor")
    per_trial_sim = trial_results.get(n, {}).get("median_s", {}).get("simulate_fmu")
    if per_trial_sim is None:  # N not in the trial table: time a few simulate_fmu trials here
        rng = np.random.default_rng(1)
        u, tau = rng.standard_normal((2, n))
        per_trial_sim = float(np.median([timed(lambda: simulate_fmu_trial(str(plant.path), plant.step_size,
                                                                            u, tau), 1) for _ in range(3)]))
    rows, records = [], []
    for law in LAWS:
        rec = {"law": law, "N": n, "trials": trials}
        for name, p in (("runner", plant), ("raw", raw), ("lifted", lifted)):
            rec[name] = _campaign(paths[law], p, ident)
        fmu_trials = rec["runner"]["plant_trials"]
        rec["simulate_fmu_estimate_s"] = fmu_trials * per_trial_sim
        rec["runner_over_raw"] = rec["runner"]["wall_s"] / rec["raw"]["wall_s"]
        rec["simulate_over_runner"] = rec["simulate_fmu_estimate_s"] / rec["runner"]["wall_s"]
        master = rec["runner"]["wall_s"] - rec["runner"]["plant_s"]
        rec["master_share"] = master / rec["runner"]["wall_s"]
        records.append(rec)
        rows.append([law, str(fmu_trials), fmt_time(rec["runner"]["wall_s"]), fmt_time(rec["raw"]["wall_s"]),
                     fmt_time(rec["lifted"]["wall_s"]), fmt_time(rec["simulate_fmu_estimate_s"]),
                     _fmt_ratio(rec["runner_over_raw"]), _fmt_ratio(rec["simulate_over_runner"]),
                     fmt_time(master / trials), f"{100 * rec['master_share']:.0f}%",
                     f"{rec['runner']['final_rms']:.3g}"])
    print(f"\n== Whole campaigns: {trials} trials, N = {n} (H from the spec, no identification trials; "
          "simulate_fmu = FMU trials x its median per-trial time, an estimate) ==", file=out)
    print(table(["law", "FMU trials", "runner", "raw loop", "lifted", "simulate_fmu est.", "runner/raw",
                  "simulate_fmu/runner", "master/trial", "master share", "final rms"], rows), file=out)
    return records


def _scaling(cfg: BenchConfig, plant, spec, folder: Path, out) -> dict:
    vs_n, vs_k = [], []
    for n in cfg.scaling_n:
        lifted = _LiftedPlant(spec, n)
        path = _write_scenarios(folder, cfg, n, cfg.scaling_n_trials, laws=("p",))["p"]
        vs_n.append({"N": n, "trials": cfg.scaling_n_trials, **_campaign(path, plant, _identification(lifted))})
        del lifted
        gc.collect()
    lifted = _LiftedPlant(spec, cfg.scaling_trials_n)
    ident = _identification(lifted)
    for k in cfg.scaling_trials:
        path = _write_scenarios(folder, cfg, cfg.scaling_trials_n, k, laws=("p",))["p"]
        vs_k.append({"N": cfg.scaling_trials_n, "trials": k, **_campaign(path, plant, ident)})
    big = [r for r in vs_n if r["N"] >= 200]
    slope_n = slope([r["N"] for r in big], [r["wall_s"] for r in big])
    slope_k = slope([r["trials"] for r in vs_k], [r["wall_s"] for r in vs_k])
    print("\n== Campaign cost scaling (P law on the FMU, H given) ==", file=out)
    rows = [[str(r["N"]), str(r["trials"]), fmt_time(r["wall_s"]), fmt_time(r["wall_s"] / r["trials"]),
             f"{r['wall_s'] / (r['trials'] * r['N']) * 1e9:.0f}"] for r in vs_n + vs_k]
    print(table(["N", "trials", "campaign", "per trial", "ns per sample"], rows), file=out)
    print(f"fitted log-log slope: campaign cost ~ N^{slope_n:.2f} (N >= 200, {cfg.scaling_n_trials} trials), "
          f"~ K^{slope_k:.2f} (N = {cfg.scaling_trials_n})", file=out)
    return {"vs_N": vs_n, "vs_trials": vs_k, "slope_N": slope_n, "slope_trials": slope_k}


def _update_laws(spec, n: int):
    """Fresh instances of every law for horizon ``n`` (norm-optimal construction timed separately)."""
    from smcilc.cosim.ilc.laws import ArmstrongIlc, NormOptimalIlc, PIlc, SmcIlc
    from smcilc.cosim.ilc.lifted import ToeplitzOperator, markov_parameters
    from smcilc.cosim.ilc.observer import DisturbanceObserver

    laws = {"p": lambda: PIlc(0.5), "armstrong": lambda: ArmstrongIlc(0.5, 0.5),
            "smc": lambda: SmcIlc(0.5, 0.5, switching="lyapunov")}
    quadratic = {}
    H = None

    def h_matrix():
        nonlocal H
        if H is None:
            H = ToeplitzOperator(markov_parameters(spec.A, spec.Bu, spec.C, n))
        return H

    quadratic["smc_observer"] = lambda: SmcIlc(0.5, 0.5, switching="lyapunov",
                                               observer=DisturbanceObserver(h_matrix(), 0.2), l=0.1)
    quadratic["norm_optimal"] = lambda: NormOptimalIlc(h_matrix(), 1.0, 1e-6)
    return laws, quadratic


def _updates(cfg: BenchConfig, spec, out) -> dict:
    sizes = sorted(set(cfg.update_sizes) | set(cfg.update_sizes_quadratic))
    results: dict = {law: {} for law in LAWS}
    setup: dict = {}
    rng = np.random.default_rng(2)
    for n in sizes:
        linear, quadratic = _update_laws(spec, n)
        chosen = {**({k: v for k, v in linear.items()} if n in cfg.update_sizes else {}),
                  **(quadratic if n in cfg.update_sizes_quadratic else {})}
        e = rng.standard_normal(n)
        for law, make in chosen.items():
            start = time.perf_counter()
            obj = make()
            setup.setdefault(law, {})[n] = time.perf_counter() - start
            def step(obj=obj, e=e):
                return obj.update(e)

            reps = reps_for(step, cfg.min_block_s / 2)
            results[law][n] = float(np.median([timed(step, reps) for _ in range(max(3, cfg.rounds))]))
        del linear, quadratic, chosen
        gc.collect()
    slopes = {}
    rows = []
    for law in LAWS:
        pts = {n: t for n, t in results[law].items() if n >= 200}
        slopes[law] = slope(list(pts), list(pts.values()))
        rows.append([law] + [fmt_time(results[law].get(n)) for n in sizes] + [f"{slopes[law]:.2f}",
                     fmt_time(max(setup[law].values())) if law == "norm_optimal" else "-"])
    print("\n== ILC update cost per trial vs N (median; slope fitted on N >= 200; O(N) for p/armstrong/smc, "
          "O(N log N) with observer (Toeplitz H); norm-optimal: Cholesky factor once for N <= 1000, "
          "else matrix-free CG) ==", file=out)
    print(table(["law", *(f"N={n}" for n in sizes), "slope", "factorise once"], rows), file=out)
    return {"seconds": results, "setup_s": setup, "slopes": slopes}


def _memory(cfg: BenchConfig, plant, spec, folder: Path, out) -> dict:
    n, k = cfg.memory_n, cfg.memory_trials
    ident = _identification(_LiftedPlant(spec, n))
    path = _write_scenarios(folder, cfg, n, k, laws=("smc",))["smc"]
    res = {}
    for keep in (True, False):
        gc.collect()
        tracemalloc.start()
        try:
            _campaign(path, plant, ident, keep_signals=keep)
            res[keep] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    signals_bytes = 5 * n * k * 8
    print(f"\n== Campaign memory (SMC law, N = {n}, {k} trials, tracemalloc peak; H and the FMU allocated "
          "before) ==", file=out)
    print(table(["keep_signals", "peak", "5 signals x N x K x 8 B"],
                 [["True", f"{res[True] / 2**20:.1f} MiB", f"{signals_bytes / 2**20:.1f} MiB"],
                  ["False", f"{res[False] / 2**20:.1f} MiB", "-"]]), file=out)
    return {"N": n, "trials": k, "peak_bytes_keep_signals": res[True], "peak_bytes_metrics_only": res[False],
            "signals_bytes_expected": signals_bytes}


def _isolation(cfg: BenchConfig, spec, folder: Path, out) -> dict:
    """What isolating the FMU in a worker process costs per trial, for both mechanisms, side by side.

    (a) The plant behind a per-trial channel (:class:`~smcilc.cosim.fmi.worker.WorkerPlant`): one round trip per
    FMU trial.  (b) The whole campaign in the worker, results in shared memory (:mod:`smcilc.cosim.isolation`, the
    mechanism ``smcilc run`` uses): compared by the time of the trial loop of equal campaigns.
    """
    from smcilc.cosim.campaign import run_campaign
    from smcilc.cosim.fmi.worker import WorkerPlant, open_plant
    from smcilc.cosim.scenario import load_scenario

    starts = []
    for _ in range(3):
        path = _write_scenarios(folder, cfg, max(cfg.isolation_sizes), 1, laws=("p",))["p"]
        start = time.perf_counter()
        WorkerPlant(load_scenario(path)).close()
        starts.append(time.perf_counter() - start)
    rows, results = [], {}
    rng = np.random.default_rng(0)
    for n in cfg.isolation_sizes:
        scenario = load_scenario(_write_scenarios(folder, cfg, n, cfg.campaign_trials, laws=("p",))["p"])
        ident = _identification(_LiftedPlant(spec, n))
        with open_plant(scenario) as local, WorkerPlant(scenario, capacity=n) as remote:
            u, tau = rng.standard_normal((2, n))
            if not np.array_equal(local.trial(u, tau), remote.trial(u, tau)):
                raise RuntimeError(f"bench: the worker's trial differs from the in-process one at N={n}")
            fns = {"in_process": lambda u=u, tau=tau: local.trial(u, tau),
                   "channel": lambda u=u, tau=tau: remote.trial(u, tau)}
            reps = max(reps_for(fn, cfg.min_block_s) for fn in fns.values())
            samples: dict[str, list[float]] = {name: [] for name in (*fns, "campaign_in_process", "campaign_worker")}
            for r in range(cfg.isolation_rounds):
                for name in (list(fns) if r % 2 == 0 else list(fns)[::-1]):
                    samples[name].append(timed(fns[name], reps))
                runs = (("campaign_in_process",
                         lambda s=scenario, i=ident: run_campaign(s, plant=local, identification=i)),
                        ("campaign_worker",
                         lambda s=scenario, i=ident: run_campaign(s, plant=remote, identification=i)))
                for name, run in (runs if r % 2 == 0 else runs[::-1]):
                    result = run()
                    samples[name].append(result.manifest["trials_wall_s"] / result.summary["trials_run"])
        med = {name: float(np.median(v)) for name, v in samples.items()}
        results[n] = {"median_s": med, "samples_s": samples, "reps": reps, "trials": cfg.campaign_trials,
                      "channel_overhead": med["channel"] / med["in_process"] - 1.0,
                      "worker_overhead": med["campaign_worker"] / med["campaign_in_process"] - 1.0}
        rows.append([str(n), fmt_time(med["in_process"]), fmt_time(med["channel"]),
                     f"{100 * results[n]['channel_overhead']:+.1f} %", fmt_time(med["campaign_in_process"]),
                     fmt_time(med["campaign_worker"]), f"{100 * results[n]['worker_overhead']:+.1f} %"])
    print(f"\n== Isolation (median of {cfg.isolation_rounds} interleaved rounds): (a) per-trial channel, one round "
          "trip per FMU trial; (b) the campaign in the worker, results in shared memory (used by smcilc run): "
          f"trial-loop time per campaign trial, P law, {cfg.campaign_trials} trials ==", file=out)
    print(table(["N", "FMU trial", "via channel", "(a) overhead", "campaign trial", "in worker",
                  "(b) overhead"], rows), file=out)
    print(f"worker start (process, imports, open and check the FMU): median {fmt_time(float(np.median(starts)))}, "
          "once per campaign", file=out)
    return {"sizes": results, "worker_start_s": starts}


# -- entry points ------------------------------------------------------------------------------------------
def run_bench(quick: bool = False, out=sys.stdout, config: BenchConfig | None = None) -> dict:
    """Run the benchmark, print its tables to ``out`` and return the numbers.

    Parameters
    ----------
    quick : bool
        Fewer rounds and smaller campaigns (finishes within a minute).
    out : file-like
        Where the tables go.
    config : BenchConfig, optional
        Explicit sizes (overrides ``quick``); used by the tests with tiny sizes.

    Returns
    -------
    dict
        Every measured number (JSON-able), including
        ``ratio_runner_raw_per_step_n2000``.
    """
    from smcilc.cosim.fmi.plant import FmuPlant
    from smcilc.fmus.build import ensure_bundled_fmu
    from smcilc.fmus.spec import bundled_spec_paths, load_spec

    cfg = config or (QUICK if quick else FULL)
    start = time.perf_counter()
    spec = load_spec(bundled_spec_paths()[cfg.fmu])
    if not spec.is_discrete:
        raise ValueError(f"bench: plant {cfg.fmu!r} is not discrete linear; the lifted variant needs A, Bu, C")
    path = str(ensure_bundled_fmu(cfg.fmu, cfg.fmi).path)
    print(f"smcilc bench{' --quick' if quick and config is None else ''}: {cfg.fmu} FMI {cfg.fmi}.0 ({path}), "
          f"{platform.python_implementation()} {platform.python_version()}, {platform.machine()}", file=out)
    report: dict = {"config": asdict(cfg), "fmu": path, "python": platform.python_version(),
                    "platform": platform.platform()}
    with FmuPlant(path) as plant, FmuPlant(path, trial_loop="ctypes") as ctypes_plant, \
            tempfile.TemporaryDirectory(prefix="smcilc-bench-") as tmp:
        for p in (plant, ctypes_plant):
            p.trial(np.zeros(1))  # from here on every runner trial restarts, whatever ran before it
        report["fmu_restart"] = plant.restart_method
        report["trial_loop"] = plant.trial_loop
        trials = _trial_costs(cfg, plant, ctypes_plant, path, spec, out)
        _print_trial_costs(trials, cfg, out)
        report["trial"] = {str(n): r for n, r in trials.items()}
        report["campaigns"] = _campaigns(cfg, plant, spec, trials, Path(tmp), out)
        report["scaling"] = _scaling(cfg, plant, spec, Path(tmp), out)
        report["updates"] = _updates(cfg, spec, out)
        report["memory"] = _memory(cfg, plant, spec, Path(tmp), out)
        report["isolation"] = _isolation(cfg, spec, Path(tmp), out)
    n_ratio = 2000 if 2000 in trials else max(trials)
    med = trials[n_ratio]["median_s"]
    ratio = med["runner"] / med["raw"]
    sim = [r["ratios"]["simulate_fmu/runner"] for r in trials.values() if r["ratios"]["simulate_fmu/runner"]]
    report["ratio_runner_raw_per_step_n2000"] = ratio
    report["wall_s"] = time.perf_counter() - start
    print("\n== Targets ==", file=out)
    print(f"runner <= {TARGET_RUNNER_RAW}x raw per step at N={n_ratio}: {ratio:.2f} "
          f"({'met' if ratio <= TARGET_RUNNER_RAW else 'NOT met'})", file=out)
    if sim:
        print(f"runner >= {TARGET_SIMULATE_RUNNER:g}x faster than simulate_fmu per trial: smallest ratio "
              f"{min(sim):.3g} ({'met' if min(sim) >= TARGET_SIMULATE_RUNNER else 'NOT met'})", file=out)
    for n, row in report["isolation"]["sizes"].items():
        overhead = row["worker_overhead"]
        print(f"isolation overhead per trial <= {100 * TARGET_ISOLATION_OVERHEAD:.0f} % at N={n}: "
              f"{100 * overhead:.1f} % ({'met' if overhead <= TARGET_ISOLATION_OVERHEAD else 'NOT met'})", file=out)
    print(f"bench wall time: {report['wall_s']:.1f} s", file=out)
    print(f"ratio runner/raw per step at N={n_ratio}: {ratio:.2f}", file=out)
    return report


def bench(quick: bool = False, scale: bool = False, json_path: str | Path | None = None) -> dict:
    """What ``smcilc bench`` runs (its options are defined once, in :mod:`smcilc.cosim.cli`).

    Parameters
    ----------
    quick : bool
        Fewer rounds and sizes.
    scale : bool
        Long trials instead (:func:`smcilc.cosim.bench_scale.run_scale`).
    json_path : str or Path, optional
        Also save every measured number there as JSON.

    Returns
    -------
    dict
        The report: every measured number.
    """
    if scale:
        from smcilc.cosim.bench_scale import run_scale

        report = run_scale()
    else:
        report = run_bench(quick=quick)
    if json_path:
        write_json(json_path, report)
    return report
