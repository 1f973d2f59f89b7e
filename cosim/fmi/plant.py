"""FMU adapter: the only fmpy-aware code of the ILC master.

:class:`FmuPlant` opens an FMI 2.0 or 3.0 co-simulation FMU once, instantiates
it once, and runs trials: for t = 0..N-1 it sets ``u(t)`` and ``tau(t)``, calls
doStep(h) at t0 + t*h and reads ``y(t+1)`` (``sample="end"``), or reads ``y(t)``
after setting the inputs and before doStep (``sample="start"``, for an output
with direct feedthrough).  Each trial restarts the FMU from
the state after initialisation: by a state snapshot (get/set FMU state) when
the FMU declares it can, else by reset plus re-initialisation, else by
re-instantiation.  A trial runs in the native trial loop (:mod:`cosim.fmi.native`:
one C call steps the whole trial through the FMU's own function pointers) when it can
be compiled, else in a ctypes loop calling the same C functions with preallocated
ctypes arrays; both check every returned status, pass identical arguments and report
a failure with the same message.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

from cosim.errors import trial_name
from cosim.fmi.archive import FmuError, FmuInputError, binary_path, extract_archive
from cosim.fmi.native import CALLS, WARNING_CALLBACK, native_library, trial_loop_choice
from fmus.build import sha256_file

RESTART_METHODS = ("snapshot", "reset", "reinstantiate")
SAMPLES = ("end", "start")
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


# fmpy's FMI 2 logger proxy (which formats the variadic message in C) keeps ONE Python logger per
# process: every callbacks struct passed to addLoggerProxy routes to the last logger registered, even
# fmpy's own default callbacks. A per-instance ctypes logger that is later garbage-collected would
# leave the proxy calling freed memory (a segfault). So one immortal logger is registered once and
# dispatches on componentEnvironment to the instance that logged; unknown instances are printed as
# fmpy would.
_FMI2_LOG_TARGETS: dict[int, object] = {}


def _fmi2_dispatch(env, name, status, category, message) -> None:
    target = _FMI2_LOG_TARGETS.get(env or 0)
    if target is None:
        from fmpy.fmi2 import printLogMessage

        printLogMessage(env, name, status, category, message)
    else:
        target(status, message)


_FMI2_LOGGER = fmi2CallbackLoggerTYPE(_fmi2_dispatch)


def _fmi2_callbacks(key: int, log) -> fmi2CallbackFunctions:
    from fmpy import calloc, free
    from fmpy.logging import addLoggerProxy

    _FMI2_LOG_TARGETS[key] = log
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _FMI2_LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.componentEnvironment = key
    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks


@dataclass(frozen=True)
class FmuInfo:
    """What the ILC master records about an FMU."""

    path: str
    sha256: str
    fmi_version: str
    model_name: str
    step_size: float | None
    restart_method: str
    can_get_set_state: bool
    restart_fallbacks: tuple[str, ...] = ()
    trial_loop: str = "ctypes"
    trial_loop_note: str = ""
    tolerance: float | None = None
    """Relative tolerance of the FMU's own solver (DefaultExperiment tolerance), if it declares one."""


