"""Model-exchange plant adapter: the FMU integrated between samples by a well-kept ODE solver.

:class:`MePlant` offers the master the same interface as :class:`smcilc.cosim.fmi.plant.FmuPlant`
(``trial(u, tau, k) -> y``, ``info()``, ``start_time``, ``step_size``, ``close()``) for an FMI 2.0 or
3.0 *model exchange* FMU.  Opening, start values and the checked restart are
:class:`smcilc.cosim.fmi.instance.FmuInstance`'s.  Per trial, for each sample t = 0..N-1:

1. at t0 + t h the inputs u(t), tau(t) are set in event mode (an input event: the FMU may update its
   discrete states), then the FMU goes back to continuous-time mode and the solver is re-initialised
   (the right-hand side is discontinuous there);
2. the states are integrated to t0 + (t+1) h with the inputs held (zero-order hold), stopping exactly
   at every *time event* (``nextEventTime`` of the last event iteration), at every *state event*
   (a sign change of an event indicator, located by CVode's root finding, or for the scipy solvers
   by bisection on the dense output to 1e-12 relative) and handling *step events*
   (``completedIntegratorStep`` asks for event mode); each event runs the event iteration
   (``newDiscreteStates`` / ``updateDiscreteStates`` until no new discrete states are needed);
3. y(t+1) is read (``sample="start"``: y(t) is read after step 1 instead, for a direct feedthrough).

Solvers (``[plant] solver``): ``"cvode"`` -- SUNDIALS CVode (BDF, Newton with a dense Jacobian) as
shipped in fmpy (``fmpy.sundials``), with a stop time at each sample and event so it never
integrates past one; ``"bdf"``, ``"radau"``, ``"lsoda"`` -- :func:`scipy.integrate.solve_ivp` with
that method, one call per stretch between events (an indicator changing sign twice within one
sample is missed by the scipy solvers, as by any check at step ends).
Tolerances: relative ``tolerance`` (default :data:`DEFAULT_TOLERANCE`), absolute ``tolerance``
times each state's nominal value; largest step ``max_step`` (default: the sample time).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model

from smcilc.cosim.errors import trial_name
from smcilc.cosim.fmi.archive import FmuError
from smcilc.cosim.fmi.instance import FmuInstance, start_row
from smcilc.cosim.fmi.variables import VariableError

SOLVERS = ("cvode", "bdf", "radau", "lsoda")
DEFAULT_TOLERANCE = 1e-8
_SCIPY_METHODS = {"bdf": "BDF", "radau": "Radau", "lsoda": "LSODA"}


class _HeldInputs:
    """fmpy's CVodeSolver calls ``input.apply(t)`` in its root function; inputs here are held per sample."""

    def apply(self, time, continuous=True, discrete=True, after_event=False) -> None:
        return None


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-12 * max(1.0, abs(a), abs(b))


