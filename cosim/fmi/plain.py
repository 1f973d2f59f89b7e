"""The stepping self-check's reference: one trial stepped by plain fmpy on a fresh instance.

Nothing of the adapter is shared but the extracted files and the scenario's typed start values: an
``FMU2Slave`` / ``FMU3Slave`` made with its default arguments (instance name, library path, fmpy's own
callbacks), ``instantiate()``, the start values, initialisation at the start time, then per sample
``setReal`` / ``setFloat64`` of the inputs, ``doStep(t0 + t h, h)`` with fmpy's default
``noSetFMUStatePriorToCurrentPoint = true`` and a read of the output after the step -- the way a new fmpy user
steps an FMU, with no restart, no rollback flag of ours, no start-of-step read and neither of the adapter's
trial loops.  The instance is terminated and freed at the end.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from smcilc.cosim.fmi.instance import SETTERS, start_row


def plain_trial(plant, u: np.ndarray, tau: np.ndarray | None = None) -> np.ndarray | str:
    """``y(1..N)`` of a fresh instance of ``plant``'s FMU stepped by fmpy for ``u`` (and ``tau``).

    Parameters
    ----------
    plant : FmuPlant
        The opened co-simulation FMU (its extracted files, variables and start values are used).
    u : ndarray, shape (N,), or (N, m) with several channels
    tau : ndarray, shape (N,)

    Returns
    -------
    ndarray or str
        The outputs, or why the trial could not be run (then nothing is compared).
    """
    if plant.only_once:
        return "not run: the FMU declares canBeInstantiatedOnlyOncePerProcess (no second instance)"
    desc, ch = plant.description, plant.channels
    vrs, out_vrs = list(ch.in_vrs), list(ch.out_vrs)
    row = start_row(desc, plant.input_ports + ((plant.disturbance_port,) if plant.disturbance_port else ()),
                    plant.settings)
    u_col = list(ch.u_columns) if plant.mimo else ch.u_columns[0]
    y_col = list(ch.y_columns) if plant.mimo else ch.y_columns[0]
    tau_col = ch.tau_column
    t0, h = plant.start_time, plant.step_size
    cwd = os.getcwd()
    fmu, instantiated = None, False
    try:
        cls = FMU3Slave if plant.fmi3 else FMU2Slave
        fmu = cls(guid=desc.guid, unzipDirectory=plant.unzip_directory, modelIdentifier=desc.model_identifiers["cs"])
        os.chdir(cwd)
        fmu.instantiate()
        instantiated = True
        version = 3 if plant.fmi3 else 2
        if plant.settings.configuration:
            fmu.enterConfigurationMode()
            for var, values in plant.settings.configuration:
                getattr(fmu, SETTERS[version][var.type])([var.value_reference], list(values))
            fmu.exitConfigurationMode()
        if not plant.fmi3:
            fmu.setupExperiment(startTime=t0)
        for var, values in plant.settings.instantiated:
            getattr(fmu, SETTERS[version][var.type])([var.value_reference], list(values))
        fmu.enterInitializationMode(**({"startTime": t0} if plant.fmi3 else {}))
        fmu.exitInitializationMode()
        n = u.shape[0]
        y = np.empty((n, len(plant.output_ports)) if plant.mimo else n)
        for t in range(n):
            row[u_col] = u[t]
            if tau_col is not None:
                row[tau_col] = 0.0 if tau is None else tau[t]
            if plant.fmi3:
                fmu.setFloat64(vrs, row.tolist())
                fmu.doStep(currentCommunicationPoint=t0 + t * h, communicationStepSize=h)
                y[t] = np.asarray(fmu.getFloat64(out_vrs, nValues=ch.n_out_values))[y_col]
            else:
                fmu.setReal(vrs, row.tolist())
                fmu.doStep(currentCommunicationPoint=t0 + t * h, communicationStepSize=h)
                y[t] = np.asarray(fmu.getReal(out_vrs))[y_col]
        return y
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception on a failing status
        return f"not run: plain fmpy stepping of a fresh instance failed ({exc})"
    finally:
        os.chdir(cwd)
        if instantiated:
            with contextlib.suppress(Exception):
                fmu.terminate()
            with contextlib.suppress(Exception):
                fmu.freeInstance()  # frees the library too (fmpy): the adapter's own load keeps it mapped
        elif fmu is not None:
            with contextlib.suppress(Exception):
                fmu.freeLibrary()
