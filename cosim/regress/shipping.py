"""Files travel with the work: what a case needs on a worker, sent by content, verified and cached there.

A worker of an external cluster (``--scheduler``) may run on a machine that does not see the client's files.
The client therefore sends, with the tasks, the content of every file a campaign reads:

- the scenario file (its sha256 goes into the certificate);
- a user FMU (``plant.fmu``) and every input file (:meth:`~smcilc.cosim.scenario.Scenario.input_files`: CSV
  references and disturbances, parameter sets, result files);
- for a bundled plant, its spec (the TOML and its C right-hand side): the worker builds the FMU from the
  client's spec, in its own FMU cache, so both sides run the same plant definition.

Files are grouped in :class:`Bundle` s (a spec's TOML and C stay in one folder); each is named by the sha256 of
its files. A task goes out without the content; a worker whose cache lacks a bundle says so at once and the task
goes out again carrying it (:class:`smcilc.cosim.regress.engine.Engine`), so each file crosses the network about
once per worker machine and every task is self-contained. A bundle is written once into the cache,
``$SMCILC_FMU_DIR/shipped/<digest>/`` (the FMU cache of that machine): a bundle already there is used again after
its files' sha256 are checked, a file whose content does not match its sha256 is refused
(:class:`ShippingError`), never used. :func:`localize` then points the scenario at the worker's copies (same
names, same content: the same scenario identity) and :func:`shipped_plant` builds a bundled plant from its spec,
so a shipped run writes the same bytes as a local one.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

from smcilc.cosim.errors import PlantError
from smcilc.cosim.io import atomic_path, read_toml, write_text_atomic
from smcilc.cosim.scenario import Scenario
from smcilc.fmus.build import default_fmu_dir
from smcilc.fmus.spec import bundled_spec_paths

__all__ = ["SHIPPED_DIR", "Bundle", "ShippingError", "case_bundles", "is_cached", "localize", "materialize",
           "receive", "shipped_plant"]

SHIPPED_DIR = "shipped"  # below the worker's FMU cache


class ShippingError(PlantError):
    """A shipped file did not arrive as sent (its sha256 differs), or the worker cannot store it."""


@dataclass(frozen=True)
class Bundle:
    """Files that travel together and land in one folder on the worker.

    Attributes
    ----------
    role : str
        What the files are for: ``scenario``, ``fmu``, ``spec`` or the scenario key of an input file
        (``reference.csv``, ``plant.parameters``, ...).
    files : tuple of (name, sha256, source path)
        The files, by their name in the folder.
    """

    role: str
    files: tuple[tuple[str, str, str], ...]

    @property
    def digest(self) -> str:
        """The bundle's name: sha256 over its files' names and sha256."""
        text = "\n".join(f"{name} {sha}" for name, sha, _ in sorted(self.files))
        return hashlib.sha256(f"{self.role}\n{text}".encode()).hexdigest()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _bundle(role: str, paths: list[Path]) -> Bundle:
    return Bundle(role, tuple((p.name, _sha256(p.read_bytes()), str(p)) for p in paths))


def case_bundles(scenario: Scenario) -> list[Bundle]:
    """The files a campaign of ``scenario`` reads, as bundles (read on the client)."""
    bundles = [_bundle("scenario", [Path(scenario.path)])] if Path(scenario.path).is_file() else []
    plant = scenario.plant
    if plant.bundled is not None:
        toml = bundled_spec_paths()[plant.bundled]
        rhs = read_toml(toml, "plant spec").get("rhs_file")
        bundles.append(_bundle("spec", [toml, *([toml.parent / rhs] if isinstance(rhs, str) else [])]))
    else:
        bundles.append(_bundle("fmu", [Path(plant.fmu)]))
    for key, name in scenario.input_files().items():  # CSV inputs, parameter sets, result files
        bundles.append(_bundle(key, [Path(name)]))
    return bundles


def cache_dir() -> Path:
    """This machine's cache of shipped files."""
    return Path(default_fmu_dir()) / SHIPPED_DIR


