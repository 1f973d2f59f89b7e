"""Build plant FMUs: spec -> source FMU -> compiled binary FMU -> validated.

Built FMUs are cached by the SHA-256 build key of spec, templates and FMI
headers (see :func:`smcilc.fmus.generate.build_key`): ``DIR/<name>-fmi<v>-<key12>.fmu``
(``<name>-me-fmi<v>-...`` for the model exchange variant of a continuous plant)
with a sidecar ``.json`` that records the validation.  An unchanged plant is
never rebuilt.  ``DIR`` defaults to ``$SMCILC_FMU_DIR`` or
``~/.cache/smcilc/fmus``.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import fmpy
import numpy as np
from fmpy.validation import validate_fmu

from smcilc.cosim.io import atomic_path, loads, sha256_file, write_json
from smcilc.fmus.generate import FMI_VERSIONS, build_key, check_kind, wrapper_name, write_source_fmu
from smcilc.fmus.spec import PlantSpec, bundled_spec_paths, load_spec


class BuildError(RuntimeError):
    """Compiling, packaging or validating an FMU failed."""


@dataclass(frozen=True)
class BuiltFmu:
    """A built and validated FMU on disk (the sidecar JSON holds the same data)."""

    name: str
    fmi_version: int
    nx: int
    sample_time: float
    build_key: str
    sha256: str
    path: str
    validated: bool
    problems: tuple[str, ...]
    kind: str = "cs"


def default_fmu_dir() -> Path:
    """Where built FMUs go unless ``--out`` says otherwise."""
    env = os.environ.get("SMCILC_FMU_DIR")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "smcilc" / "fmus"


def fmu_path(spec: PlantSpec, fmi_version: int, out_dir: Path, kind: str = "cs") -> Path:
    """Cache path of the FMU for a spec, FMI version and kind (``"cs"`` or ``"me"``)."""
    infix = "" if kind == "cs" else f"-{kind}"
    return Path(out_dir) / f"{spec.name}{infix}-fmi{fmi_version}-{build_key(spec, fmi_version, kind)[:12]}.fmu"


def _binary_dir(fmi_version: int) -> str:
    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


C_FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
"""Flags of every shared library this project compiles: the plant FMUs and the native trial loop."""

STRICT_ENV = "SMCILC_WERROR"
"""Set to ``1`` (CI does: ``.ci/run``), compiler warnings fail the build (``-Werror``); on a user's machine, whose
compiler may warn where CI's does not, they are only warnings."""


def strict_flags() -> tuple[str, ...]:
    """``("-Werror",)`` when :data:`STRICT_ENV` is ``1``, else nothing; not part of any cache key (no code changes)."""
    return ("-Werror",) if os.environ.get(STRICT_ENV) == "1" else ()


def c_compiler() -> str:
    """The C compiler: ``$CC`` or ``cc``."""
    return os.environ.get("CC", "cc")


def compile_shared_library(sources: list[Path], target: Path, include_dirs: tuple[Path, ...] = (),
                           what: str = "") -> None:
    """Compile C sources into the shared library ``target`` with :func:`c_compiler`, :data:`C_FLAGS` and
    :func:`strict_flags`.

    Raises
    ------
    BuildError
        If the compiler is missing or the compilation fails (the message holds the command and stderr).
    """
    cc = c_compiler()
    command = [cc, *C_FLAGS, *strict_flags(), *(arg for d in include_dirs for arg in ("-I", str(d))),
               *(str(src) for src in sources), "-o", str(target), "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True)
    except (FileNotFoundError, PermissionError):
        raise BuildError(f"C compiler {cc!r} not found: install gcc or set CC") from None
    if result.returncode != 0:
        raise BuildError(f"compiling {what or target.name} failed:\n{' '.join(command)}\n{result.stderr}")


def compile_binary(source_dir: Path, model_identifier: str, fmi_version: int, wrapper: str | None = None) -> Path:
    """Compile the C wrapper of a source FMU (default ``fmi<v>_plant.c``) into ``binaries/<platform>/``."""
    suffix = {"darwin": ".dylib", "windows": ".dll"}.get(fmpy.system, ".so")
    target = source_dir / "binaries" / _binary_dir(fmi_version) / (model_identifier + suffix)
    target.parent.mkdir(parents=True)
    sources = source_dir / "sources"
    compile_shared_library([sources / (wrapper or wrapper_name(fmi_version))], target, (sources,),
                           what=f"{model_identifier} (FMI {fmi_version})")
    return target


def zip_dir(directory: Path, archive: Path) -> None:
    """Zip with fixed timestamps so that the same inputs give the same sha256."""
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(directory.rglob("*")):
            if path.is_file():
                info = zipfile.ZipInfo(path.relative_to(directory).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, path.read_bytes())


def package_fmu(source_dir: Path, model_identifier: str, fmi_version: int, target: Path,
                check: Callable[[Path], list[str]], wrapper: str | None = None) -> Path:
    """Compile a source FMU, zip it, validate the archive with ``check`` and move it to ``target`` atomically.

    The one way this project turns a source FMU into a binary FMU (bundled plants, the array plant, the
    feedforward FMU of ``smcilc export``).

    Raises
    ------
    BuildError
        If compiling fails or ``check`` reports problems (nothing is written to ``target`` then).
    """
    compile_binary(source_dir, model_identifier, fmi_version, wrapper)
    staged = source_dir.parent / f".{target.name}.staged"
    zip_dir(source_dir, staged)
    problems = check(staged)
    if problems:
        raise BuildError(f"{model_identifier} (FMI {fmi_version}) did not validate:\n  " + "\n  ".join(problems))
    with atomic_path(target) as partial:
        shutil.copyfile(staged, partial)
    return target


def validate(path: Path, spec: PlantSpec) -> list[str]:
    """Schema-validate the model description and run a short simulation.

    The simulation steps 10 sample times with zero inputs and checks that the
    output is finite and starts at ``C x0``.
    """
    problems = list(validate_fmu(str(path)))
    try:
        result = fmpy.simulate_fmu(str(path), stop_time=10 * spec.sample_time, output_interval=spec.sample_time,
                                   output=list(spec.outputs))
    except Exception as exc:  # noqa: BLE001 - any failure of the native code is a validation problem
        return [*problems, f"short simulation failed: {exc}"]
    for name, row in zip(spec.outputs, spec.C_rows, strict=True):
        y = result[name]
        if len(y) != 11 or not np.all(np.isfinite(y)):
            problems.append(f"short simulation returned {len(y)} samples of {name}, "
                            f"finite={bool(np.all(np.isfinite(y)))}")
        elif not np.isclose(y[0], float(row @ spec.x0), rtol=1e-12, atol=1e-15):
            problems.append(f"initial output {name} = {y[0]!r} differs from C x0 = {float(row @ spec.x0)!r}")
    return problems


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".json")


