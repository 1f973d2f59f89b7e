"""smcilc: FMU-in-the-loop iterative learning control with formal gain verification.

The public API (numpydoc in each function, the README's example, docs/api.md)::

    import smcilc

    scenario = smcilc.load_scenario("gantry_nominal_smc", {"trials": 50})   # a TOML file or a bundled name
    result = smcilc.run_campaign(scenario)                                  # -> CampaignResult
    certificate = smcilc.verify(result, out="verification")                 # -> Certificate (.passed)
    smcilc.recheck("verification/certificate.json").ok                      # -> Recheck

plus :func:`inspect_fmu`, :func:`init_scenario`, :func:`run_suite` (-> :class:`SuiteRun`), :func:`sweep`
(-> :class:`SweepResult`), the errors :class:`InputError` (bad input) and :class:`PlantError` (the plant
failed), ``__version__`` and :func:`code_version`.  Everything else (``smcilc.cosim``, ``smcilc.optim``, ...)
is internal by convention and may change between releases.  Names are loaded on first use, so ``import
smcilc`` stays cheap (the worker process that hosts an FMU imports this package too).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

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
    "Scenario": "smcilc.cosim.scenario",
    "CampaignResult": "smcilc.cosim.campaign",
    "Certificate": "smcilc.optim.certificate",
    "Recheck": "smcilc.optim.certificate",
    "InitialScenario": "smcilc.cosim.init_scenario",
    "SuiteRun": "smcilc.cosim.regress.run",
    "SweepResult": "smcilc.cosim.regress.sweep",
    "InputError": "smcilc.cosim.errors",
    "PlantError": "smcilc.cosim.errors",
    "code_version": "smcilc.cosim.version",
}

__all__ = ["__version__", *_API]

if TYPE_CHECKING:
    from smcilc.cosim.api import (  # noqa: F401
        init_scenario,
        inspect_fmu,
        load_scenario,
        recheck,
        run_campaign,
        run_suite,
        sweep,
        verify,
    )
    from smcilc.cosim.campaign import CampaignResult  # noqa: F401
    from smcilc.cosim.errors import InputError, PlantError  # noqa: F401
    from smcilc.cosim.init_scenario import InitialScenario  # noqa: F401
    from smcilc.cosim.regress.run import SuiteRun  # noqa: F401
    from smcilc.cosim.regress.sweep import SweepResult  # noqa: F401
    from smcilc.cosim.scenario import Scenario  # noqa: F401
    from smcilc.cosim.version import code_version  # noqa: F401
    from smcilc.optim.certificate import Certificate, Recheck  # noqa: F401

    __version__: str


def __getattr__(name: str):
    if name == "__version__":  # read from the distribution's metadata on first use
        from smcilc.cosim.version import release

        value = release()
    elif name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
    else:
        raise AttributeError(f"module 'smcilc' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