class MePlant(FmuInstance):
    """A model-exchange FMU integrated trial by trial.

    Parameters
    ----------
    path, input, disturbance, output, step_size, start_values, restart, start_time, allow_local_output,
    probe_amplitude
        As for :class:`smcilc.cosim.fmi.instance.FmuInstance`.
    solver : {"cvode", "bdf", "radau", "lsoda"}, optional
        The integrator (default ``"cvode"``).
    tolerance : float, optional
        Relative tolerance (default :data:`DEFAULT_TOLERANCE`).
    max_step : float, optional
        Largest integration step (default: the sample time).
    """

    kind = "me"

    def __init__(self, path, *, solver: str | None = None, tolerance: float | None = None,
                 max_step: float | None = None, **kwargs) -> None:
        self.solver = solver or "cvode"
        if self.solver not in SOLVERS:
            raise VariableError(f"key 'plant.solver': expected one of {', '.join(SOLVERS)}, found {solver!r}")
        if tolerance is not None and not 0 < tolerance < 1:
            raise VariableError(f"key 'plant.tolerance': expected 0 < tolerance < 1, found {tolerance!r}")
        self.tolerance = float(tolerance or DEFAULT_TOLERANCE)
        self._max_step = max_step
        super().__init__(path, **kwargs)

    def _fmu_classes(self):
        return FMU2Model, FMU3Model

    # -- events ------------------------------------------------------------------------------------------
    def _event_iteration(self) -> float:
        """Update the discrete states until they settle; returns the next time event (inf if none)."""
        update = self._fmu.updateDiscreteStates if self.fmi3 else self._fmu.newDiscreteStates
        for _ in range(1000):
            need, terminate, _, _, defined, next_time = update()
            if terminate:
                raise FmuError(f"{self.path}: the FMU requested termination during event handling; "
                               f"FMU log: {self._log_tail()}")
            if not need:
                return float(next_time) if defined else math.inf
        raise FmuError(f"{self.path}: the event iteration did not converge in 1000 rounds")

    def _after_initialize(self) -> None:
        self._initial_next_event = self._event_iteration()  # the FMU is in event mode after initialisation
        self._fmu.enterContinuousTimeMode()

    def _bind(self) -> None:
        desc = self.description
        ch = self.channels
        self._vrs = list(ch.in_vrs)
        self._u_col = list(ch.u_columns) if self.mimo else ch.u_columns[0]
        self._tau_col = ch.tau_column
        self._row = start_row(desc, self.input_ports + ((self.disturbance_port,) if self.disturbance_port else ()),
                              self.settings)
        self.max_step = float(self._max_step or self.step_size)
        self._needs_completed = desc.capabilities["me"].get("needsCompletedIntegratorStep", False)

    def _event(self, time: float) -> float:
        fmu = self._fmu
        fmu.enterEventMode()
        next_event = self._event_iteration()
        fmu.enterContinuousTimeMode()
        return next_event

    # -- integration ---------------------------------------------------------------------------------------
    def _set_inputs(self, row: np.ndarray) -> None:
        (self._fmu.setFloat64 if self.fmi3 else self._fmu.setReal)(self._vrs, row.tolist())

    def _get_output(self) -> float | np.ndarray:
        ch = self.channels
        if self.fmi3:
            values = self._fmu.getFloat64(list(ch.out_vrs), nValues=ch.n_out_values)
        else:
            values = self._fmu.getReal(list(ch.out_vrs))
        if not self.mimo:
            return values[ch.y_columns[0]]
        return np.array([values[c] for c in ch.y_columns])

    def _simulate(self, u: np.ndarray, tau: np.ndarray, k: int | str, at_start: bool = False) -> np.ndarray:
        try:
            return self._integrate(u, tau, k, at_start)
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy/CVode report FMI and solver errors as exceptions
            raise FmuError(f"{self.path}: {trial_name(k)}: {exc}; FMU log: {self._log_tail()}", trial=k,
                           cause="status") from None

    def _integrate(self, u: np.ndarray, tau: np.ndarray, k: int | str, at_start: bool = False) -> np.ndarray:
        fmu, n = self._fmu, u.shape[0]
        t0, h = self.start_time, self.step_size
        y = np.empty((n, len(self.output_ports)) if self.mimo else n)
        row = self._row.copy()
        next_event = self._initial_next_event
        stepper = _CVode(self) if self.solver == "cvode" else _Scipy(self)
        time = t0
        for t in range(n):
            row[self._u_col] = u[t]
            if self._tau_col is not None:
                row[self._tau_col] = tau[t]
            fmu.enterEventMode()  # an input event at every sample (zero-order hold)
            self._set_inputs(row)
            next_event = self._event_iteration()
            fmu.enterContinuousTimeMode()
            if at_start:  # y(t) with u(t) applied: the instant a direct feedthrough acts
                y[t] = self._get_output()
            stepper.reset(time)
            t_end = t0 + (t + 1) * h
            while not _close(time, t_end):
                target = min(t_end, next_event)
                state_event, time = stepper.step(time, target)
                step_event = False
                if self._needs_completed:
                    step_event, terminate = fmu.completedIntegratorStep()
                    if terminate:
                        raise FmuError(f"{self.path}: {trial_name(k)}, sample t={t}: the FMU requested termination",
                                       trial=k, sample=t, cause="terminate")
                time_event = _close(time, next_event) or time > next_event
                if state_event or time_event or step_event:
                    next_event = self._event(time)
                    stepper.reset(time)
            if not at_start:
                y[t] = self._get_output()
        return y

    def _info_extra(self) -> dict:
        return {"solver": self.solver, "tolerance": self.tolerance, "max_step": self.max_step,
                "trial_loop": "model exchange", "trial_loop_note": f"integrated by {self.solver}"}


