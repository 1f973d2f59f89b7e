"""The constrained norm-optimal rows of ``smcilc bench --scale`` alone (issue 23).

``python benchmarks/constrained_rows.py``: :func:`smcilc.cosim.bench_scale.constrained_rows` with the default
sizes (N = 1e3, 1e4; 10 trials, 2 alternating rounds), without the rest of the benchmark.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from smcilc.cosim.bench_scale import SCALE, constrained_rows

if __name__ == "__main__":
    with tempfile.TemporaryDirectory(prefix="smcilc-constrained-") as tmp:
        constrained_rows(SCALE, Path(tmp), sys.stdout)