def _verified(path: Path, sha: str) -> bool:
    try:
        return _sha256(path.read_bytes()) == sha
    except OSError:
        return False


def is_cached(bundle: Bundle, cache: Path | None = None) -> bool:
    """This machine's cache holds the bundle, every file with its sha256."""
    folder = (cache or cache_dir()) / bundle.digest
    return all(_verified(folder / name, sha) for name, sha, _ in bundle.files)


def receive(bundle: Bundle, contents: dict[str, bytes] | None, cache: Path | None = None) -> tuple[Path, bool]:
    """Store a bundle in the worker's cache (or find it there); ``(folder, was cached)``.

    ``contents`` maps each file name to the bytes received (None or empty for a bundle sent without content,
    which the cache must hold).

    Raises
    ------
    ShippingError
        The bytes of a file do not have its sha256, or the bundle is not cached and its bytes are missing.
    """
    folder = (cache or cache_dir()) / bundle.digest
    if is_cached(bundle, cache):
        return folder, True
    contents = contents or {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name, sha, source in bundle.files:
            data = contents.get(name)
            if data is None:
                raise ShippingError(f"{source}: not in this worker's cache ({folder}) and not sent with the task")
            if _sha256(data) != sha:
                raise ShippingError(f"{source}: arrived with sha256 {_sha256(data)[:16]}..., sent as {sha[:16]}... "
                                    "(corrupted in transit); the case was not run")
            if not _verified(folder / name, sha):
                with atomic_path(folder / name) as partial:
                    partial.write_bytes(data)
    except OSError as exc:
        raise ShippingError(f"cannot store shipped files in {folder}: {exc.strerror or exc}") from None
    write_text_atomic(folder / ".sources", "".join(f"{name} {sha} {src}\n" for name, sha, src in bundle.files))
    return folder, False


def localize(scenario: Scenario, folders: dict[str, Path]) -> Scenario:
    """The scenario reading the worker's copies of its files (``folders``: bundle role -> folder).

    Files keep their names and content, so the scenario's identity (file names, CSV content) is unchanged;
    a bundled plant stays bundled (:func:`shipped_plant` builds it).
    """
    changes: dict = {}
    if "scenario" in folders:
        changes["path"] = str(folders["scenario"] / Path(scenario.path).name)
    if "fmu" in folders and scenario.plant.fmu:
        changes["plant"] = dataclasses.replace(scenario.plant, fmu=str(folders["fmu"] / Path(scenario.plant.fmu).name))
    for key, name in scenario.input_files().items():
        if key in folders:
            section, field = key.split(".")
            base = changes.get(section, getattr(scenario, section))
            changes[section] = dataclasses.replace(base, **{field: str(folders[key] / Path(name).name)})
    return scenario.replace(**changes)


def shipped_plant(scenario: Scenario, folders: dict[str, Path]) -> Scenario:
    """A bundled plant as the FMU built, in this worker's FMU cache, from the shipped spec (else unchanged)."""
    plant = scenario.plant
    if "spec" not in folders or plant.bundled is None:
        return scenario
    from smcilc.fmus.build import build_fmu
    from smcilc.fmus.spec import load_spec

    spec = load_spec(folders["spec"] / bundled_spec_paths()[plant.bundled].name)
    built = build_fmu(spec, plant.fmi, kind="me" if plant.kind == "me" else "cs")
    return scenario.replace(plant=dataclasses.replace(plant, bundled=None, fmu=built.path))


def materialize(scenario: Scenario, shipped: list) -> tuple[Scenario, Scenario]:
    """On a worker: store the shipped bundles (or find them cached) and point ``scenario`` at them.

    Returns ``(localized, runnable)``: the scenario reading the copies (same identity), and the same with a
    bundled plant built from its shipped spec (what the campaign runs).

    Raises
    ------
    ShippingError, SpecError, BuildError
        A file arrived corrupted or is missing; the shipped spec does not load or build.
    """
    folders = {bundle.role: receive(bundle, contents)[0] for bundle, contents in shipped}
    localized = localize(scenario, folders)
    return localized, shipped_plant(localized, folders)