class _CVode:
    """fmpy's SUNDIALS CVode over one trial, stopping exactly at each target time."""

    def __init__(self, plant: MePlant) -> None:
        from fmpy.sundials import CVodeSolver
        from fmpy.sundials.libraries import sundials_cvode

        fmu = plant._fmu
        self._solver = CVodeSolver(
            nx=plant.description.n_states, nz=plant.description.n_event_indicators,
            get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
            get_dx=fmu.getContinuousStateDerivatives if plant.fmi3 else fmu.getDerivatives,
            get_z=fmu.getEventIndicators, get_nominals=fmu.getNominalsOfContinuousStates, set_time=fmu.setTime,
            input=_HeldInputs(), startTime=plant.start_time, maxStep=plant.max_step,
            relativeTolerance=plant.tolerance, maxNumSteps=100_000)
        self._stop = sundials_cvode.CVodeSetStopTime
        self._stop.argtypes, self._stop.restype = [ctypes.c_void_p, ctypes.c_double], ctypes.c_int
        self._fmu = fmu

    def reset(self, time: float) -> None:
        self._solver.reset(time)

    def step(self, time: float, target: float) -> tuple[bool, float]:
        self._stop(self._solver.cvode_mem, target)
        _, roots, reached = self._solver.step(time, target)
        if _close(reached, target):
            reached = target
        self._fmu.setTime(reached)
        return bool(np.any(roots)), reached


class _Scipy:
    """:func:`scipy.integrate.solve_ivp` from event to event; state events located on the dense output."""

    def __init__(self, plant: MePlant) -> None:
        fmu, nx, nz = plant._fmu, plant.description.n_states, plant.description.n_event_indicators
        self._fmu, self._nx, self._nz, self._plant = fmu, nx, nz, plant
        self._x = (ctypes.c_double * max(nx, 1))()
        self._dx = (ctypes.c_double * max(nx, 1))()
        self._z = (ctypes.c_double * max(nz, 1))()
        self._get_dx = fmu.getContinuousStateDerivatives if plant.fmi3 else fmu.getDerivatives

    def _load(self, t: float, x: np.ndarray) -> None:
        self._fmu.setTime(t)
        if self._nx:
            self._x[: self._nx] = x.tolist()
            self._fmu.setContinuousStates(self._x, self._nx)

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        self._load(t, x)
        self._get_dx(self._dx, self._nx)
        return np.array(self._dx[: self._nx])

    def _indicators(self, t: float, x: np.ndarray) -> np.ndarray:
        self._load(t, x)
        self._fmu.getEventIndicators(self._z, self._nz)
        return np.array(self._z[: self._nz])

    def reset(self, time: float) -> None:
        nominal = (ctypes.c_double * max(self._nx, 1))()
        if self._nx:
            self._fmu.getNominalsOfContinuousStates(nominal, self._nx)
        self._atol = self._plant.tolerance * np.abs(np.array(nominal[: self._nx]))

    def _first_crossing(self, sol, time: float, target: float, z0: np.ndarray) -> float | None:
        """Earliest time in (time, target] where an indicator leaves the sign it had at ``time``."""
        def changed(t: float) -> bool:
            z = self._indicators(t, sol.sol(t))
            return bool(np.any((z0 != 0) & (np.sign(z) != np.sign(z0))))

        if not changed(target):
            return None
        lo, hi = time, target
        while hi - lo > 1e-12 * max(1.0, abs(hi)):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if changed(mid) else (mid, hi)
        return hi  # just past the crossing, so the event iteration sees the new sign

    def step(self, time: float, target: float) -> tuple[bool, float]:
        from scipy.integrate import solve_ivp

        fmu, nx = self._fmu, self._nx
        event = False
        if nx:
            fmu.getContinuousStates(self._x, nx)
            x0 = np.array(self._x[:nx])
            z0 = self._indicators(time, x0) if self._nz else None
            sol = solve_ivp(self._rhs, (time, target), x0, method=_SCIPY_METHODS[self._plant.solver],
                            rtol=self._plant.tolerance, atol=self._atol, max_step=self._plant.max_step,
                            dense_output=self._nz > 0)
            if not sol.success:
                raise FmuError(f"{self._plant.path}: solve_ivp ({self._plant.solver}) failed: {sol.message}")
            x_end = sol.y[:, -1]
            if self._nz:
                crossing = self._first_crossing(sol, time, target, z0)
                if crossing is not None:
                    event, target, x_end = True, crossing, sol.sol(crossing)
            self._load(target, x_end)
        else:
            fmu.setTime(target)
        return event, target