class _TrialBuffers:
    """Preallocated memory for trials of ``n`` samples, shared by both trial loops.

    Attributes
    ----------
    n : int
        Trial length.
    inputs : ndarray, shape (n, n_in)
        NumPy view of the input rows passed to set-input, row t = (u(t), tau(t)).
    outputs : ndarray, shape (n,)
        NumPy view of the output cells filled by get-output, y(1..n).
    times : ndarray, shape (n,)
        Communication points ``t0 + t h`` of the doStep calls.
    steps : list of tuple
        For the ctypes loop (built on first use): ``(t, c_double(times[t]), input row t, output cell t)``.
    """

    def __init__(self, n: int, n_in: int, t0: float, h: float) -> None:
        self.n, self.n_in = n, n_in
        self._in = (ctypes.c_double * max(n * n_in, 1))()
        self._out = (ctypes.c_double * max(n, 1))()
        self.inputs = np.frombuffer(self._in, dtype=np.float64)[: n * n_in].reshape(n, n_in)
        self.outputs = np.frombuffer(self._out, dtype=np.float64)[:n]
        self.times = np.ascontiguousarray(t0 + np.arange(n) * h, dtype=np.float64)
        self.pointers = (ctypes.addressof(self._in), self.times.ctypes.data, ctypes.addressof(self._out))
        self._steps: list | None = None

    @property
    def steps(self) -> list:
        if self._steps is None:
            row_type, cell_type = ctypes.c_double * self.n_in, ctypes.c_double * 1
            row_bytes, cell_bytes = ctypes.sizeof(row_type), ctypes.sizeof(cell_type)
            self._steps = [
                (t, ctypes.c_double(time_t), row_type.from_buffer(self._in, t * row_bytes),
                 cell_type.from_buffer(self._out, t * cell_bytes))
                for t, time_t in enumerate(self.times.tolist())
            ]
        return self._steps


