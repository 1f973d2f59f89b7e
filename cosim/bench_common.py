"""What ``smcilc bench`` and ``smcilc bench --scale`` share: timing, the log-log fit, tables, the laws' scenarios."""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable

import numpy as np

__all__ = ["LAW_TOML", "fmt_time", "reps_for", "slope", "table", "timed"]

# Explicit gains: with gamma = "auto" (Theorem 3 from trial 0) the P, Armstrong and SMC laws diverge on
# this plant within a few trials at N >= 200 and the campaign stops early; gamma = 0.01 runs every trial.
#: The ``[law]`` (and ``[observer]``) sections of the benchmarked campaigns, by law.
LAW_TOML = {
    "p": '[law]\nkind = "p"\ngamma = 0.01\n',
    "armstrong": '[law]\nkind = "armstrong"\nalpha = 0.5\ngamma = 0.01\n',
    "smc": '[law]\nkind = "smc"\nalpha = 0.5\nswitching = "lyapunov"\ngamma = 0.01\n',
    "smc_observer": '[law]\nkind = "smc"\nalpha = 0.5\nswitching = "lyapunov"\ngamma = 0.01\n'
    '[observer]\ngains = 0.2\nz0 = "zero"\nl = 0.01\n',
    "norm_optimal": '[law]\nkind = "norm_optimal"\nq_weight = 1.0\nr_weight = 1e-6\n',
    # the laws for real plants, designed as given (no design search: the bench times the law, not its design);
    # on the injection plant the 32-tap inverse with gain 0.5 and Q at half Nyquist is monotone
    "qfilter": '[law]\nkind = "qfilter"\nlearning_filter = "inverse"\ninverse_taps = 32\nlearning_gain = 0.5\n'
    'q_cutoff = 0.5\n',
    "model_inverse": '[law]\nkind = "model_inverse"\nlearning_rate = 0.5\n',
}


def timed(fn: Callable[[], object], reps: int) -> float:
    """Mean wall time of ``reps`` calls, garbage collection off (as timeit does)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        for _ in range(reps):
            fn()
        return (time.perf_counter() - start) / reps
    finally:
        if enabled:
            gc.enable()


def reps_for(fn: Callable[[], object], min_block_s: float, cap: int = 10_000) -> int:
    """Repetitions so that one timed block lasts at least ``min_block_s``."""
    once = timed(fn, 1)
    return int(min(cap, max(1, math.ceil(min_block_s / max(once, 1e-9)))))


def slope(xs, ys) -> float:
    """Fitted log-log slope of ``ys`` against ``xs`` (``nan`` for fewer than two points)."""
    if len(xs) < 2:
        return math.nan
    return float(np.polyfit(np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float)), 1)[0])


def table(header: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with right-aligned columns (numbers)."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows, strict=True)]
    lines = ["  ".join(str(c).rjust(w) for c, w in zip(r, widths, strict=True)) for r in [header, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def fmt_time(seconds: float | None) -> str:
    """A duration with three significant digits in s, ms, us or ns (``-`` when unknown)."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds / 1e-9:.3g} ns"
