"""What every plant FMU shares, co-simulation or model exchange: opening, start values, restart.

:class:`FmuInstance` extracts the archive once, reads the model description once
(:mod:`smcilc.cosim.fmi.description`), checks the scenario's variable choices and start values against it
(:mod:`smcilc.cosim.fmi.variables`), instantiates the FMU once and initialises it: FMI 3 structural
parameters in configuration mode, the other start values before initialisation.

Each trial starts from the state right after initialisation.  The restart method is the best the
FMU allows -- a state snapshot (get/set FMU state), else ``reset`` plus re-initialisation, else a fresh
instance (not for FMUs that declare ``canBeInstantiatedOnlyOncePerProcess``) -- and it is *checked*
before the first trial: a probe trial (a step of ``probe_amplitude`` on the control input) runs from
the fresh instance, then again after a restart; if the repeat differs, the restart did not restore
the initial state (a reset that keeps the state, a snapshot that misses part of it) and the next
method is tried.  :attr:`restart_method`, :attr:`restart_reason` and :attr:`restart_fallbacks` record
what was chosen and why.

The check also tests the FMU's **rollback semantics** (co-simulation): the fresh instance's trial is stepped
with ``noSetFMUStatePriorToCurrentPoint = true``, the repeat after a snapshot restore with ``false`` (what the
snapshot path steps with, since it rolls the state back).  Some exports stop advancing their state when the
flag is false; the repeat then differs, a third trial restored and stepped with ``true`` tells the two
causes apart, and trials fall back to reset or re-instantiation, stepped with ``true``.  :attr:`rollback`
says what was found.  Equal means equal to rounding: :data:`RESTART_ULPS` units in the last place of the
output's largest magnitude plus :data:`RESTART_VARIATION` of its variation during the probe.

Subclasses (:class:`smcilc.cosim.fmi.plant.FmuPlant` for co-simulation, :class:`smcilc.cosim.fmi.me.MePlant` for
model exchange) provide the FMU class of their kind and :meth:`FmuInstance._simulate`, one trial from
the current state.  The master sees only ``trial(u, tau, k) -> y``, :meth:`FmuInstance.info`,
``start_time``, ``step_size`` and :meth:`FmuInstance.close`.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import math
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from smcilc.cosim.errors import trial_name
from smcilc.cosim.fmi.archive import FmuError, FmuInputError, binary_path, extract_archive
from smcilc.cosim.fmi.description import DescriptionError, FmuDescription, read_description
from smcilc.cosim.fmi.ssp import ParameterSet, parameter_values
from smcilc.cosim.fmi.variables import (
    Port,
    VariableError,
    check_distinct,
    port_attributes,
    resolve_io,
    start_settings,
)
from smcilc.cosim.ilc.amplitude import AUTO, InputRange
from smcilc.cosim.io import sha256_file

RESTART_METHODS = ("snapshot", "reset", "reinstantiate")
RESTART_ULPS = 16.0
RESTART_VARIATION = 1e-12
SAMPLES = ("end", "start")
"""When a trial reads the output of each step: at its end (y(t+1)) or at its start, after the inputs (y(t))."""
IO_TYPES = ("Real", "Float64")
KIND_NAMES = {"cs": "co-simulation", "me": "model exchange"}
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
SETTERS = {
    2: {"Real": "setReal", "Integer": "setInteger", "Enumeration": "setInteger", "Boolean": "setBoolean",
        "String": "setString"},
    3: {"Float64": "setFloat64", "Float32": "setFloat32", "Int8": "setInt8", "UInt8": "setUInt8",
        "Int16": "setInt16", "UInt16": "setUInt16", "Int32": "setInt32", "UInt32": "setUInt32", "Int64": "setInt64",
        "UInt64": "setUInt64", "Boolean": "setBoolean", "String": "setString", "Binary": "setBinary",
        "Enumeration": "setInt64"},
}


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
    """What the ILC master records about an FMU.

    Attributes
    ----------
    kind : str
        ``"cs"`` (co-simulation) or ``"me"`` (model exchange, integrated by ``solver``).
    restart_method, restart_reason : str
        How each trial restarts and why (capability flags, repeat-trial check, fallbacks).
    input, disturbance, output : str or None
        The variables used (``disturbance`` None when the FMU has none); with several channels ``input`` and
        ``output`` are tuples of names, and ``feedthrough``, ``output_dependencies`` and ``input_attributes``
        tuples of what follows per output (``feedthrough[i][j]``: output i from input j) or per input.
    feedthrough : bool or None
        True when ``ModelStructure`` declares that the output depends directly on the control input
        (relative degree 0), False when its declared dependencies exclude it, None when undeclared.
    output_dependencies : tuple of str or None
        The declared dependencies of the output variable (None: undeclared = depends on everything).
    solver, tolerance, max_step
        Model exchange only: the integrator, its relative tolerance and largest step.
    start_time : float
        ``t0``: trial samples are taken at ``t0 + t h``.
    parameters : dict or None
        The SSP parameter set applied (:meth:`smcilc.cosim.fmi.ssp.ParameterSet.record`: file, sha256,
        component, the names applied and those ``start_values`` overrode), None without one.
    input_attributes : dict or None
        The control input's declared ``nominal``, ``min``, ``max``, ``unit`` and its ``start``
        (:func:`smcilc.cosim.fmi.variables.port_attributes`).
    rollback : str
        What the restart check found about ``noSetFMUStatePriorToCurrentPoint`` (co-simulation).
    """

    path: str
    sha256: str
    fmi_version: str
    model_name: str
    step_size: float | None
    restart_method: str
    can_get_set_state: bool
    restart_fallbacks: tuple[str, ...] = ()
    kind: str = "cs"
    restart_reason: str = ""
    input: str | tuple[str, ...] = "u"
    disturbance: str | None = None
    output: str | tuple[str, ...] = "y"
    feedthrough: bool | None | tuple = None
    output_dependencies: tuple | None = None
    generation_tool: str | None = None
    trial_loop: str = "ctypes"
    trial_loop_note: str = ""
    solver: str | None = None
    tolerance: float | None = None
    max_step: float | None = None
    start_time: float = 0.0
    parameters: dict | None = None
    input_attributes: dict | tuple[dict, ...] | None = None
    rollback: str = ""


class FmuInstance:
    """One instantiated FMU of one kind, restarted trial by trial (base of the plant adapters).

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    input, disturbance, output : str
        The control input, the disturbance input (None for an FMU without one) and the output;
        FMI 3 array elements as ``name[i]`` (1-based, row-major).
    step_size : float, optional
        Sample time; defaults to the FMU's DefaultExperiment stepSize.
    start_values : dict, optional
        Start values by variable name (numbers, booleans, strings, enumeration item names, nested lists
        for arrays), applied before initialisation.
    restart : str, optional
        Force a restart method (``"snapshot"``, ``"reset"``, ``"reinstantiate"``); by default the best
        one the FMU supports, checked by a repeat trial.
    start_time : float
        Start of every trial.
    allow_local_output : bool
        Accept a local variable as the output.
    probe_amplitude : float or "auto"
        Size of the step input of the restart check; ``"auto"`` (or None): the starting identification
        amplitude of the input's declared scale (:meth:`smcilc.cosim.ilc.amplitude.InputRange.initial`).
    parameters : ParameterSet, optional
        An SSP parameter set (:mod:`smcilc.cosim.fmi.ssp`), checked against the model description; its
        values are start values (``start_values`` win for a name in both).

    Raises
    ------
    FmuInputError
        Bad archive contents, model description, binary or variable choice (message names the key).
    FmuError
        The FMU failed to instantiate or initialise.
    """

    kind = "cs"
    on_trial: Callable[..., None] | None = None
    """``on_trial(label, n, tracked=True)``: told of every FMU trial as it starts (its label and length; not
    ``tracked`` when its outputs do not go to :meth:`write_outputs_to`'s memory) and of the end of each trial
    call (label None).  The worker process publishes them so that its master times each trial -- the restart
    check's probe trials and the stepping self-check included -- against the trial timeout, and names it."""

    def __init__(self, path: str | Path, input: str = "u", disturbance: str | None = "tau", output: str = "y",
                 step_size: float | None = None, start_values: dict | None = None, restart: str | None = None,
                 start_time: float = 0.0, allow_local_output: bool = False,
                 probe_amplitude: float | str | None = 1.0, parameters: ParameterSet | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FmuInputError(f"{self.path}: FMU file not found")
        self._tmp = tempfile.mkdtemp(prefix="smcilc-fmu-")
        self._fmu = None
        self._snapshot = None
        self.log: list[str] = []
        try:
            self._open(input, disturbance, output, step_size, dict(start_values or {}), restart, start_time,
                       allow_local_output, probe_amplitude, parameters)
        except BaseException:
            self.close()
            raise

    # -- opening -----------------------------------------------------------------------------------------
    def _open(self, input, disturbance, output, step_size, start_values, restart, start_time, allow_local_output,
              probe_amplitude, parameters) -> None:
        extract_archive(self.path, self._tmp)
        desc = dataclasses.replace(read_description(self._tmp, self.path), path=str(self.path), _by_name={})
        if self.kind not in desc.kinds:
            other = "model exchange" if self.kind == "cs" else "co-simulation"
            hint = 'set plant.kind = "me"' if self.kind == "cs" else 'set plant.kind = "cs"'
            raise DescriptionError(f"{self.path}: key 'plant.kind': not a {KIND_NAMES[self.kind]} FMU (it declares "
                                   f"{other} only); {hint}")
        self.description = desc
        self.model_description = desc  # the name the benchmark and older callers use
        self.fmi3 = desc.fmi3
        self._library = binary_path(self._tmp, desc.model_identifiers[self.kind], self.fmi3, self.path)
        self.parameter_record = None
        if parameters is not None:
            from_file = parameter_values(desc, parameters)
            self.parameter_record = parameters.record(sorted(from_file), sorted(set(from_file) & set(start_values)))
            start_values = {**from_file, **start_values}
        self.settings = start_settings(desc, start_values)
        structural = self.settings.structural
        self.mimo = not (isinstance(input, str) and isinstance(output, str))
        names_in = (input,) if isinstance(input, str) else tuple(input)
        names_out = (output,) if isinstance(output, str) else tuple(output)
        self.input_ports = tuple(resolve_io(desc, n, "input", "plant.input", structural) for n in names_in)
        self.input_port = self.input_ports[0]
        self.disturbance_port = None
        if disturbance:
            self.disturbance_port = resolve_io(desc, disturbance, "input", "plant.disturbance", structural)
        self.output_ports = tuple(resolve_io(desc, n, "output", "plant.output", structural, allow_local_output)
                                  for n in names_out)
        self.output_port = self.output_ports[0]
        roles = [*(("plant.input", q) for q in self.input_ports), ("plant.disturbance", self.disturbance_port),
                 *(("plant.output", q) for q in self.output_ports)]
        check_distinct(roles)
        for key, port in roles:
            if port is not None and port.variable.type not in IO_TYPES:
                raise VariableError(f"key '{key}': {port.name!r} is {port.variable.type}; this tool exchanges "
                                    f"Float64 (FMI 3) or Real (FMI 2) signals with the FMU")
        self.channels = channel_layout(self.input_ports, self.disturbance_port, self.output_ports)
        self.input_vrs = list(self.channels.in_vrs)
        self.output_vr = self.output_port.value_reference
        default_step = desc.default_experiment["step_size"]
        self.step_size = float(step_size if step_size is not None else (math.nan if default_step is None
                                                                        else default_step))
        if not (0 < self.step_size < math.inf):
            found = (f"the FMU's DefaultExperiment stepSize is {default_step:g}, not a positive number"
                     if step_size is None and default_step is not None else "the FMU declares no DefaultExperiment "
                     "stepSize" if step_size is None else f"{step_size!r} is not a positive number")
            raise DescriptionError(f"{self.path}: key 'plant.step_size': {found}; set plant.step_size")
        self.start_time = float(start_time)
        attributes = tuple(port_attributes(q, self.settings) for q in self.input_ports)
        self.input_attributes = attributes if self.mimo else attributes[0]
        amplitudes = [InputRange.from_mapping(a).initial()[0] if probe_amplitude in (None, AUTO)
                      else float(probe_amplitude) for a in attributes]
        self.probe_amplitude = np.array(amplitudes) if self.mimo else amplitudes[0]
        self.rollback = ("not applicable: model exchange (no doStep)" if self.kind == "me" else "")
        caps = desc.capabilities[self.kind]
        self.can_get_set_state = caps["canGetAndSetFMUstate"]
        self.only_once = caps["canBeInstantiatedOnlyOncePerProcess"]
        self._chain = [m for m, ok in (("snapshot", self.can_get_set_state), ("reset", True),
                                       ("reinstantiate", not self.only_once)) if ok]
        self._auto_restart = restart is None
        self.restart_fallbacks: list[str] = []
        if restart is None:
            restart = self._chain[0]
            self.restart_reason = ("the FMU declares canGetAndSetFMUstate: state snapshot after initialisation"
                                   if restart == "snapshot" else
                                   "the FMU cannot get/set its state: reset and re-initialise")
        else:
            self.restart_reason = "forced by the caller"
        if restart not in RESTART_METHODS:
            raise VariableError(f"key 'plant.restart': expected one of {', '.join(RESTART_METHODS)}, "
                                f"found {restart!r}")
        if restart not in self._chain:
            why = ("the FMU cannot get/set its state" if restart == "snapshot"
                   else "the FMU declares canBeInstantiatedOnlyOncePerProcess")
            raise VariableError(f"key 'plant.restart': {restart!r} is not possible: {why}; possible: "
                                f"{', '.join(self._chain)}")
        self.restart_method = restart
        self._restart_checked = False
        self.sha256 = sha256_file(self.path)
        self._instantiate()
        self._initialize()
        if self.restart_method == "snapshot":
            self._take_snapshot()
        self._bind()
        self._needs_restart = False

    def _take_snapshot(self) -> None:
        try:
            self._snapshot = self._fmu.getFMUState() if self.fmi3 else self._fmu.getFMUstate()
        except Exception as exc:  # noqa: BLE001 - a declared capability that does not work
            self._degrade(f"getFMUState failed ({exc})")

    def _log(self, status: int, message: bytes | str) -> None:
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        self.log.append(f"[{_STATUS[status] if 0 <= status < len(_STATUS) else status}] {text}")
        del self.log[:-50]

    def _log_tail(self) -> str:
        return " | ".join(self.log[-3:]) or "(empty)"

    def _fmu_classes(self) -> tuple[type, type]:
        """The fmpy classes (FMI 2, FMI 3) of this kind."""
        raise NotImplementedError

    def _instantiate(self) -> None:
        desc = self.description
        cls2, cls3 = self._fmu_classes()
        common = dict(unzipDirectory=self._tmp, modelIdentifier=desc.model_identifiers[self.kind],
                      instanceName="smcilc", libraryPath=self._library)
        cwd = os.getcwd()  # fmpy changes into the binary's folder and does not change back if loading fails
        try:
            fmu = cls3(guid=desc.guid, **common) if self.fmi3 else cls2(guid=desc.guid, **common)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception when the library does not load
            raise FmuInputError(f"{self.path}: cannot load the binary {self._library}: {exc}") from None
        finally:
            os.chdir(cwd)
        try:
            if self.fmi3:
                fmu.instantiate(logMessage=lambda env, status, category, message: self._log(status, message))
            else:
                self._callbacks = _fmi2_callbacks(id(self), self._log)
                fmu.instantiate(callbacks=self._callbacks)
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception on a NULL instance
            raise FmuError(f"{self.path}: instantiation failed: {exc}; FMU log: {self._log_tail()}") from None
        self._fmu = fmu

    def _set_values(self, entries) -> None:
        fmu, version = self._fmu, 3 if self.fmi3 else 2
        for var, values in entries:
            setter = getattr(fmu, SETTERS[version][var.type])
            setter([var.value_reference], list(values))

    def _initialize(self) -> None:
        fmu = self._fmu
        stage = "configuration mode"
        try:
            if self.settings.configuration:
                fmu.enterConfigurationMode()
                self._set_values(self.settings.configuration)
                fmu.exitConfigurationMode()
            stage = "setting start values"
            if not self.fmi3:
                fmu.setupExperiment(startTime=self.start_time)
            self._set_values(self.settings.instantiated)
            stage = "initialisation"
            if self.fmi3:
                fmu.enterInitializationMode(startTime=self.start_time)
            else:
                fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            self._after_initialize()
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise FmuError(f"{self.path}: {stage} failed: {exc}; FMU log: {self._log_tail()}") from None

    def _after_initialize(self) -> None:
        """Kind-specific steps right after exitInitializationMode (model exchange: the initial event)."""

    def _bind(self) -> None:
        """Called once the instance is initialised, and after each re-instantiation (the co-simulation
        hot loop binds its C functions here)."""

    # -- restart -----------------------------------------------------------------------------------------
    def _degrade(self, reason: str) -> None:
        """Fall back to the next restart method (only when the method was not forced)."""
        if not self._auto_restart:
            raise FmuError(f"{self.path}: restart by {self.restart_method} failed: {reason}; "
                           f"FMU log: {self._log_tail()}")
        position = self._chain.index(self.restart_method)
        if position + 1 >= len(self._chain):
            raise FmuError(f"{self.path}: restart by {self.restart_method} failed: {reason}, and no other method "
                           f"is left (tried {', '.join(self._chain)}); FMU log: {self._log_tail()}")
        method = self._chain[position + 1]
        self.restart_fallbacks.append(f"{self.restart_method} -> {method}: {reason}")
        self._log(1, f"restart method {self.restart_method} does not work ({reason}); using {method}")
        self.restart_reason = f"{self.restart_method} did not work ({reason})"
        self.restart_method = method

    def restart(self) -> None:
        """Bring the FMU back to its state right after initialisation.

        A method chosen automatically falls back (snapshot -> reset -> re-instantiation) when the FMU
        fails it; :attr:`restart_fallbacks` records why.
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
                    self._degrade(f"reset failed ({exc})")
                    self.restart()
            else:
                with contextlib.suppress(Exception):  # the old instance may be broken already
                    fmu.terminate()
                    fmu.freeInstance()
                self._fmu = None
                self._instantiate()
                self._initialize()
                self._bind()
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise FmuError(f"{self.path}: restart by {self.restart_method} failed: {exc}; "
                           f"FMU log: {self._log_tail()}") from None

    def _set_no_rollback(self, value: bool) -> None:
        """The ``noSetFMUStatePriorToCurrentPoint`` of the next doStep calls (co-simulation only)."""

    def _check_restart(self, n: int, k: int | str) -> None:
        """Run a probe trial fresh and after a restart; fall back until the repeat reproduces it.

        The fresh trial is stepped with ``noSetFMUStatePriorToCurrentPoint = true``, each repeat with the flag
        its restart method steps with (false after a snapshot restore).  The probe runs on behalf of the first
        trial ``k`` and a failure in it is reported as that trial's.
        """
        self._restart_checked = True
        probe, zeros = np.full(self.input_shape(n), self.probe_amplitude), np.zeros(n)
        probes = 1
        label = f"restart-check trial 1 (before {trial_name(k)})"
        self._announce(label, n)
        self._set_no_rollback(True)
        first = self._simulate(probe, zeros, label)
        tolerance = restart_tolerance(first)
        while True:
            probes += 1
            label = f"restart-check trial {probes} (before {trial_name(k)})"
            self._announce(label, n)
            self.restart()
            snapshot = self.restart_method == "snapshot"
            self._set_no_rollback(not snapshot)
            again = self._simulate(probe, zeros, label)
            diff = float(np.max(np.abs(again - first)))
            if diff <= tolerance:
                self.restart_reason += f"; checked: a repeat trial after restart by {self.restart_method} " \
                                       f"reproduces the first (max difference {diff:.3g})"
                if self.kind == "cs" and not self.rollback:
                    self.rollback = ("honoured: the fresh trial stepped with noSetFMUStatePriorToCurrentPoint = true "
                                     "equals the repeat after a snapshot restore stepped with false" if snapshot else
                                     f"not needed: restart by {self.restart_method}, every step with "
                                     "noSetFMUStatePriorToCurrentPoint = true")
                break
            reason = (f"a repeat trial after restart by {self.restart_method} differs from the first by {diff:.3g}: "
                      "the restart does not restore the initial state")
            if snapshot and self.kind == "cs":
                probes += 1
                label = f"restart-check trial {probes} (before {trial_name(k)})"
                self._announce(label, n)
                self.restart()
                self._set_no_rollback(True)
                same_flag = float(np.max(np.abs(self._simulate(probe, zeros, label) - first)))
                if same_flag <= tolerance:
                    evidence = (f"after a snapshot restore a trial stepped with false differs from the fresh "
                                f"instance's (stepped with true) by {diff:.3g}; stepped with true it reproduces it")
                    reason = f"the FMU does not honour noSetFMUStatePriorToCurrentPoint = false ({evidence})"
                    self.rollback = f"not honoured: {evidence}"
                else:
                    self.rollback = ("not decided: the snapshot restore itself does not reproduce the fresh trial "
                                     f"(difference {same_flag:.3g} when stepped with true)")
            if self.restart_method == "reinstantiate" and self._auto_restart:
                # even a fresh instance differs: the FMU itself is not repeatable (identification reports it)
                self.restart_reason += f"; WARNING: {reason} (the FMU's trials are not repeatable)"
                break
            self._degrade(reason)
        self._set_no_rollback(self.restart_method != "snapshot")
        self._needs_restart = True

    # -- trials --------------------------------------------------------------------------------------------
    def _announce(self, label: int | str | None, n: int, tracked: bool = True) -> None:
        if self.on_trial is not None:
            self.on_trial(label, n, tracked)

    def _simulate(self, u: np.ndarray, tau: np.ndarray, k: int | str, at_start: bool = False) -> np.ndarray:
        """One trial from the current state: y(1..N) (y(0..N-1) ``at_start``) for u(0..N-1), tau(0..N-1)."""
        raise NotImplementedError

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0,
              sample: str = "end") -> np.ndarray:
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
            When the output of step t is read: ``"end"`` at the end of the step, giving y(t+1) (the
            paper's convention); ``"start"`` after setting u(t), tau(t), before the step, giving y(t) --
            what an output with direct feedthrough from u needs.

        Returns
        -------
        ndarray, shape (N,)
            Output y(1..N) (``sample="end"``) or y(0..N-1) (``sample="start"``).
        """
        if sample not in SAMPLES:
            raise ValueError(f"sample must be one of {', '.join(SAMPLES)}, got {sample!r}")
        u = np.ascontiguousarray(u, dtype=float)
        n = u.shape[0] if u.ndim else 0
        tau = np.zeros(n) if tau is None else np.ascontiguousarray(tau, dtype=float)
        if tau.shape != (n,) or u.shape != self.input_shape(n):
            raise ValueError(f"u must have shape {self.input_shape(n)} and tau ({n},) (samples x inputs), got "
                             f"{u.shape} and {tau.shape}")
        if self.disturbance_port is None and np.any(tau != 0):
            raise FmuInputError(f"{self.path}: the FMU has no disturbance input (plant.disturbance), but the "
                                "scenario's disturbance is non-zero")
        self._announce(k, n)
        try:
            if not self._restart_checked and n and not self._needs_restart:
                self._check_restart(n, k)
                self._announce(k, n)
            if self._needs_restart:
                self.restart()
            self._needs_restart = True
            y = self._simulate(u, tau, k, sample == "start")
        finally:
            self._announce(None, 0)
        finite = np.isfinite(y) if y.ndim == 1 else np.isfinite(y).all(axis=1)
        bad = np.flatnonzero(~finite)
        if bad.size:
            t, value = int(bad[0]), y[bad[0]]
            if y.ndim == 2:  # the first output that is not finite
                column = int(np.flatnonzero(~np.isfinite(value))[0])
                value = f"{self.output_ports[column].name} = {value[column]}"
            raise FmuError(
                f"{self.path}: {trial_name(k)}, sample t={t}: output {'y(t)' if sample == 'start' else 'y(t+1)'} "
                f"is not finite ({value})",
                trial=k, sample=t, cause="non-finite",
            )
        return y

    def input_shape(self, n: int) -> tuple[int, ...]:
        """The shape of a trial's input ``u``: (N,) for a SISO plant, (N, m) with several channels."""
        return (n, len(self.input_ports)) if self.mimo else (n,)

    @property
    def output_values(self) -> int:
        """Values the FMU returns per sample (every element of every output variable read)."""
        return self.channels.n_out_values

    # -- bookkeeping ---------------------------------------------------------------------------------------
    @property
    def unzip_directory(self) -> str:
        """Where the FMU was extracted (deleted by :meth:`close`)."""
        return self._tmp

    def _info_extra(self) -> dict:
        return {}

    def info(self) -> FmuInfo:
        """Metadata for result manifests (with several channels: names, feedthrough and attributes per channel)."""
        desc = self.description

        def declared(out: Port):
            return desc.dependencies.get(out.variable.name) if out.variable.causality == "output" else None

        deps = [declared(out) for out in self.output_ports]
        feed = tuple(tuple(desc.feedthrough(out.name, q.name) if d is not None else None for q in self.input_ports)
                     for out, d in zip(self.output_ports, deps, strict=True))
        names_in, names_out = (tuple(q.name for q in ports) for ports in (self.input_ports, self.output_ports))
        return FmuInfo(
            path=str(self.path), sha256=self.sha256, fmi_version=desc.fmi_version, model_name=desc.model_name,
            step_size=self.step_size, restart_method=self.restart_method, can_get_set_state=self.can_get_set_state,
            restart_fallbacks=tuple(self.restart_fallbacks), kind=self.kind, restart_reason=self.restart_reason,
            input=names_in if self.mimo else names_in[0],
            disturbance=self.disturbance_port.name if self.disturbance_port else None,
            output=names_out if self.mimo else names_out[0], feedthrough=feed if self.mimo else feed[0][0],
            output_dependencies=tuple(deps) if self.mimo else deps[0], generation_tool=desc.generation_tool,
            start_time=self.start_time, parameters=self.parameter_record, input_attributes=self.input_attributes,
            rollback=self.rollback, **self._info_extra(),
        )

    def close(self) -> None:
        """Free the instance and delete the extracted files."""
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if self._snapshot is not None:
                    (fmu.freeFMUState if self.fmi3 else fmu.freeFMUstate)(self._snapshot)
                fmu.terminate()
                fmu.freeInstance()
            except Exception:  # noqa: BLE001, S110 - best effort while tearing down
                pass
        self._snapshot = None
        _FMI2_LOG_TARGETS.pop(id(self), None)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class Channels:
    """Where the channels sit in the value rows exchanged with the FMU each sample.

    Attributes
    ----------
    in_vrs, out_vrs : tuple of int
        The distinct input variables (control inputs, then the disturbance) and output variables, set and read
        whole each sample.
    in_sizes, out_sizes : tuple of int
        Their numbers of elements (FMI 3 arrays).
    u_columns, y_columns : tuple of int
        The column of each control input in the input row, and of each output in the output row.
    tau_column : int or None
        The disturbance's column.
    """

    in_vrs: tuple[int, ...]
    in_sizes: tuple[int, ...]
    u_columns: tuple[int, ...]
    tau_column: int | None
    out_vrs: tuple[int, ...]
    out_sizes: tuple[int, ...]
    y_columns: tuple[int, ...]

    @property
    def n_in_values(self) -> int:
        return sum(self.in_sizes)

    @property
    def n_out_values(self) -> int:
        return sum(self.out_sizes)

    @property
    def one_value_per_reference(self) -> bool:
        """Only scalar variables: what the native trial loop passes (one value per value reference)."""
        return self.n_in_values == len(self.in_vrs) and self.n_out_values == len(self.out_vrs)


def channel_layout(inputs: tuple[Port, ...], disturbance: Port | None, outputs: tuple[Port, ...]) -> Channels:
    """The :class:`Channels` of a plant's ports."""
    in_ports = [*inputs, *([disturbance] if disturbance is not None else [])]
    in_vrs, in_sizes, columns = port_row(in_ports)
    out_vrs, out_sizes, out_columns = port_row(list(outputs))
    return Channels(in_vrs=tuple(in_vrs), in_sizes=tuple(in_sizes), u_columns=tuple(columns[q.name] for q in inputs),
                    tau_column=None if disturbance is None else columns[disturbance.name], out_vrs=tuple(out_vrs),
                    out_sizes=tuple(out_sizes), y_columns=tuple(out_columns[q.name] for q in outputs))


def restart_tolerance(first: np.ndarray) -> float:
    """How far a repeat of the trial ``first`` may differ and still be equal: rounding of the output.

    :data:`RESTART_ULPS` units in the last place of its largest magnitude plus :data:`RESTART_VARIATION` of its
    variation -- not of its offset: a restart that leaves 1e-11 K on an output of 288 K varying by 1e-3 K differs.
    """
    if not first.size:
        return 0.0
    variation = float(np.max(first) - np.min(first))
    return RESTART_ULPS * float(np.spacing(np.max(np.abs(first)))) + RESTART_VARIATION * variation


def port_row(ports: list[Port]) -> tuple[list[int], list[int], dict[str, int]]:
    """Layout of the input values written each sample.

    Returns the value references of the distinct input variables, their sizes, and the column of each
    port (by name) in the concatenated row of all their elements.
    """
    vrs, sizes, columns, offsets = [], [], {}, {}
    for port in ports:
        vr = port.value_reference
        if vr not in offsets:
            offsets[vr] = sum(sizes)
            vrs.append(vr)
            sizes.append(port.size)
        columns[port.name] = offsets[vr] + port.index
    return vrs, sizes, columns


def start_row(desc: FmuDescription, ports: list[Port], settings) -> np.ndarray:
    """Initial values of every input element (start values, then the scenario's start_values)."""
    vrs, sizes, _ = port_row(ports)
    given = {var.value_reference: values for var, values in settings.instantiated}
    row = []
    for vr, size in zip(vrs, sizes, strict=True):
        var = desc.by_value_reference(vr)
        if vr in given:
            values = [float(v) for v in given[vr]]
        elif var.start not in (None, ""):
            values = [float(v) for v in var.start.split()]
        else:
            values = [0.0] * size
        row += values if len(values) == size else [values[0]] * size
    return np.asarray(row, dtype=float)
