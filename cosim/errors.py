"""The two families of errors the tool reports, and the exit code each maps to (DESIGN.md section 3).

- :class:`InputError` (a ``ValueError``): bad input -- scenario, CLI, archive, model description,
  variable choice, unsafe gain design.  Exit code 2.
- :class:`PlantError` (a ``RuntimeError``): the plant failed while it ran -- an FMI error status,
  non-finite output, a crash, an exit, a timeout, memory.  Exit code 3.

Raise a subclass of one of them with a one-line message that names the file, key or variable, what was
expected and what was found.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: the message names the file, key or variable, what was expected and what was found."""


class PlantError(RuntimeError):
    """The plant failed while it ran: the message names the cause, the trial and the sample."""
