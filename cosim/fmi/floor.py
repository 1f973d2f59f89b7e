"""The benchmark's reference loops over an open FMU: the ctypes call floor, the bare C loop, ``simulate_fmu``.

Used by ``smcilc bench`` only; :class:`RawLoop` and :class:`BareCLoop` reach into the
fmpy instance of an :class:`~smcilc.cosim.fmi.plant.FmuPlant`, so they live beside the adapter.
"""

from __future__ import annotations

import ctypes

import numpy as np


class RawLoop:
    """Trials through bare ctypes calls on an open :class:`~smcilc.cosim.fmi.plant.FmuPlant`; no status is checked.

    Parameters
    ----------
    plant : FmuPlant
        The opened FMU; its instance, restart and value references are reused.
    mode : {"floor", "simple", "argtypes"}
        ``"floor"``: function pointers without argtypes, every argument a ctypes
        object built once per horizon (one input row, output cell and time per
        sample), so a step is exactly three foreign calls.  ``"simple"``: the same
        pointers, one preallocated input array written per step.  ``"argtypes"``:
        fmpy's ``dll.<name>`` with its argtypes, converting arguments per call.
    """

    def __init__(self, plant, mode: str) -> None:
        if mode not in ("floor", "simple", "argtypes"):
            raise ValueError(f"raw loop mode must be floor, simple or argtypes, got {mode!r}")
        self.plant = plant
        self.mode = mode
        self.start_time, self.step_size = plant.start_time, plant.step_size
        self._horizon: tuple | None = None

    def _functions(self):
        plant = self.plant
        dll = plant._fmu.dll
        prefix = "fmi3" if plant.fmi3 else "fmi2"
        names = ("SetFloat64", "DoStep", "GetFloat64") if plant.fmi3 else ("SetReal", "DoStep", "GetReal")
        if self.mode == "argtypes":
            return [getattr(dll, prefix + name) for name in names]
        fns = []
        for name in names:
            fn = dll[prefix + name]
            fn.argtypes, fn.restype = None, ctypes.c_int
            fns.append(fn)
        return fns

    def _floor_buffers(self, n: int, n_in: int):
        if self._horizon is None or self._horizon[0] != n:
            inputs = (ctypes.c_double * (n * n_in + 1))()
            outputs = (ctypes.c_double * (n + 1))()
            row, cell = ctypes.c_double * n_in, ctypes.c_double * 1
            steps = [(ctypes.c_double(self.start_time + t * self.step_size),
                      row.from_buffer(inputs, 8 * n_in * t), cell.from_buffer(outputs, 8 * t)) for t in range(n)]
            in_np = np.frombuffer(inputs, dtype=np.float64)[: n * n_in].reshape(n, n_in)
            self._horizon = (n, inputs, outputs, steps, in_np, np.frombuffer(outputs, dtype=np.float64)[:n])
        return self._horizon[3:]

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int = 0) -> np.ndarray:
        """Run one trial: restart, then the bare loop.

        Parameters
        ----------
        u, tau : ndarray, shape (N,)
            Input and disturbance.
        k : int
            Trial number (unused).

        Returns
        -------
        ndarray, shape (N,)
            Output y(1..N).
        """
        plant = self.plant
        plant.restart()
        set_, do_step, get = self._functions()
        n, n_in, fmi3 = len(u), len(plant.input_vrs), plant.fmi3
        tau = np.zeros(n) if tau is None else tau
        in_vr = (ctypes.c_uint32 * n_in)(*plant.input_vrs)
        out_vr = (ctypes.c_uint32 * 1)(plant.output_vr)
        t0, h = self.start_time, self.step_size
        if self.mode == "argtypes":
            comp = plant._fmu.component
            in_val, out_val = (ctypes.c_double * n_in)(), (ctypes.c_double * 1)()
            y = [0.0] * n
            for t, values in enumerate(zip(u.tolist(), tau.tolist(), strict=True)):
                in_val[:] = values[:n_in]
                if fmi3:
                    set_(comp, in_vr, n_in, in_val, n_in)
                    do_step(comp, t0 + t * h, h, False, None, None, None, None)
                    get(comp, out_vr, 1, out_val, 1)
                else:
                    set_(comp, in_vr, n_in, in_val)
                    do_step(comp, t0 + t * h, h, False)
                    get(comp, out_vr, 1, out_val)
                y[t] = out_val[0]
            return np.array(y)
        comp = ctypes.c_void_p(plant._fmu.component)
        c_n_in, c_one, c_h = ctypes.c_size_t(n_in), ctypes.c_size_t(1), ctypes.c_double(h)
        flag = ctypes.c_bool(False) if fmi3 else ctypes.c_int(0)
        extra = [ctypes.byref(ctypes.c_bool()) for _ in range(3)] + [ctypes.byref(ctypes.c_double())]
        if self.mode == "floor":
            steps, in_np, out_np = self._floor_buffers(n, n_in)
            in_np[:, 0] = u
            if n_in > 1:
                in_np[:, 1] = tau
            if fmi3:
                for time_t, row, cell in steps:
                    set_(comp, in_vr, c_n_in, row, c_n_in)
                    do_step(comp, time_t, c_h, flag, *extra)
                    get(comp, out_vr, c_one, cell, c_one)
            else:
                for time_t, row, cell in steps:
                    set_(comp, in_vr, c_n_in, row)
                    do_step(comp, time_t, c_h, flag)
                    get(comp, out_vr, c_one, cell)
            return out_np.copy()
        in_val, out_val, c_t = (ctypes.c_double * n_in)(), (ctypes.c_double * 1)(), ctypes.c_double()
        y = [0.0] * n
        for t, values in enumerate(zip(u.tolist(), tau.tolist(), strict=True)):
            in_val[:] = values[:n_in]
            c_t.value = t0 + t * h
            if fmi3:
                set_(comp, in_vr, c_n_in, in_val, c_n_in)
                do_step(comp, c_t, c_h, flag, *extra)
                get(comp, out_vr, c_one, out_val, c_one)
            else:
                set_(comp, in_vr, c_n_in, in_val)
                do_step(comp, c_t, c_h, flag)
                get(comp, out_vr, c_one, out_val)
            y[t] = out_val[0]
        return np.array(y)

    def info(self):
        """The wrapped plant's :class:`~smcilc.cosim.fmi.plant.FmuInfo`."""
        return self.plant.info()


