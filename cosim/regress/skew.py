"""Version skew: did the worker run the client's code, the client's FMU and the client's scenario?

A worker of an external cluster has its own installation. If it runs older code, or a plant other than the one
the client means, its results compare with the baseline as if nothing had happened -- a changed plant then
passes. So every case result carries what actually ran, recorded on the worker in the case's ``sidecar.json``:
the code (``versions.smcilc``, :func:`smcilc.cosim.version.code_version`: release and commit), the FMU it opened
(``fmu``: file name and sha256) and the campaign identity as the worker resolved it (``ran.identity``,
:func:`smcilc.cosim.identity.campaign_identity`). :func:`skew` compares them with what the client expects
(:func:`expectation`): its own code, the sha256 of a user FMU it holds or, for a bundled plant, the file name of
the FMU its spec and templates build (the build key), and the case's identity. Any difference makes the case an
``error`` of kind ``skew`` naming what differed.
"""

from __future__ import annotations

from pathlib import Path

from smcilc.cosim.scenario import Scenario
from smcilc.cosim.version import code_version

__all__ = ["expectation", "skew"]


def _code(v: dict | None) -> str:
    if not v:
        return "unknown code"
    text = f"smcilc {v.get('version')}"
    if v.get("commit"):
        text += f" (commit {str(v['commit'])[:12]}{', modified' if v.get('modified') else ''})"
    return text


def _same_commit(a: str | None, b: str | None) -> bool:
    """The same commit: equal, or one the abbreviation of the other (an installed release names 9 digits)."""
    if a is None or b is None:
        return a == b
    return a.startswith(b) or b.startswith(a)


def expectation(scenario: Scenario, identity: str) -> dict:
    """What the client expects a case to run: its code, the campaign identity (digest) and the FMU (sha256 of a
    user FMU, or the file name a bundled plant's spec and templates build)."""
    plant = scenario.plant
    expected = {"code": code_version(), "identity": identity}
    if plant.bundled is not None:
        from smcilc.fmus.build import fmu_path
        from smcilc.fmus.spec import bundled_spec_paths, load_spec

        spec = load_spec(bundled_spec_paths()[plant.bundled])
        expected["fmu_file"] = fmu_path(spec, plant.fmi, Path("."), "me" if plant.kind == "me" else "cs").name
    else:
        from smcilc.cosim.io import sha256_file

        expected["fmu_sha256"] = sha256_file(plant.fmu)
    return expected


def skew(expected: dict, sidecar: dict) -> list[str]:
    """What differs between what the client expects and what the worker ran (empty: no skew)."""
    ran, fmu = sidecar.get("ran") or {}, sidecar.get("fmu") or {}
    out = []
    mine, theirs = expected["code"], (sidecar.get("versions") or {}).get("smcilc")
    theirs = theirs if isinstance(theirs, dict) else {"version": theirs, "commit": None}
    if not theirs or theirs.get("version") != mine.get("version") or not _same_commit(theirs.get("commit"),
                                                                                       mine.get("commit")):
        out.append(f"the worker ran {_code(theirs)}, this client runs {_code(mine)}")
    if ran.get("identity") != expected["identity"]:
        out.append(f"campaign identity {str(ran.get('identity'))[:16]} on the worker, "
                   f"{expected['identity'][:16]} here (another scenario format or defaults)")
    if "fmu_sha256" in expected and fmu.get("sha256") != expected["fmu_sha256"]:
        out.append(f"FMU {fmu.get('file')}: the worker ran sha256 {str(fmu.get('sha256'))[:16]}, this client's is "
                   f"{expected['fmu_sha256'][:16]}")
    if "fmu_file" in expected and fmu.get("file") != expected["fmu_file"]:
        out.append(f"bundled plant: the worker ran {fmu.get('file')}, this client's spec and templates build "
                   f"{expected['fmu_file']}")
    return out
