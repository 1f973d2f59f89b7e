"""Stop signals: SIGINT, SIGTERM and SIGHUP all stop a command the way Ctrl-C does.

Python turns SIGINT into :class:`KeyboardInterrupt`; SIGTERM (``kill``, a batch scheduler, ``timeout``) and
SIGHUP (the terminal closed) would end the process at once -- without the checkpoint, the message and the
clean-up Ctrl-C gives, leaving the worker's temporary folder behind.  :func:`stop_on_signals` makes the three
alike: each raises :class:`KeyboardInterrupt` in the main thread, so every layer's interrupt handling runs
(the worker is killed, the checkpoint stands, temporary files go) and the command line reports the signal
with its exit code 128 + signal number (:data:`STOP_EXIT`: 130, 143, 129).

:func:`deferred` holds the stop signals back for the few renames that commit a result set, so a signal
never leaves half of a set replaced: it is delivered right after.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass

from smcilc.cosim.errors import EXIT_HANGUP, EXIT_INTERRUPTED, EXIT_TERMINATED

__all__ = ["STOP_EXIT", "StopSignals", "deferred", "stop_on_signals"]

STOP_EXIT = {signal.SIGINT: EXIT_INTERRUPTED, signal.SIGTERM: EXIT_TERMINATED, signal.SIGHUP: EXIT_HANGUP}
"""Exit status of a command stopped by each signal (128 + its number)."""


@dataclass
class StopSignals:
    """What :func:`stop_on_signals` saw: the first stop signal received (None: none)."""

    received: signal.Signals | None = None

    @property
    def exit_status(self) -> int:
        """Exit status for the signal received (Ctrl-C's when none was: a KeyboardInterrupt raised otherwise)."""
        return STOP_EXIT[self.received or signal.SIGINT]

    @property
    def name(self) -> str:
        return (self.received or signal.SIGINT).name


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopSignals]:
    """Within the block, SIGINT, SIGTERM and SIGHUP raise :class:`KeyboardInterrupt` in the main thread.

    Yields the :class:`StopSignals` record of the first signal received.  Only the first raises: the clean-up
    it starts (killing the worker, removing temporary folders; bounded in time) is not cut short by a second
    one.  A signal already ignored (``nohup`` ignores SIGHUP, a shell's background job SIGINT) stays
    ignored.  The previous handlers are restored after the block.  Outside the main thread (where Python cannot
    set handlers) nothing changes.
    """
    seen = StopSignals()
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def stop(signum: int, frame) -> None:
        if seen.received is None:  # the first stops the command; later ones do not interrupt its clean-up
            seen.received = signal.Signals(signum)
            raise KeyboardInterrupt

    previous = {}
    for sig in STOP_EXIT:  # a signal ignored by whoever started us stays ignored (nohup, a background job)
        if signal.getsignal(sig) is not signal.SIG_IGN:
            previous[sig] = signal.signal(sig, stop)
    try:
        yield seen
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back during the block (a commit); one that arrived is delivered after.

    The handlers are swapped for one that only records (blocking the signals would not do: the process has
    other threads, any of which the kernel may hand a signal to), then restored and the signals raised again.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {}
    for sig in STOP_EXIT:
        handler = signal.getsignal(sig)
        if handler is not None and handler is not signal.SIG_IGN:  # None: a handler not set from Python
            previous[sig] = signal.signal(sig, lambda signum, frame: arrived.append(signum))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(arrived):
            signal.raise_signal(signum)
