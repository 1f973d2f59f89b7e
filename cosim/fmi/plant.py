"""Co-simulation plant adapter: the FMU stepped sample by sample, trial by trial.

:class:`FmuPlant` opens an FMI 2.0 or 3.0 co-simulation FMU once, instantiates it once, and runs
trials: for t = 0..N-1 it sets ``u(t)`` and ``tau(t)``, calls doStep(h) at t0 + t*h and reads
``y(t+1)``.  Opening, start values and the (checked) restart between trials are
:class:`cosim.fmi.instance.FmuInstance`'s.  The hot loop calls the FMU's C functions directly with
preallocated ctypes arrays and checks every returned status.  An FMI 3 array input or output is
exchanged whole each sample (the other elements keep their start values).
"""

from __future__ import annotations

import ctypes

import numpy as np
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from cosim.fmi.archive import FmuError
from cosim.fmi.instance import RESTART_METHODS, FmuInfo, FmuInstance, port_row, start_row

__all__ = ["RESTART_METHODS", "FmuError", "FmuInfo", "FmuPlant"]
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class _TrialBuffers:
    """Preallocated ctypes memory for trials of ``n`` samples.

    Attributes
    ----------
    n : int
        Trial length.
    inputs : ndarray, shape (n, n_in)
        NumPy view of the input rows passed to set-input: row t holds every element of the input
        variables at sample t (u(t) and tau(t) in their columns, the others at their start values).
    outputs : ndarray, shape (n, n_out)
        NumPy view of the output rows filled by get-output (all elements of the output variable).
    steps : list of tuple
        ``(t, c_double(t0 + t h), input row t, output row t)`` for t = 0..n-1.
    """

    def __init__(self, n: int, row: np.ndarray, n_out: int, t0: float, h: float) -> None:
        self.n = n
        n_in = row.size
        row_type, cell_type = ctypes.c_double * n_in, ctypes.c_double * n_out
        self._in = (ctypes.c_double * max(n * n_in, 1))()
        self._out = (ctypes.c_double * max(n * n_out, 1))()
        self.inputs = np.frombuffer(self._in, dtype=np.float64)[: n * n_in].reshape(n, n_in)
        self.inputs[:] = row
        self.outputs = np.frombuffer(self._out, dtype=np.float64)[: n * n_out].reshape(n, n_out)
        row_bytes, cell_bytes = ctypes.sizeof(row_type), ctypes.sizeof(cell_type)
        self.steps = [
            (t, ctypes.c_double(t0 + t * h), row_type.from_buffer(self._in, t * row_bytes),
             cell_type.from_buffer(self._out, t * cell_bytes))
            for t in range(n)
        ]


class FmuPlant(FmuInstance):
    """A co-simulation FMU stepped trial by trial.

    Parameters are those of :class:`cosim.fmi.instance.FmuInstance` (the FMU file, the variables, step
    size, start values, restart method, start time).

    Raises
    ------
    cosim.errors.InputError
        If the file is not a usable co-simulation FMU or a variable choice is wrong.
    FmuError
        If the FMU fails to instantiate, initialise or step.
    """

    kind = "cs"

    def _fmu_classes(self):
        return FMU2Slave, FMU3Slave

    def _bind(self) -> None:
        self._bind_hot_loop()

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
        ports = [self.input_port] + ([self.disturbance_port] if self.disturbance_port else [])
        vrs, sizes, columns = port_row(ports)
        self._u_col = columns[self.input_port.name]
        self._tau_col = columns[self.disturbance_port.name] if self.disturbance_port else None
        self._row = start_row(self.description, ports, self.settings)
        self._component = ctypes.c_void_p(self._fmu.component)
        self._in_vr = (ctypes.c_uint32 * len(vrs))(*vrs)
        self._n_in = ctypes.c_size_t(len(vrs))
        self._n_values = ctypes.c_size_t(sum(sizes))
        self._out_vr = (ctypes.c_uint32 * 1)(self.output_vr)
        self._one = ctypes.c_size_t(1)
        self._n_out = ctypes.c_size_t(self.output_port.size)
        self._h = ctypes.c_double(self.step_size)
        # noSetFMUStatePriorToCurrentPoint: false when trials roll the state back by a snapshot
        no_rollback = self.restart_method != "snapshot"
        self._no_rollback = ctypes.c_bool(no_rollback) if self.fmi3 else ctypes.c_int(no_rollback)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last_time = ctypes.c_double()
        self._buffers: _TrialBuffers | None = None

    def _trial_buffers(self, n: int) -> _TrialBuffers:
        """The ctypes buffers of a trial of ``n`` samples (built once per horizon)."""
        buffers = self._buffers
        if buffers is None or buffers.n != n:
            buffers = self._buffers = _TrialBuffers(n, self._row, self.output_port.size, self.start_time,
                                                    self.step_size)
        return buffers

    def _simulate(self, u: np.ndarray, tau: np.ndarray, k: int) -> np.ndarray:
        buffers = self._trial_buffers(u.size)
        buffers.inputs[:, self._u_col] = u
        if self._tau_col is not None:
            buffers.inputs[:, self._tau_col] = tau
        if u.size:
            self._run(buffers, k)
        return buffers.outputs[:, self.output_port.index].copy()

    def _run(self, buffers: _TrialBuffers, k: int) -> None:
        """Step the FMU through one trial; inputs and outputs live in ``buffers``."""
        comp, n_in, one, h, flag = self._component, self._n_in, self._one, self._h, self._no_rollback
        set_, get, do_step, fail = self._set, self._get, self._do_step, self._fail
        in_vr, out_vr = self._in_vr, self._out_vr
        if self.fmi3:
            f1, f2, f3 = (ctypes.byref(f) for f in self._flags)
            last = ctypes.byref(self._last_time)
            n_values, n_out = self._n_values, self._n_out
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row, n_values)
                if status:
                    fail(status, "set inputs", k, t)
                status = do_step(comp, time_t, h, flag, f1, f2, f3, last)
                if status:
                    fail(status, "doStep", k, t)
                status = get(comp, out_vr, one, out, n_out)
                if status:
                    fail(status, "get output", k, t)
        else:
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row)
                if status:
                    fail(status, "set inputs", k, t)
                status = do_step(comp, time_t, h, flag)
                if status:
                    fail(status, "doStep", k, t)
                status = get(comp, out_vr, one, out)
                if status:
                    fail(status, "get output", k, t)

    def _fail(self, status: int, what: str, k: int, t: int) -> None:
        name = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        if status == 1:  # a warning is not a failure: record it and go on
            self._log(status, f"{what} returned Warning at trial {k}, sample {t}")
            return
        raise FmuError(
            f"{self.path}: trial {k}, sample t={t}: {what} returned {name}; FMU log: {self._log_tail()}"
        )
