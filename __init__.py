"""smcilc: FMU-in-the-loop iterative learning control with formal gain verification.

The public API (numpydoc in each function)::

    import smcilc

    scenario = smcilc.load_scenario("gantry_nominal_smc")      # a TOML file or a bundled name
    result = smcilc.run_campaign(scenario)                     # -> CampaignResult
    certificate = smcilc.verify(scenario, out="verification")  # -> Certificate (certificate.passed)
    smcilc.recheck("verification/certificate.json")            # -> Recheck

Everything else (``smcilc.cosim``, ``smcilc.optim``, ...) is internal by convention and may change between
releases.  Names are loaded on first use, so ``import smcilc`` stays cheap (the worker process that hosts an
FMU imports this package too).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from smcilc.cosim.version import release

__version__ = release()

# public name -> module that defines it
_API = {
    "load_scenario": "smcilc.cosim.api",
    "run_campaign": "smcilc.cosim.api",
    "verify": "smcilc.cosim.api",
    "recheck": "smcilc.cosim.api",
    "inspect_fmu": "smcilc.cosim.api",
    "init_scenario": "smcilc.cosim.api",
    "run_suite": "smcilc.cosim.api",
    "sweep": "smcilc.cosim.api",
    "Scenario": "smcilc.cosim.api",
    "CampaignResult": "smcilc.cosim.api",
    "Certificate": "smcilc.cosim.api",
    "Recheck": "smcilc.cosim.api",
    "InitialScenario": "smcilc.cosim.api",
    "SuiteRun": "smcilc.cosim.api",
    "SweepResult": "smcilc.cosim.api",
    "code_version": "smcilc.cosim.version",
}

__all__ = ["__version__", *_API]

if TYPE_CHECKING:
    from smcilc.cosim.api import (  # noqa: F401
        CampaignResult,
        Certificate,
        InitialScenario,
        Recheck,
        Scenario,
        SuiteRun,
        SweepResult,
        init_scenario,
        inspect_fmu,
        load_scenario,
        recheck,
        run_campaign,
        run_suite,
        sweep,
        verify,
    )
    from smcilc.cosim.version import code_version  # noqa: F401


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'smcilc' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
