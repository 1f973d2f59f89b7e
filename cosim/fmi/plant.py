"""Co-simulation plant adapter: the FMU stepped sample by sample, trial by trial.

:class:`FmuPlant` opens an FMI 2.0 or 3.0 co-simulation FMU once, instantiates it once, and runs
trials: for t = 0..N-1 it sets ``u(t)`` and ``tau(t)``, calls doStep(h) at t0 + t*h and reads
``y(t+1)`` (``sample="end"``), or reads ``y(t)`` after setting the inputs and before the doStep
(``sample="start"``, for an output with direct feedthrough; always in the ctypes loop).  Opening,
start values and the (checked) restart between trials are :class:`smcilc.cosim.fmi.instance.FmuInstance`'s.
A trial runs in the native trial loop (:mod:`smcilc.cosim.fmi.native`: one C call steps the whole trial
through the FMU's own function pointers) when it can be compiled, else in a ctypes loop calling the
same C functions with preallocated ctypes arrays; both check every returned status, pass identical
arguments and report a failure with the same message.  An FMI 3 array input or output is exchanged
whole each sample (the other elements keep their start values); such FMUs run in the ctypes loop.  With several
channels (``input`` and ``output`` given as lists) a trial maps ``u`` of shape (N, m) to ``y`` of shape (N, p).
"""

from __future__ import annotations

import ctypes

import numpy as np
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from smcilc.cosim.errors import trial_name
from smcilc.cosim.fmi.archive import FmuError
from smcilc.cosim.fmi.instance import RESTART_METHODS, FmuInfo, FmuInstance, start_row
from smcilc.cosim.fmi.native import CALLS, WARNING_CALLBACK, native_library, trial_loop_choice

__all__ = ["RESTART_METHODS", "FmuError", "FmuInfo", "FmuPlant"]
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


class _TrialBuffers:
    """Preallocated memory for trials of ``n`` samples, shared by both trial loops.

    Attributes
    ----------
    n : int
        Trial length.
    inputs : ndarray, shape (n, n_in)
        NumPy view of the input rows passed to set-input: row t holds every element of the input
        variables at sample t (u(t) and tau(t) in their columns, the others at their start values).
    outputs : ndarray, shape (n, n_out)
        NumPy view of the output rows filled by get-output (all elements of the output variable).
    times : ndarray, shape (n,)
        Communication points ``t0 + t h`` of the doStep calls.
    steps : list of tuple
        For the ctypes loop (built on first use): ``(t, c_double(times[t]), input row t, output row t)``.

    Parameters
    ----------
    out : writable buffer, optional
        Memory for the output rows (at least ``n * n_out`` float64); private memory by default.
    """

    def __init__(self, n: int, row: np.ndarray, n_out: int, t0: float, h: float, out=None) -> None:
        self.n, self.n_in, self.n_out = n, row.size, n_out
        self._in = (ctypes.c_double * max(n * self.n_in, 1))()
        out_type = ctypes.c_double * max(n * n_out, 1)
        self._out = out_type() if out is None else out_type.from_buffer(out)
        self.inputs = np.frombuffer(self._in, dtype=np.float64)[: n * self.n_in].reshape(n, self.n_in)
        self.inputs[:] = row
        self.outputs = np.frombuffer(self._out, dtype=np.float64)[: n * n_out].reshape(n, n_out)
        self.times = np.ascontiguousarray(t0 + np.arange(n) * h, dtype=np.float64)
        self.pointers = (ctypes.addressof(self._in), self.times.ctypes.data, ctypes.addressof(self._out))
        self._steps: list | None = None

    @property
    def steps(self) -> list:
        if self._steps is None:
            row_type, cell_type = ctypes.c_double * self.n_in, ctypes.c_double * self.n_out
            row_bytes, cell_bytes = ctypes.sizeof(row_type), ctypes.sizeof(cell_type)
            self._steps = [
                (t, ctypes.c_double(time_t), row_type.from_buffer(self._in, t * row_bytes),
                 cell_type.from_buffer(self._out, t * cell_bytes))
                for t, time_t in enumerate(self.times.tolist())
            ]
        return self._steps


