"""A campaign's identity: the resolved scenario keys that decide its results, and their digest.

One definition, used wherever "the same campaign" matters: the checkpoint key (a ``--resume`` continues only
the campaign it interrupted, :func:`smcilc.cosim.checkpoint.scenario_key`), the regression baseline's stale
detection (a baseline made from another campaign is not compared, :mod:`smcilc.cosim.regress.compare`) and
sweeps (two points that are one campaign are refused, :mod:`smcilc.cosim.regress.sweep`).

The identity is the resolved scenario (every key after defaults, :meth:`smcilc.cosim.scenario.Scenario.to_dict`)

- without the keys in :data:`EXCLUDED`: where the file is and what it is called (``path``, ``name``,
  ``description``: the name picks the default result folder, nothing else), and the resource limits of the
  worker process (``plant.trial_timeout``, ``plant.memory_limit``: they stop a campaign, never change its
  numbers);
- without keys whose value is None (an optional key added to the format later leaves older identities as
  they were);
- with every file it reads by content (:meth:`~smcilc.cosim.scenario.Scenario.input_files`: CSV references and
  disturbances, SSP parameter sets, simulation results) as ``{"file": NAME, "sha256": ...}``;
- with a user FMU by its file name, not its content.  The FMU is the plant under test: a regression
  compares the results of a changed export with its baseline (a content key would call that baseline stale
  and compare nothing), and the FMU's sha256 is recorded beside the identity instead (a checkpoint refuses
  another FMU by its sha256, a baseline's sidecar and the manifest name it).

Output options are not scenario keys and so not part of it: ``--out``, ``--metrics-only`` (the checkpoint
adds that choice to its own key, because its files depend on it), progress, checkpoint interval, isolation.
The digest is the SHA-256 of the keys' canonical JSON (sorted keys), independent of the machine and of the
folder the scenario lives in.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from smcilc.cosim.io import sha256_file
from smcilc.cosim.scenario import Scenario

EXCLUDED = ("path", "name", "description", "plant.trial_timeout", "plant.memory_limit")
"""Resolved keys that never change a campaign's results (dotted: ``SECTION.KEY``)."""


@dataclass(frozen=True)
class CampaignIdentity:
    """What decides a campaign's results.

    Attributes
    ----------
    digest : str
        SHA-256 (hex) of :attr:`keys` as canonical JSON.
    keys : dict
        The resolved scenario keys that decide the results (module docstring), JSON-able.
    """

    digest: str
    keys: dict


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_drop_none(v) for v in obj]
    return obj


def identity_digest(keys: dict) -> str:
    """SHA-256 of ``keys`` as canonical JSON (the :attr:`CampaignIdentity.digest` of those keys)."""
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()


def campaign_identity(scenario: Scenario) -> CampaignIdentity:
    """The identity of the campaign ``scenario`` describes.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (the files it reads are read: their content is part of the identity).

    Returns
    -------
    CampaignIdentity
    """
    data = scenario.to_dict()
    for dotted in EXCLUDED:
        section, _, key = dotted.rpartition(".")
        (data[section] if section else data).pop(key, None)
    if data["plant"].get("fmu"):
        data["plant"]["fmu"] = Path(data["plant"]["fmu"]).name
    for dotted, path in scenario.input_files().items():
        section, _, key = dotted.partition(".")
        data[section][key] = {"file": Path(path).name, "sha256": sha256_file(path)}
    keys = _drop_none(data)
    return CampaignIdentity(digest=identity_digest(keys), keys=keys)