def read_built(path: Path) -> BuiltFmu | None:
    """The record of a built FMU, or None if it is missing, stale, unreadable or not about this file.

    The sidecar is trusted only about the file beside it: its ``path`` must name that very file -- where it
    was built, or the same file name in a cache folder copied or mounted elsewhere (the record returned then
    names the file found) -- and the file's sha256 must match the one it records; otherwise the FMU is rebuilt.
    Nothing is written: a complete cache is used as it is, read-only or not.
    """
    side = _sidecar(path)
    if not (path.exists() and side.exists()):
        return None
    try:
        data = loads(side.read_text(encoding="utf-8"))
        record = BuiltFmu(**{**data, "problems": tuple(data["problems"])})
        same_file = Path(record.path).resolve() == Path(path).resolve() or Path(record.path).name == path.name
    except (OSError, ValueError, TypeError, KeyError, RuntimeError):
        return None
    if not same_file or record.sha256 != sha256_file(path):
        return None
    return record if record.path == str(path) else replace(record, path=str(path))


def _check_writable(out_dir: Path, what: str) -> None:
    """Refuse, in one line naming the folder, to build into an FMU cache that cannot be written."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".smcilc-probe.", suffix=".partial", dir=out_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise BuildError(f"{out_dir}: the FMU cache is not writable ({exc.strerror}) and holds no up-to-date {what}; "
                         "build it into a writable cache: set SMCILC_FMU_DIR to a writable folder (or `smcilc fmus "
                         "build --out DIR` where you can write)") from None


def build_fmu(spec: PlantSpec, fmi_version: int, out_dir: Path | None = None, force: bool = False,
              kind: str = "cs") -> BuiltFmu:
    """Build, validate and cache one FMU; reuse the cached one when unchanged.

    ``kind="me"`` builds the model exchange variant of a continuous plant.

    Raises
    ------
    BuildError
        If compilation fails or the FMU does not validate.
    """
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"FMI version must be one of {FMI_VERSIONS}, got {fmi_version!r}")
    check_kind(spec, kind)
    out_dir = Path(out_dir or default_fmu_dir()).resolve()
    path = fmu_path(spec, fmi_version, out_dir, kind)
    cached = None if force else read_built(path)
    if cached is not None and cached.validated:
        return cached
    _check_writable(out_dir, f"{spec.name} FMU (FMI {fmi_version}.0, {kind.upper()})")
    with tempfile.TemporaryDirectory(prefix=f"smcilc-{spec.name}-") as tmp:
        source = write_source_fmu(spec, fmi_version, Path(tmp) / "fmu", kind)
        package_fmu(source, spec.name, fmi_version, path, lambda staged: validate(staged, spec))
    record = BuiltFmu(name=spec.name, fmi_version=fmi_version, nx=spec.nx, sample_time=spec.sample_time,
                      build_key=build_key(spec, fmi_version, kind), sha256=sha256_file(path), path=str(path),
                      validated=True, problems=(), kind=kind)
    write_json(_sidecar(path), asdict(record))
    return record


def ensure_bundled_fmu(name: str, fmi_version: int = 2, out_dir: Path | None = None, kind: str = "cs") -> BuiltFmu:
    """Build (or reuse) the FMU of a bundled plant by name (``kind="me"``: its model exchange variant)."""
    paths = bundled_spec_paths()
    if name not in paths:
        raise KeyError(f"unknown bundled plant {name!r}; available: {', '.join(paths)}")
    return build_fmu(load_spec(paths[name]), fmi_version, out_dir, kind=kind)


def compiler_version() -> str:
    """First line of the C compiler's ``--version``, for manifests."""
    try:
        out = subprocess.run([c_compiler(), "--version"], capture_output=True, text=True).stdout
    except (FileNotFoundError, PermissionError):
        return "not found"
    return out.splitlines()[0] if out else platform.python_compiler()