class BareCLoop:
    """Trials through ``smcilc_bare_fmi2/3`` of the native library: a C loop with no status check at all.

    The physical floor of this FMU: per sample three calls through the FMU's function pointers
    from C, nothing else.  Each trial restarts the plant first, as the runner does.

    Parameters
    ----------
    plant : FmuPlant
        The opened FMU, running its native trial loop (its function pointers and value references
        are reused).

    Raises
    ------
    RuntimeError
        If the plant does not run the native loop (no compiler).
    """

    def __init__(self, plant) -> None:
        if plant.trial_loop != "native":
            raise RuntimeError(f"bare C loop: the plant runs the {plant.trial_loop} loop ({plant.trial_loop_note})")
        self.plant = plant
        self._fn = getattr(plant._native, "smcilc_bare_fmi3" if plant.fmi3 else "smcilc_bare_fmi2")
        self._horizon: tuple | None = None

    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int = 0) -> np.ndarray:
        """Restart, then the bare C loop; returns y(1..N)."""
        plant = self.plant
        plant.restart()
        plant._needs_restart = True
        n, n_in = len(u), len(plant.input_vrs)
        if self._horizon is None or self._horizon[0] != n:
            times = plant.start_time + np.arange(n) * plant.step_size
            self._horizon = (n, np.zeros((n, n_in)), times, np.zeros(n))
        _, inputs, times, outputs = self._horizon
        inputs[:, 0] = u
        if n_in > 1:
            inputs[:, 1] = 0.0 if tau is None else tau
        self._fn(*plant._native_args, inputs.ctypes.data, times.ctypes.data, plant._h, plant._no_rollback.value,
                 outputs.ctypes.data, n)
        return outputs.copy()

    def info(self):
        """The wrapped plant's :class:`~smcilc.cosim.fmi.plant.FmuInfo`."""
        return self.plant.info()


def simulate_fmu_trial(path: str, h: float, u: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """One trial the way a new fmpy user writes it: ``simulate_fmu`` with an input signal."""
    import fmpy

    signal = np.zeros(u.size, dtype=[("time", np.float64), ("u", np.float64), ("tau", np.float64)])
    signal["time"] = h * np.arange(u.size)
    signal["u"], signal["tau"] = u, tau
    result = fmpy.simulate_fmu(path, start_time=0.0, stop_time=h * u.size, step_size=h, output_interval=h,
                               input=signal, output=["y"])
    return np.asarray(result["y"][1 : u.size + 1], dtype=float)
