"""The native trial loop: ``native_loop.c`` compiled once, cached by hash, loaded with ctypes.

The library is built with the toolchain of the bundled FMUs (:func:`smcilc.fmus.build.compile_shared_library`:
``$CC`` or ``cc`` with :data:`smcilc.fmus.build.C_FLAGS`) into ``<FMU cache>/native/`` under a name holding the
SHA-256 of the C source, the flags, the compiler's version line and the platform, so an unchanged
toolchain never recompiles and a changed one never loads a stale library.  Without a working compiler
:func:`native_library` returns None and the reason, and the adapter keeps its ctypes loop.

Set ``SMCILC_TRIAL_LOOP`` to ``native`` or ``ctypes`` to force a loop (default ``auto``: native when
it can be built).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import tempfile
from pathlib import Path

from smcilc.cosim.io import atomic_path
from smcilc.fmus.build import C_FLAGS, BuildError, c_compiler, compile_shared_library, compiler_version, default_fmu_dir

SOURCE = Path(__file__).with_name("native_loop.c")
TRIAL_LOOPS = ("auto", "native", "ctypes")
CALLS = ("set inputs", "doStep", "get output")
"""What the C routine's ``fail_call`` index means (the ctypes loop uses the same words)."""

WARNING_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_size_t)

_HEAD = [ctypes.c_void_p] * 4 + [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double, ctypes.c_int]
_TAIL = [ctypes.c_void_p, ctypes.c_size_t]  # outputs, n


def trial_loop_choice(requested: str | None = None) -> str:
    """The loop asked for: ``requested``, else ``$SMCILC_TRIAL_LOOP``, else ``auto``.

    Raises
    ------
    ValueError
        If the choice is not one of :data:`TRIAL_LOOPS`.
    """
    choice = requested if requested is not None else os.environ.get("SMCILC_TRIAL_LOOP", "auto")
    if choice not in TRIAL_LOOPS:
        source = "trial_loop" if requested is not None else "environment variable SMCILC_TRIAL_LOOP"
        raise ValueError(f"{source}: expected one of {', '.join(TRIAL_LOOPS)}, found {choice!r}")
    return choice


def library_key() -> str:
    """SHA-256 over the C source, the flags, the compiler and its version, and the platform."""
    digest = hashlib.sha256()
    for part in (SOURCE.read_bytes(), " ".join(C_FLAGS).encode(), c_compiler().encode(),
                 compiler_version().encode(), platform.platform().encode(), platform.machine().encode()):
        digest.update(part + b"\0")
    return digest.hexdigest()


def library_path(cache_dir: Path | None = None) -> Path:
    """Where the compiled library of the current toolchain lives."""
    suffix = {"Darwin": ".dylib", "Windows": ".dll"}.get(platform.system(), ".so")
    folder = Path(cache_dir) if cache_dir is not None else default_fmu_dir() / "native"
    return folder / f"smcilc_trial_loop-{library_key()[:16]}{suffix}"


@functools.cache
def _load(path: str) -> ctypes.CDLL:
    target = Path(path)
    if not target.is_file():
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="smcilc-native-") as tmp:
            built = Path(tmp) / target.name
            compile_shared_library([SOURCE], built, what="the native trial loop")
            with atomic_path(target) as partial:
                partial.write_bytes(built.read_bytes())
    lib = ctypes.CDLL(str(target))
    for name in ("smcilc_trial_fmi2", "smcilc_trial_fmi3"):
        fn = getattr(lib, name)
        fn.argtypes = [*_HEAD, ctypes.c_int, *_TAIL, WARNING_CALLBACK, ctypes.POINTER(ctypes.c_size_t),
                       ctypes.POINTER(ctypes.c_int)]  # the int after no_rollback: at_start
        fn.restype = ctypes.c_int
    for name in ("smcilc_bare_fmi2", "smcilc_bare_fmi3"):
        fn = getattr(lib, name)
        fn.argtypes = [*_HEAD, *_TAIL]
        fn.restype = None
    return lib


def native_library(cache_dir: Path | None = None) -> tuple[ctypes.CDLL | None, str]:
    """The native trial loop library (compiled on first use), or None and why it is unavailable.

    Parameters
    ----------
    cache_dir : Path, optional
        Folder of the compiled library (default ``<FMU cache>/native``).

    Returns
    -------
    tuple
        ``(library, "")``, or ``(None, reason)`` when it cannot be compiled or loaded.
    """
    try:
        return _load(str(library_path(cache_dir))), ""
    except (BuildError, OSError) as exc:
        return None, str(exc).splitlines()[0]
