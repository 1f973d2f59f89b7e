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

from smcilc.cosim.fmi.instance import SETTERS, port_row, start_row


def plain_trial(plant, u: np.ndarray, tau: np.ndarray | None = None) -> np.ndarray | str:
    """``y(1..N)`` of a fresh instance of ``plant``'s FMU stepped by fmpy for ``u`` (and ``tau``).

    Parameters
    ----------
    plant : FmuPlant
        The opened co-simulation FMU (its extracted files, variables and start values are used).
    u, tau : ndarray, shape (N,)

    Returns
    -------
    ndarray or str
        The outputs, or why the trial could not be run (then nothing is compared).
    """
    if plant.only_once:
        return "not run: the FMU declares canBeInstantiatedOnlyOncePerProcess (no second instance)"
    desc = plant.description
    ports = [plant.input_port] + ([plant.disturbance_port] if plant.disturbance_port else [])
    vrs, _, columns = port_row(ports)
    row = start_row(desc, ports, plant.settings)
    u_col = columns[plant.input_port.name]
    tau_col = columns[plant.disturbance_port.name] if plant.disturbance_port else None
    out = plant.output_port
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
        y = np.empty(u.size)
        for t in range(u.size):
            row[u_col] = u[t]
            if tau_col is not None:
                row[tau_col] = 0.0 if tau is None else tau[t]
            if plant.fmi3:
                fmu.setFloat64(vrs, row.tolist())
                fmu.doStep(currentCommunicationPoint=t0 + t * h, communicationStepSize=h)
                y[t] = fmu.getFloat64([out.value_reference], nValues=out.size)[out.index]
            else:
                fmu.setReal(vrs, row.tolist())
                fmu.doStep(currentCommunicationPoint=t0 + t * h, communicationStepSize=h)
                y[t] = fmu.getReal([out.value_reference])[0]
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