class FmuPlant:
    """A co-simulation FMU stepped trial by trial.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    input, disturbance, output : str
        Names of the control input, the disturbance input (may be None for an
        FMU without one) and the output variable.
    step_size : float, optional
        Communication step; defaults to the FMU's DefaultExperiment stepSize.
    start_values : dict, optional
        Parameter values (by variable name) applied before initialisation.
    restart : str, optional
        Force a restart method (``"snapshot"``, ``"reset"``, ``"reinstantiate"``);
        by default the best one the FMU supports.
    trial_loop : {"auto", "native", "ctypes"}, optional
        Which loop runs a trial; default ``$SMCILC_TRIAL_LOOP`` or ``"auto"`` (native when it can
        be compiled, else ctypes). :attr:`trial_loop` tells which one runs.

    Raises
    ------
    FmuInputError
        If the file is not a usable co-simulation FMU (archive, model description, binary) or a
        variable is missing (bad input, exit 2).
    FmuError
        If instantiation or initialisation fails (the plant failed, exit 3).
    """

    def __init__(
        self,
        path: str | Path,
        input: str = "u",
        disturbance: str | None = "tau",
        output: str = "y",
        step_size: float | None = None,
        start_values: dict[str, float] | None = None,
        restart: str | None = None,
        start_time: float = 0.0,
        trial_loop: str | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FmuInputError(f"{self.path}: FMU file not found")
        self._tmp = tempfile.mkdtemp(prefix="smcilc-fmu-")
        self._fmu = None
        self._snapshot = None
        self.log: list[str] = []
        self.trial_loop, self.trial_loop_note = "ctypes", ""
        requested = trial_loop_choice(trial_loop)
        self._native = None
        if requested != "ctypes":
            self._native, why = native_library()
            if self._native is None:
                if requested == "native":
                    raise FmuError(f"trial_loop 'native' requested, but the native loop is unavailable: {why}")
                self.trial_loop_note = f"native loop unavailable ({why}); ctypes loop used"
            else:
                self.trial_loop = "native"
        else:
            self.trial_loop_note = "ctypes loop requested"
        try:
            self._open(
                input,
                disturbance,
                output,
                step_size,
                dict(start_values or {}),
                restart,
                start_time,
            )
        except BaseException:
            self.close()
            raise

    # -- opening -----------------------------------------------------------------------------------------
    def _open(
        self, input, disturbance, output, step_size, start_values, restart, start_time
    ) -> None:
        extract_archive(self.path, self._tmp)
        try:
            md = read_model_description(self._tmp, validate=False)
        except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken description
            raise FmuInputError(
                f"{self.path}: cannot read modelDescription.xml: {exc}"
            ) from None
        if md.coSimulation is None:
            raise FmuInputError(
                f"{self.path}: not a co-simulation FMU (only Model Exchange is declared)"
            )
        if md.fmiVersion not in ("2.0",) and not md.fmiVersion.startswith("3."):
            raise FmuInputError(
                f"{self.path}: FMI version {md.fmiVersion} is not supported (need 2.0 or 3.0)"
            )
        self.model_description = md
        self.fmi3 = md.fmiVersion.startswith("3.")
        self._library = binary_path(self._tmp, md.coSimulation.modelIdentifier, self.fmi3, self.path)
        variables = {v.name: v for v in md.modelVariables}

        def vr_of(name: str, causality: str) -> int:
            var = variables.get(name)
            if var is None:
                candidates = sorted(
                    v.name for v in md.modelVariables if v.causality == causality
                )
                raise FmuInputError(
                    f"{self.path}: no variable {name!r}; {causality} variables: {', '.join(candidates) or 'none'}"
                )
            if var.type not in ("Real", "Float64"):
                raise FmuInputError(
                    f"{self.path}: variable {name!r} has type {var.type}, expected a real"
                )
            return var.valueReference

        self.input_vrs = [vr_of(input, "input")] + (
            [vr_of(disturbance, "input")] if disturbance else []
        )
        self.output_vr = vr_of(output, "output")
        self.start_values = {}
        for name, value in start_values.items():
            self.start_values[vr_of(name, "parameter")] = float(value)
        default_step = md.defaultExperiment.stepSize if md.defaultExperiment else None
        self.step_size = float(
            step_size if step_size is not None else (default_step or math.nan)
        )
        if not (self.step_size > 0):
            raise FmuInputError(
                f"{self.path}: no step size given and the FMU declares no DefaultExperiment stepSize"
            )
        self.start_time = float(start_time)
        self.can_get_set_state = bool(md.coSimulation.canGetAndSetFMUstate)
        self._auto_restart = restart is None
        self.restart_fallbacks: list[str] = []
        if restart is None:
            restart = "snapshot" if self.can_get_set_state else "reset"
        if restart not in RESTART_METHODS:
            raise FmuInputError(
                f"restart method must be one of {', '.join(RESTART_METHODS)}, got {restart!r}"
            )
        if restart == "snapshot" and not self.can_get_set_state:
            raise FmuInputError(
                f"{self.path}: restart 'snapshot' requested, but the FMU cannot get/set its state"
            )
        self.restart_method = restart
        self.sha256 = sha256_file(self.path)
        self._instantiate()
        self._initialize()
        if self.restart_method == "snapshot":
            try:
                self._snapshot = self._fmu.getFMUState() if self.fmi3 else self._fmu.getFMUstate()
            except Exception as exc:  # noqa: BLE001 - a declared capability that does not work
                self._degrade("reset", f"getFMUState failed ({exc})")
        self._needs_restart = False
        self._bind_hot_loop()

    def _log(self, status: int, message: bytes | str) -> None:
        text = (
            message.decode("utf-8", "replace")
            if isinstance(message, bytes)
            else str(message)
        )
        self.log.append(
            f"[{_STATUS[status] if 0 <= status < len(_STATUS) else status}] {text}"
        )
        del self.log[:-50]

    def _instantiate(self) -> None:
        md = self.model_description
        common = dict(
            unzipDirectory=self._tmp,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="smcilc",
            libraryPath=self._library,
        )
        cwd = os.getcwd()  # fmpy changes into the binary's folder and does not change back if loading fails
        try:
            fmu = FMU3Slave(guid=md.guid, **common) if self.fmi3 else FMU2Slave(guid=md.guid, **common)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception when the library does not load
            raise FmuInputError(f"{self.path}: cannot load the binary {self._library}: {exc}") from None
        finally:
            os.chdir(cwd)
        try:
            if self.fmi3:
                fmu.instantiate(
                    logMessage=lambda env, status, category, message: self._log(
                        status, message
                    )
                )
            else:
                self._callbacks = _fmi2_callbacks(id(self), self._log)
                fmu.instantiate(callbacks=self._callbacks)
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception on a NULL instance
            raise FmuError(
                f"{self.path}: instantiation failed: {exc}; FMU log: {self._log_tail()}"
            ) from None
        self._fmu = fmu

    def _initialize(self) -> None:
        fmu = self._fmu
        try:
            if self.fmi3:
                fmu.enterInitializationMode(startTime=self.start_time)
            else:
                fmu.setupExperiment(startTime=self.start_time)
                fmu.enterInitializationMode()
            if self.start_values:
                vrs, values = zip(*self.start_values.items(), strict=True)
                (fmu.setFloat64 if self.fmi3 else fmu.setReal)(list(vrs), list(values))
            fmu.exitInitializationMode()
        except Exception as exc:  # noqa: BLE001
            raise FmuError(
                f"{self.path}: initialisation failed: {exc}; FMU log: {self._log_tail()}"
            ) from None

    def _bind_hot_loop(self) -> None:
        """Bind the set-input, doStep and get-output C functions for the trial loop.

        ``dll[name]`` gives a fresh function pointer without the argtypes fmpy
        sets on ``dll.name``: every argument is passed as a prebuilt ctypes
        object, so no per-call argument conversion is done.  Per-horizon
        buffers (input rows, output cells, communication times) are built by
        :meth:`_trial_buffers` and reused by every trial of that length.
        """
        dll = self._fmu.dll
        prefix = "fmi3" if self.fmi3 else "fmi2"

        def bare(name: str):
            fn = dll[prefix + name]
            fn.argtypes = None
            fn.restype = ctypes.c_int
            return fn

        self._set = bare("SetFloat64" if self.fmi3 else "SetReal")
        self._get = bare("GetFloat64" if self.fmi3 else "GetReal")
        self._do_step = bare("DoStep")
        n_in = len(self.input_vrs)
        self._component = ctypes.c_void_p(self._fmu.component)
        self._in_vr = (ctypes.c_uint32 * n_in)(*self.input_vrs)
        self._n_in = ctypes.c_size_t(n_in)
        self._out_vr = (ctypes.c_uint32 * 1)(self.output_vr)
        self._one = ctypes.c_size_t(1)
        self._h = ctypes.c_double(self.step_size)
        # noSetFMUStatePriorToCurrentPoint: false when trials roll the state back by a snapshot
        no_rollback = self.restart_method != "snapshot"
        self._no_rollback = ctypes.c_bool(no_rollback) if self.fmi3 else ctypes.c_int(no_rollback)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last_time = ctypes.c_double()
        self._buffers: _TrialBuffers | None = None
        if self._native is not None:
            self._native_trial = getattr(self._native, "smcilc_trial_fmi3" if self.fmi3 else "smcilc_trial_fmi2")
            self._native_args = (self._component.value, *(ctypes.cast(f, ctypes.c_void_p).value
                                                          for f in (self._set, self._do_step, self._get)),
                                 ctypes.addressof(self._in_vr), n_in, ctypes.addressof(self._out_vr), 1)
            self._fail_sample, self._fail_call = ctypes.c_size_t(), ctypes.c_int()
            self._trial_k = 0
            self._warn = WARNING_CALLBACK(self._native_warning)

    def _trial_buffers(self, n: int) -> _TrialBuffers:
        """The ctypes buffers of a trial of ``n`` samples (built once per horizon)."""
        buffers = self._buffers
        if buffers is None or buffers.n != n:
            buffers = self._buffers = _TrialBuffers(n, len(self.input_vrs), self.start_time, self.step_size)
        return buffers

    def _log_tail(self) -> str:
        return " | ".join(self.log[-3:]) or "(empty)"

    # -- trials --------------------------------------------------------------------------------------------
    def _degrade(self, method: str, reason: str) -> None:
        """Fall back to a weaker restart method (only when the method was not forced)."""
        if not self._auto_restart:
            raise FmuError(f"{self.path}: restart by {self.restart_method} failed: {reason}; "
                           f"FMU log: {self._log_tail()}")
        self.restart_fallbacks.append(f"{self.restart_method} -> {method}: {reason}")
        self._log(1, f"restart method {self.restart_method} does not work ({reason}); using {method}")
        self.restart_method = method

    def restart(self) -> None:
        """Bring the FMU back to its state right after initialisation.

        A method chosen automatically falls back (snapshot -> reset -> re-instantiation)
        when the FMU fails it; :attr:`restart_fallbacks` records why.
        """
        fmu = self._fmu
        try:
            if self.restart_method == "snapshot":
                (fmu.setFMUState if self.fmi3 else fmu.setFMUstate)(self._snapshot)
            elif self.restart_method == "reset":
                try:
                    fmu.reset()
                    self._initialize()
                except Exception as exc:  # noqa: BLE001 - many FMUs implement reset badly
                    self._degrade("reinstantiate", f"reset failed ({exc})")
                    self.restart()
            else:
                with contextlib.suppress(Exception):  # the old instance may be broken already
                    fmu.terminate()
                    fmu.freeInstance()
                self._fmu = None
                self._instantiate()
                self._initialize()
                self._bind_hot_loop()
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise FmuError(
                f"{self.path}: restart by {self.restart_method} failed: {exc}; "
                f"FMU log: {self._log_tail()}"
            ) from None

    def trial(
        self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0, sample: str = "end"
    ) -> np.ndarray:
        """Run one trial from the initial state.

        Parameters
        ----------
        u : array_like, shape (N,)
            Input u(0..N-1).
        tau : array_like, shape (N,), optional
            Disturbance tau(0..N-1); zeros when omitted.
        k : int or str
            Trial number, or a label such as ``"identification trial 3 of 16"``, used in error messages.
        sample : {"end", "start"}
            When the output of step t is read: ``"end"`` after its doStep, giving y(t+1) (the paper's
            convention); ``"start"`` after setting u(t), tau(t) and before the doStep, giving y(t) --
            what an output with direct feedthrough from u needs (always run in the ctypes loop).

        Returns
        -------
        ndarray, shape (N,)
            Output y(1..N) (``sample="end"``) or y(0..N-1) (``sample="start"``).
        """
        if sample not in SAMPLES:
            raise ValueError(f"sample must be one of {', '.join(SAMPLES)}, got {sample!r}")
        u = np.ascontiguousarray(u, dtype=float)
        n = u.size
        if tau is None:
            tau = np.zeros(n)
        tau = np.ascontiguousarray(tau, dtype=float)
        if tau.shape != u.shape or u.ndim != 1:
            raise ValueError(
                f"u and tau must be 1-d arrays of equal length, got {u.shape} and {tau.shape}"
            )
        if len(self.input_vrs) == 1 and np.any(tau != 0):
            raise FmuInputError(
                f"{self.path}: the FMU has no disturbance input, but tau is non-zero"
            )
        if self._needs_restart:
            self.restart()
        self._needs_restart = True
        buffers = self._trial_buffers(n)
        buffers.inputs[:, 0] = u
        if len(self.input_vrs) > 1:
            buffers.inputs[:, 1] = tau
        if n:
            self._run(buffers, k, sample == "start")
        y = buffers.outputs.copy()
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            raise FmuError(
                f"{self.path}: {trial_name(k)}, sample t={bad[0]}: output {'y(t)' if sample == 'start' else 'y(t+1)'} "
                f"is not finite ({y[bad[0]]})",
                trial=k, sample=int(bad[0]), cause="non-finite",
            )
        return y

    def _run(self, buffers: _TrialBuffers, k: int | str, at_start: bool = False) -> None:
        """Step the FMU through one trial; inputs and outputs live in ``buffers``.

        The output cell of step t is read after its doStep, or before it when ``at_start`` (ctypes loop only).
        """
        if self.trial_loop == "native" and not at_start:
            self._run_native(buffers, k)
        else:
            self._run_ctypes(buffers, k, at_start)

    def _run_native(self, buffers: _TrialBuffers, k: int | str) -> None:
        """One C call runs the trial; it stops at the first failing status and says where."""
        self._trial_k = k
        inputs, times, outputs = buffers.pointers
        status = self._native_trial(*self._native_args, inputs, times, self._h, self._no_rollback.value, outputs,
                                    buffers.n, self._warn, ctypes.byref(self._fail_sample),
                                    ctypes.byref(self._fail_call))
        if status:
            self._fail(status, CALLS[self._fail_call.value], k, int(self._fail_sample.value))

    def _native_warning(self, call: int, t: int) -> None:
        self._fail(1, CALLS[call], self._trial_k, t)

    def _run_ctypes(self, buffers: _TrialBuffers, k: int | str, at_start: bool = False) -> None:
        """The fallback loop: three ctypes calls per sample, every status checked."""
        comp, n_in, one, h, flag = self._component, self._n_in, self._one, self._h, self._no_rollback
        set_, get, do_step, fail = self._set, self._get, self._do_step, self._fail
        in_vr, out_vr = self._in_vr, self._out_vr
        if self.fmi3:
            f1, f2, f3 = (ctypes.byref(f) for f in self._flags)
            last = ctypes.byref(self._last_time)
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row, n_in)
                if status:
                    fail(status, CALLS[0], k, t)
                if at_start:
                    status = get(comp, out_vr, one, out, one)
                    if status:
                        fail(status, CALLS[2], k, t)
                status = do_step(comp, time_t, h, flag, f1, f2, f3, last)
                if status:
                    fail(status, CALLS[1], k, t)
                if not at_start:
                    status = get(comp, out_vr, one, out, one)
                    if status:
                        fail(status, CALLS[2], k, t)
        else:
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row)
                if status:
                    fail(status, CALLS[0], k, t)
                if at_start:
                    status = get(comp, out_vr, one, out)
                    if status:
                        fail(status, CALLS[2], k, t)
                status = do_step(comp, time_t, h, flag)
                if status:
                    fail(status, CALLS[1], k, t)
                if not at_start:
                    status = get(comp, out_vr, one, out)
                    if status:
                        fail(status, CALLS[2], k, t)

    def _fail(self, status: int, what: str, k: int | str, t: int) -> None:
        name = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        if status == 1:  # a warning is not a failure: record it and go on
            self._log(status, f"{what} returned Warning at {trial_name(k)}, sample {t}")
            return
        raise FmuError(
            f"{self.path}: {trial_name(k)}, sample t={t}: {what} returned {name}; FMU log: {self._log_tail()}",
            trial=k, sample=t, cause="status",
        )

    # -- bookkeeping ---------------------------------------------------------------------------------------
    def info(self) -> FmuInfo:
        """Metadata for result manifests."""
        md = self.model_description
        return FmuInfo(
            path=str(self.path),
            sha256=self.sha256,
            fmi_version=md.fmiVersion,
            model_name=md.modelName,
            step_size=self.step_size,
            restart_method=self.restart_method,
            can_get_set_state=self.can_get_set_state,
            restart_fallbacks=tuple(self.restart_fallbacks),
            trial_loop=self.trial_loop,
            trial_loop_note=self.trial_loop_note,
            tolerance=float(md.defaultExperiment.tolerance)
            if md.defaultExperiment and md.defaultExperiment.tolerance else None,
        )

    def close(self) -> None:
        """Free the instance and delete the extracted files."""
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if self._snapshot is not None:
                    (fmu.freeFMUState if self.fmi3 else fmu.freeFMUstate)(
                        self._snapshot
                    )
                fmu.terminate()
                fmu.freeInstance()
            except Exception:  # noqa: BLE001, S110 - best effort while tearing down
                pass
        self._snapshot = None
        _FMI2_LOG_TARGETS.pop(id(self), None)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
