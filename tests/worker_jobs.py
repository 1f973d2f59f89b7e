"""A job handler that is not a campaign, for the worker's job protocol (``tests/test_worker.py``)."""

from __future__ import annotations

import sys

import numpy as np


def trials_into_region(plant, job, region, progress, send):
    """Run each row of ``job["inputs"]`` as a trial, its output into row k of the shared region; one update each."""
    out = region.view(np.float64).reshape(len(job["inputs"]), -1)
    for k, u in enumerate(job["inputs"]):
        out[k] = plant.trial(u, None, k)
        send({"trial": k})
    loaded = sorted(m for m in sys.modules if m.startswith("smcilc.cosim.") and m.split(".")[2] in
                    ("campaign", "campaign_context", "trial_loop", "isolation", "checkpoint"))
    return {"trials": len(job["inputs"]), "campaign_modules_loaded": loaded}