class FmuPlant(FmuInstance):
    """A co-simulation FMU stepped trial by trial.

    Parameters are those of :class:`smcilc.cosim.fmi.instance.FmuInstance` (the FMU file, the variables, step
    size, start values, restart method, start time), and:

    trial_loop : {"auto", "native", "ctypes"}, optional
        Which loop runs a trial; default ``$SMCILC_TRIAL_LOOP`` or ``"auto"`` (native when it can
        be compiled, else ctypes). :attr:`trial_loop` tells which one runs.

    Raises
    ------
    smcilc.cosim.fmi.archive.FmuInputError
        If the file is not a usable co-simulation FMU (archive, model description, binary) or a
        variable choice is wrong (bad input, exit 2).
    FmuError
        If instantiation, initialisation or a step fails (the plant failed, exit 3).
    """

    kind = "cs"

    def __init__(self, path, *, trial_loop: str | None = None, **kwargs) -> None:
        self._out_memory = None
        self.trial_loop, self.trial_loop_note = "ctypes", ""
        requested = trial_loop_choice(trial_loop)
        self._requested_loop = requested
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
        super().__init__(path, **kwargs)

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
        ch = self.channels
        vrs = ch.in_vrs
        self._row = start_row(self.description, self.input_ports + ((self.disturbance_port,) if self.disturbance_port
                                                                      else ()), self.settings)
        self._component = ctypes.c_void_p(self._fmu.component)
        self._in_vr = (ctypes.c_uint32 * len(vrs))(*vrs)
        self._n_in = ctypes.c_size_t(len(vrs))
        self._n_values = ctypes.c_size_t(ch.n_in_values)
        self._out_vr = (ctypes.c_uint32 * len(ch.out_vrs))(*ch.out_vrs)
        self._n_out_vr = ctypes.c_size_t(len(ch.out_vrs))
        self._n_out = ctypes.c_size_t(ch.n_out_values)
        self._h = ctypes.c_double(self.step_size)
        # noSetFMUStatePriorToCurrentPoint: false when trials roll the state back by a snapshot
        no_rollback = self.restart_method != "snapshot"
        self._no_rollback = ctypes.c_bool(no_rollback) if self.fmi3 else ctypes.c_int(no_rollback)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last_time = ctypes.c_double()
        self._buffers: _TrialBuffers | None = None
        if self._native is not None and not ch.one_value_per_reference:
            # the native routine passes one value per value reference: FMI 3 arrays use the ctypes loop
            if self._requested_loop == "native":
                raise FmuError(f"{self.path}: trial_loop 'native' requested, but array variables need the ctypes loop")
            self._native, self.trial_loop = None, "ctypes"
            self.trial_loop_note = "array input or output (more values than value references): ctypes loop used"
        if self._native is not None:
            self._native_trial = getattr(self._native, "smcilc_trial_fmi3" if self.fmi3 else "smcilc_trial_fmi2")
            self._native_args = (self._component.value, *(ctypes.cast(f, ctypes.c_void_p).value
                                                          for f in (self._set, self._do_step, self._get)),
                                 ctypes.addressof(self._in_vr), len(vrs), ctypes.addressof(self._out_vr),
                                 len(ch.out_vrs))
            self._fail_sample, self._fail_call = ctypes.c_size_t(), ctypes.c_int()
            self._trial_k = 0
            self._warn = WARNING_CALLBACK(self._native_warning)

    def _set_no_rollback(self, value: bool) -> None:
        self._no_rollback.value = bool(value) if self.fmi3 else int(value)

    def plain_trial(self, u: np.ndarray, tau: np.ndarray | None = None) -> np.ndarray | str:
        """The trial stepped independently of this adapter: a fresh fmpy instance with default arguments.

        See :func:`smcilc.cosim.fmi.plain.plain_trial`; returns why it cannot run instead of the output
        when it cannot (an FMU that may be instantiated only once per process, a failing fresh instance).
        """
        from smcilc.cosim.fmi.plain import plain_trial

        u = np.asarray(u, dtype=float)
        self._announce("the stepping self-check trial (plain fmpy, a fresh instance)", u.size, tracked=False)
        try:
            return plain_trial(self, u, None if tau is None else np.asarray(tau, dtype=float))
        finally:
            self._announce(None, 0)

    def write_outputs_to(self, memory: np.ndarray) -> int:
        """Let every trial write its output rows straight into ``memory`` as the samples are produced.

        ``memory`` is a float64 array (e.g. in shared memory): a process watching it sees how far a
        running trial got, so the worker that hosts the FMU can report the sample reached when the FMU
        crashes or hangs (:mod:`smcilc.cosim.fmi.worker`).  Row t holds the :attr:`output_values` values read at
        sample t.  Trials longer than ``memory`` use private memory.

        Returns
        -------
        int
            The values per sample in ``memory`` (:attr:`output_values`).
        """
        self._out_memory = memory
        self._buffers = None
        return self.output_values

    def _trial_buffers(self, n: int) -> _TrialBuffers:
        """The ctypes buffers of a trial of ``n`` samples (built once per horizon)."""
        buffers = self._buffers
        if buffers is None or buffers.n != n:
            memory = self._out_memory
            width = self.output_values
            out = memory if memory is not None and n * width <= memory.size else None
            buffers = self._buffers = _TrialBuffers(n, self._row, width, self.start_time, self.step_size, out=out)
        return buffers

    def _simulate(self, u: np.ndarray, tau: np.ndarray, k: int | str, at_start: bool = False) -> np.ndarray:
        ch = self.channels
        n = u.shape[0]
        buffers = self._trial_buffers(n)
        buffers.inputs[:, ch.u_columns if self.mimo else ch.u_columns[0]] = u
        if ch.tau_column is not None:
            buffers.inputs[:, ch.tau_column] = tau
        if n:
            self._run(buffers, k, at_start)
        return buffers.outputs[:, ch.y_columns if self.mimo else ch.y_columns[0]].copy()

    def _run(self, buffers: _TrialBuffers, k: int | str, at_start: bool = False) -> None:
        """Step the FMU through one trial; inputs and outputs live in ``buffers``.

        The output row of step t is read after its doStep, or before it when ``at_start``.
        """
        if self.trial_loop == "native":
            self._run_native(buffers, k, at_start)
        else:
            self._run_ctypes(buffers, k, at_start)

    def _run_native(self, buffers: _TrialBuffers, k: int | str, at_start: bool = False) -> None:
        """One C call runs the trial; it stops at the first failing status and says where."""
        self._trial_k = k
        inputs, times, outputs = buffers.pointers
        status = self._native_trial(*self._native_args, inputs, times, self._h, self._no_rollback.value,
                                    int(at_start), outputs, buffers.n, self._warn, ctypes.byref(self._fail_sample),
                                    ctypes.byref(self._fail_call))
        if status:
            self._fail(status, CALLS[self._fail_call.value], k, int(self._fail_sample.value))

    def _native_warning(self, call: int, t: int) -> None:
        self._fail(1, CALLS[call], self._trial_k, t)

    def _run_ctypes(self, buffers: _TrialBuffers, k: int | str, at_start: bool = False) -> None:
        """The fallback loop: three ctypes calls per sample, every status checked."""
        comp, n_in, n_out_vr, h, flag = self._component, self._n_in, self._n_out_vr, self._h, self._no_rollback
        set_, get, do_step, fail = self._set, self._get, self._do_step, self._fail
        in_vr, out_vr = self._in_vr, self._out_vr
        if self.fmi3:
            f1, f2, f3 = (ctypes.byref(f) for f in self._flags)
            last = ctypes.byref(self._last_time)
            n_values, n_out = self._n_values, self._n_out
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row, n_values)
                if status:
                    fail(status, CALLS[0], k, t)
                if at_start:
                    status = get(comp, out_vr, n_out_vr, out, n_out)
                    if status:
                        fail(status, CALLS[2], k, t)
                status = do_step(comp, time_t, h, flag, f1, f2, f3, last)
                if status:
                    fail(status, CALLS[1], k, t)
                if not at_start:
                    status = get(comp, out_vr, n_out_vr, out, n_out)
                    if status:
                        fail(status, CALLS[2], k, t)
        else:
            for t, time_t, row, out in buffers.steps:
                status = set_(comp, in_vr, n_in, row)
                if status:
                    fail(status, CALLS[0], k, t)
                if at_start:
                    status = get(comp, out_vr, n_out_vr, out)
                    if status:
                        fail(status, CALLS[2], k, t)
                status = do_step(comp, time_t, h, flag)
                if status:
                    fail(status, CALLS[1], k, t)
                if not at_start:
                    status = get(comp, out_vr, n_out_vr, out)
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

    def _info_extra(self) -> dict:
        # the FMU's own solver runs at its DefaultExperiment tolerance (none is passed at setup)
        return {"trial_loop": self.trial_loop, "trial_loop_note": self.trial_loop_note,
                "tolerance": self.description.default_experiment["tolerance"]}
