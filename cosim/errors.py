"""The two families of errors the tool reports, and the exit code each maps to (docs/results.md: "Exit status").

- :class:`InputError` (a ``ValueError``): bad input -- scenario, CLI, archive, model description,
  variable choice, unsafe gain design.  Exit code 2.
- :class:`PlantError` (a ``RuntimeError``): the plant failed while it ran -- an FMI error status,
  non-finite output, a crash, an exit, a timeout, memory.  Exit code 3.
- :class:`ClusterError` (a ``RuntimeError``): the Dask cluster cannot be used -- unreachable, no worker,
  lost.  Exit code 3.

Raise a subclass of one of them with a one-line message that names the file, key or variable, what was
expected and what was found.  :func:`smcilc.cosim.cli.main` maps them to the exit codes below; anything else
is an internal error (exit 4).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_CHECK_FAILED = 1  # a verification or regression check failed
EXIT_INPUT = 2  # InputError: scenario, command line, archive, model description, output folder
EXIT_PLANT = 3  # PlantError: error status, non-finite output, crash, exit, timeout, memory
EXIT_INTERNAL = 4  # a bug: "internal error, please report" (traceback only with --debug)
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + 15), handled like Ctrl-C
EXIT_HANGUP = 129  # SIGHUP (128 + 1), handled like Ctrl-C


class InputError(ValueError):
    """Bad input: the message names the file, key or variable, what was expected and what was found."""


class PlantError(RuntimeError):
    """The plant failed while it ran: the message names the cause, the trial and the sample.

    Parameters
    ----------
    message : str
        One line: cause, trial, sample, FMU log tail.
    trial : int or str, optional
        The trial that failed: a campaign trial number, or a label such as
        ``"identification trial 3 of 16"``.
    sample : int, optional
        The sample ``t`` (0-based communication step) reached, when known.
    cause : str, optional
        Short machine-readable cause: ``"status"``, ``"non-finite"``, ``"signal"``, ``"exit"``,
        ``"timeout"``, ``"memory"``, ...
    """

    def __init__(self, message: str, *, trial: int | str | None = None, sample: int | None = None,
                 cause: str | None = None) -> None:
        super().__init__(message)
        self.trial = trial
        self.sample = sample
        self.cause = cause


class ClusterError(RuntimeError):
    """The Dask cluster cannot be used: the scheduler is unreachable or lost, or no worker joins it."""


def trial_name(k: int | str) -> str:
    """How messages name a trial: ``"trial 7"``, or a label given as a string (``"identification trial 3 of 16"``)."""
    return k if isinstance(k, str) else f"trial {k}"
