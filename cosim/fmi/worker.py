"""The worker process that hosts an FMU, and the master's handle on it.

An FMU is foreign native code: a segfault, ``abort()``, ``exit(n)``, a hang or a leak inside it must
end a worker, never the process that writes results and decides the exit status.  The FMU runs in a
child process, ``python -m smcilc.cosim.fmi.worker``, that builds its plant with :func:`open_plant` -- the one
place a plant is constructed from a scenario's ``[plant]`` table -- and :class:`WorkerPlant` is the
master's handle on it.  The worker serves two kinds of requests:

- a **job** (:meth:`WorkerPlant.run_job`): work of a layer above this one that runs in the worker next to
  the FMU, its results in shared memory -- a whole campaign (:mod:`smcilc.cosim.isolation`; what ``smcilc
  run`` uses, chosen by measurement: it costs a few per cent per trial, where a round trip per trial costs
  several times a native-loop trial);
- **trials** one at a time: :class:`WorkerPlant` is then a proxy with the plant interface (``trial``,
  ``info``, ``start_time``, ``step_size``, ``close``; any other attribute of the plant is forwarded), for
  a plant shared by many campaigns (the paper reproduction) and for tests.

Jobs.  This package knows nothing of campaigns: the layer that runs a job registers its handler by
passing it to :meth:`WorkerPlant.run_job` -- a module-level function ``handler(plant, job, region,
progress, send) -> value``.  The master sends the handler's import path ``"package.module:function"``
(:func:`handler_path`), the job (any picklable value, opaque here) and the size of the job's shared
region; the worker imports the handler when the job arrives (:func:`resolve_handler`) and calls it with
the open plant, the job, the region (a uint8 array over shared memory, which the master laid out before
sending the job), the shared output array the plant writes sample by sample (or None) and ``send(obj)``,
which passes one update to the master's ``on_update``.  The handler's return value goes back to the
master as the job's value; an exception it raises is re-raised in the master like any other failure in
the worker (a :class:`~smcilc.cosim.errors.PlantError` with its ``payload`` attribute, if it has one).

Channel: a Unix socket pair carries small framed messages; the trial arrays ``u``, ``tau`` and ``y`` (and a
job's results) live in shared memory (an anonymous ``memfd``).  The plant writes ``y`` into the shared
memory sample by sample (:meth:`FmuPlant.write_outputs_to`), which is how the master knows the sample a
crashed or hung trial reached.

Limits, enforced by the master: each FMU trial must finish within ``trial_timeout`` seconds -- every one the
plant runs, whoever asks for it: a campaign trial, an identification or probe trial, each of the restart
check's probe trials; the plant publishes each as it starts (:class:`_InFlight`, in the shared mapping), so
the master times and names them one by one -- and so must opening the FMU and every other call.  The
worker's private resident memory (checked after each proxied trial and every 50 ms) must stay under
``memory_limit`` MB.  Otherwise the worker is killed and the failure is a
:class:`~smcilc.cosim.fmi.archive.FmuError` naming the cause, the trial, the sample reached and the tail of the
FMU's log.  Ctrl-C (or SIGTERM, SIGHUP: :mod:`smcilc.cosim.cli`) in the master kills the worker at once.

The worker is started with :class:`subprocess.Popen`, never with :mod:`multiprocessing`, so it can be
started from a daemonic process such as a Dask worker ("daemonic processes are not allowed to have
children" applies to multiprocessing only).  It runs in its own session (terminal signals reach the
master only), dies with its master (a thread watches its stdin, which only the master holds open),
and gets a private temporary folder -- where the FMU is extracted -- that the master deletes when the
worker ends, however it ends.  The channel isolates faults; it is not a security sandbox.
"""

from __future__ import annotations

import collections
import contextlib
import importlib
import mmap
import os
import pickle
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import psutil

from smcilc.cosim.errors import InputError, PlantError, trial_name
from smcilc.cosim.fmi.archive import FmuError, FmuInputError
from smcilc.cosim.fmi.instance import SAMPLES, FmuInstance
from smcilc.cosim.fmi.native import native_library, trial_loop_choice
from smcilc.cosim.fmi.plant import FmuPlant

if TYPE_CHECKING:
    from smcilc.cosim.scenario import Scenario

__all__ = ["WorkerError", "WorkerPlant", "handler_path", "open_plant", "resolve_handler"]

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
POLL_S = 0.05  # how often the master looks at a running worker's memory and liveness
SPIN_S = 100e-6  # how long the worker polls for the next message before it sleeps
START_TIMEOUT_S = 60.0  # Python start-up and imports of the worker, before the FMU is opened
CLOSE_TIMEOUT_S = 5.0
_HEADER = struct.Struct("<cI")
MAX_MESSAGE_BYTES = 64 << 20
_FROM_WORKER = frozenset((b"S", b"V", b"K", b"E", b"U"))
_TRIAL = struct.Struct("<I??")  # samples, tau given, output read at the start of each step
_RSS = struct.Struct("<q")
_WORKER_PREFIX = "smcilc-worker-"


def open_plant(scenario: Scenario) -> FmuInstance:
    """Open the scenario's FMU (building a bundled plant first if needed): the ONE place a plant is made.

    Uses the scenario's ``[plant]`` table (and its path, for messages).  The worker process calls it,
    and so does ``--in-process``.  ``plant.kind = "auto"`` takes co-simulation when the FMU declares it
    and model exchange otherwise.  A wrong variable choice raises a :class:`~smcilc.cosim.scenario.ScenarioError`
    naming the scenario file and key; a bundled plant's cached FMU must match the sha256 of its build record.
    """
    from smcilc.cosim.fmi.description import read_description
    from smcilc.cosim.fmi.me import MePlant
    from smcilc.cosim.fmi.variables import VariableError
    from smcilc.cosim.scenario import ScenarioError

    cfg = scenario.plant
    record = None
    if cfg.bundled is not None:
        from smcilc.fmus.build import ensure_bundled_fmu

        record = ensure_bundled_fmu(cfg.bundled, cfg.fmi, kind="me" if cfg.kind == "me" else "cs")
        path = record.path
    else:
        path = cfg.fmu
    kind = cfg.kind
    if kind == "auto":
        kind = "cs" if "cs" in read_description(path).kinds else "me"
    parameters = None
    if cfg.parameters is not None:
        from smcilc.cosim.fmi.ssp import read_parameter_set

        parameters = read_parameter_set(cfg.parameters, cfg.component)
    common = dict(input=cfg.input, disturbance=cfg.disturbance, output=cfg.output, step_size=cfg.step_size,
                  start_values=cfg.start_values, restart=cfg.restart, allow_local_output=cfg.allow_local_output,
                  probe_amplitude=cfg.identification_amplitude, parameters=parameters)
    try:
        if kind == "me":
            plant = MePlant(path, solver=cfg.solver, tolerance=cfg.tolerance, max_step=cfg.max_step, **common)
        else:
            plant = FmuPlant(path, **common)
    except VariableError as exc:
        raise ScenarioError(f"{scenario.path}: {exc}") from None
    if record is not None and plant.sha256 != record.sha256:
        plant.close()
        raise FmuInputError(f"{path}: sha256 {plant.sha256[:16]} differs from its build record "
                            f"({record.sha256[:16]}); rebuild it with `smcilc fmus build --force`")
    return plant


class WorkerError(RuntimeError):
    """The worker process broke its protocol or raised something unexpected (an internal error, exit 4)."""


def handler_path(handler: Callable) -> str:
    """The import path ``"package.module:function"`` by which the worker finds a job handler.

    Raises
    ------
    ValueError
        If ``handler`` is not a module-level function that its path leads back to (a lambda, a closure,
        a method, a function of ``__main__``).
    """
    module, name = getattr(handler, "__module__", None), getattr(handler, "__qualname__", "")
    path = f"{module}:{name}"
    try:
        found = module not in (None, "__main__") and "." not in name and resolve_handler(path) is handler
    except (ImportError, AttributeError):
        found = False
    if not found:
        raise ValueError(f"job handler {path}: the worker imports a job handler by its path, so it must be "
                         "a module-level function of an importable module")
    return path


def resolve_handler(path: str) -> Callable:
    """The job handler of an import path ``"package.module:function"`` (:func:`handler_path`), imported now."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


# -- framing -----------------------------------------------------------------------------------------------
def _send(sock: socket.socket, kind: bytes, payload: bytes = b"") -> None:
    sock.sendall(_HEADER.pack(kind, len(payload)) + payload)


class _BadFrame(Exception):
    """Bytes on the channel that are not one of the protocol's messages."""


class _Reader:
    """Framed messages from a socket, buffered: one read may bring several messages, or part of one.

    Parameters
    ----------
    sock : socket.socket
    kinds : frozenset of bytes, optional
        The message kinds expected; anything else (or an absurd size) raises :class:`_BadFrame`.
    """

    def __init__(self, sock: socket.socket, kinds: frozenset[bytes] | None = None) -> None:
        self.sock, self.kinds, self.buffer = sock, kinds, bytearray()

    def fill(self, flags: int = 0) -> None:
        """Read what the socket has (blocks unless ``flags`` says otherwise); EOFError at its end."""
        data = self.sock.recv(1 << 16, flags)
        if not data:
            raise EOFError
        self.buffer += data

    def pop(self) -> tuple[bytes, bytes] | None:
        """The next complete message, or None if it has not all arrived."""
        if len(self.buffer) < _HEADER.size:
            return None
        kind, size = _HEADER.unpack_from(self.buffer)
        if (self.kinds is not None and kind not in self.kinds) or size > MAX_MESSAGE_BYTES:
            raise _BadFrame(bytes(self.buffer[:16]))
        if len(self.buffer) < _HEADER.size + size:
            return None
        payload = bytes(self.buffer[_HEADER.size:_HEADER.size + size])
        del self.buffer[:_HEADER.size + size]
        return kind, payload

    def message(self, spin_s: float = 0.0) -> tuple[bytes, bytes]:
        """The next message, blocking; poll without sleeping for ``spin_s`` first (the master usually
        answers a trial with the next one within microseconds, and a sleeping process takes far longer to wake)."""
        end = time.perf_counter() + spin_s
        while (found := self.pop()) is None:
            if time.perf_counter() < end:
                with contextlib.suppress(BlockingIOError):
                    self.fill(socket.MSG_DONTWAIT)
            else:
                self.fill()
        return found


def _label(k: int | str) -> bytes:
    return (b"s" + k.encode()) if isinstance(k, str) else (b"i" + str(int(k)).encode())


def _unlabel(data: bytes) -> int | str:
    return data[1:].decode() if data[:1] == b"s" else int(data[1:])


class _InFlight:
    """The FMU trial in flight, in the header of the shared mapping: the worker publishes it (the plant's
    :attr:`~smcilc.cosim.fmi.instance.FmuInstance.on_trial`), the master reads it to time and name each trial.

    Words: a token that changes at every publication (written last), the integer label, the kind of label
    (0: no trial in flight -- the zeroed mapping's state --, -1: the integer, else 1 + the text's length), the
    trial's length (negative: its outputs are not written to the progress array, so the sample reached is not
    known); then the text.
    """

    WORDS, TEXT = 4, 120
    BYTES = 8 * WORDS + TEXT
    _IDLE, _INTEGER = 0, -1

    def __init__(self, shared: mmap.mmap, progress: np.ndarray | None = None) -> None:
        self.words = np.frombuffer(shared, dtype=np.int64, count=self.WORDS)
        self.text = np.frombuffer(shared, dtype=np.uint8, count=self.TEXT, offset=8 * self.WORDS)
        self.progress = progress  # the worker's: the output array the plant writes sample by sample, or None
        self.width = 1  # values the plant writes per sample (every element of every output read)

    def __call__(self, label: int | str | None, n: int, tracked: bool = True) -> None:
        """Publish the trial ``label`` of ``n`` samples as started (None: the plant's trial call ended)."""
        w = self.words
        if label is None:
            w[2] = self._IDLE
        elif isinstance(label, str):
            data = label.encode()[: self.TEXT]
            self.text[: len(data)] = np.frombuffer(data, dtype=np.uint8)
            w[2] = 1 + len(data)
        else:
            w[1], w[2] = int(label), self._INTEGER
        w[3] = n if tracked else -n
        if label is not None and tracked and self.progress is not None and n * self.width <= self.progress.size:
            self.progress[:n * self.width] = np.nan  # the master finds the sample reached as the first NaN
        w[0] += 1

    def read(self) -> tuple[int, int | str | None, int]:
        """``(token, label of the trial in flight or None, its length)``, as the worker last published them."""
        while True:
            token = int(self.words[0])
            kind, length = int(self.words[2]), int(self.words[3])
            label: int | str | None
            if kind == self._IDLE:
                label = None
            elif kind == self._INTEGER:
                label = int(self.words[1])
            else:
                label = bytes(self.text[: min(kind - 1, self.TEXT)]).decode("utf-8", "replace")
            if int(self.words[0]) == token:  # not changed while read
                return token, label, length


class _Arrays:
    """The trial in flight (:class:`_InFlight`), ``u``, ``tau`` and ``y`` of ``capacity`` samples each, then
    ``extra`` bytes for a job, in one shared mapping of a file descriptor."""

    def __init__(self, fd: int, capacity: int, extra: int = 0) -> None:
        self.capacity = capacity
        self.map = mmap.mmap(fd, self.size(capacity, extra))
        self.flight = _InFlight(self.map)
        flat = np.frombuffer(self.map, dtype=np.float64, count=3 * capacity, offset=_InFlight.BYTES)
        self.u, self.tau, self.y = flat[:capacity], flat[capacity:2 * capacity], flat[2 * capacity:3 * capacity]
        self.region = np.frombuffer(self.map, dtype=np.uint8, count=extra,
                                    offset=self.size(capacity) if extra else 0)

    @staticmethod
    def size(capacity: int, extra: int = 0) -> int:
        """Bytes of the mapping."""
        return _InFlight.BYTES + max(3 * capacity, 1) * 8 + extra


def _memory_fd() -> int:
    if hasattr(os, "memfd_create"):
        return os.memfd_create("smcilc-trial", 0)  # anonymous: nothing on disk, gone when both ends close
    fh = tempfile.TemporaryFile()  # unlinked at once
    fd = os.dup(fh.fileno())
    fh.close()
    return fd


# -- the master's side -------------------------------------------------------------------------------------
class _LogTail:
    """The last lines the worker printed (FMU log lines are copied to its stdout), drained by a thread."""

    def __init__(self, stream) -> None:
        self.lines: collections.deque[str] = collections.deque(maxlen=20)
        self._partial = b""
        self._thread = threading.Thread(target=self._drain, args=(stream,), daemon=True, name="smcilc-worker-log")
        self._thread.start()

    def _drain(self, stream) -> None:
        with contextlib.suppress(OSError, ValueError):
            while chunk := stream.read1(1 << 16):
                *done, self._partial = (self._partial + chunk).split(b"\n")
                self._partial = self._partial[-2000:]
                for line in done:
                    if line.strip():
                        self.lines.append(line.decode("utf-8", "replace").strip()[:300])

    def tail(self, n: int = 3) -> str:
        self._thread.join(timeout=0.5)  # after the worker ended: let the last lines arrive
        lines = list(self.lines)
        if self._partial.strip():
            lines.append(self._partial.decode("utf-8", "replace").strip()[:300])
        return " | ".join(lines[-n:]) or "(empty)"


def private_resident(process: psutil.Process) -> int | None:
    """Resident memory of a process that is its own, in bytes (None when it cannot be read: the process ended).

    The memory limit applies to this number.  Linux: the resident set less its shared pages (``rss - shared``
    of :meth:`psutil.Process.memory_info`: anonymous memory), so the trial arrays and a job's results, which
    live in shared memory the master owns, do not count; other platforms: the whole resident set (psutil
    does not tell shared pages apart there), a stricter limit.
    """
    try:
        info = process.memory_info()
    except psutil.Error:
        return None
    return info.rss - getattr(info, "shared", 0)


def _remove_stale_worker_dirs() -> None:
    """Delete temporary folders of workers whose master died without cleaning up (e.g. SIGKILL)."""
    for path in Path(tempfile.gettempdir()).glob(_WORKER_PREFIX + "*-*"):
        try:
            pid = int(path.name[len(_WORKER_PREFIX):].split("-")[0])
            if path.stat().st_uid != os.getuid() or pid == os.getpid():
                continue
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
        except (ValueError, OSError):
            continue


def _same_code_path() -> dict[str, str]:
    """``PYTHONPATH`` that makes the worker import the smcilc this process runs (empty: it already does).

    A package folder named ``smcilc`` (a wheel, or a tree put on ``PYTHONPATH``) is found through its parent;
    an editable install maps the name to its checkout by the finder in site-packages, which the worker
    (same interpreter, same environment, started in its own folder) uses as well.
    """
    package = Path(__file__).absolute().parents[2]
    if package.name != "smcilc":
        return {}
    return {"PYTHONPATH": os.pathsep.join([str(package.parent), *filter(None, [os.environ.get("PYTHONPATH")])])}


def _cleanup(proc: subprocess.Popen | None, tmp: str) -> None:
    if proc is not None and proc.poll() is None:
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=CLOSE_TIMEOUT_S)
    shutil.rmtree(tmp, ignore_errors=True)


class WorkerPlant:
    """A plant built by :func:`open_plant` in a worker process, behind the plant interface.

    Parameters
    ----------
    scenario : Scenario
        The worker opens its ``[plant]``; ``plant.trial_timeout`` and ``plant.memory_limit`` are enforced here.
    capacity : int
        Initial trial length of the shared arrays (they grow when a longer trial comes).

    Raises
    ------
    FmuInputError
        If the FMU cannot be opened for a reason of the input (archive, model description, variable).
    FmuError
        If opening it fails at run time, or the worker crashes, exits or exceeds a limit.
    """

    def __init__(self, scenario: Scenario, capacity: int = 1024) -> None:
        config = self.config = scenario.plant
        self.trial_timeout = float(config.trial_timeout)
        self.memory_limit = float(config.memory_limit)
        self._proc: subprocess.Popen | None = None
        self._dead: str | None = None
        # compile (or find) what is cached -- a bundled FMU, the native trial loop -- here, so that the
        # worker only opens the FMU within its trial timeout
        if config.bundled is not None:
            from smcilc.fmus.build import ensure_bundled_fmu

            ensure_bundled_fmu(config.bundled, config.fmi, kind="me" if config.kind == "me" else "cs")
        if trial_loop_choice() != "ctypes":
            native_library()
        from smcilc.fmus.build import default_fmu_dir

        _remove_stale_worker_dirs()
        self._tmp = tempfile.mkdtemp(prefix=f"{_WORKER_PREFIX}{os.getpid()}-")
        self._sock, child = socket.socketpair()
        self._memory = _memory_fd()
        try:
            os.ftruncate(self._memory, _Arrays.size(capacity))
            self._arrays = _Arrays(self._memory, capacity)
            # BLAS single-threaded: the bits of a dense-H campaign depend on BLAS's thread count, so the worker
            # fixes it -- the same bits on any machine, under Dask (which sets 1 in its processes), resumed or not
            env = {**os.environ, "TMPDIR": self._tmp, "SMCILC_FMU_DIR": str(default_fmu_dir().resolve()),
                   **dict.fromkeys(BLAS_THREAD_VARIABLES, "1"), **_same_code_path()}
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "smcilc.cosim.fmi.worker", str(child.fileno()), str(self._memory),
                 str(capacity)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                pass_fds=(child.fileno(), self._memory), env=env, cwd=self._tmp, start_new_session=True)
        except BaseException:
            self._sock.close()
            os.close(self._memory)
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise
        finally:
            child.close()
        self._finalizer = weakref.finalize(self, _cleanup, self._proc, self._tmp)
        self._process = psutil.Process(self._proc.pid)  # not reaped before _cleanup: the pid stays this worker's
        self._poller = select.poll()
        self._poller.register(self._sock, select.POLLIN | select.POLLHUP | select.POLLERR)
        self._reader = _Reader(self._sock, _FROM_WORKER)
        self._sock.settimeout(max(self.trial_timeout, 1.0))  # no write on the channel blocks for ever
        self._log = _LogTail(self._proc.stdout)
        try:
            self._expect(b"S", START_TIMEOUT_S, "starting the worker")
            _send(self._sock, b"O", pickle.dumps(scenario))
            ready = self._value(self.trial_timeout, "opening the FMU")
        except BaseException:
            self.close()
            raise
        self.start_time: float = ready["start_time"]
        self.step_size: float = ready["step_size"]
        self._progress: int = ready["progress"]
        self._inputs, self._outputs = ready["channels"]  # 0: a SISO plant's 1-d trial arrays
        self.pid: int = self._proc.pid

    # -- plant interface ---------------------------------------------------------------------------------
    def trial(self, u: np.ndarray, tau: np.ndarray | None = None, k: int | str = 0,
              sample: str = "end") -> np.ndarray:
        """Run one trial in the worker; see :meth:`smcilc.cosim.fmi.instance.FmuInstance.trial`."""
        if sample not in SAMPLES:
            raise ValueError(f"sample must be one of {', '.join(SAMPLES)}, got {sample!r}")
        u = np.asarray(u, dtype=float)
        n = u.shape[0] if u.ndim else 0
        m, p = max(self._inputs, 1), max(self._outputs, 1)
        if u.size != n * m:
            raise ValueError(f"u must have {m} column(s), one per input, got shape {u.shape}")
        if max(n * m, n * p, n * max(self._progress, 1)) > self._arrays.capacity:
            self._grow(max(n * m, n * p, n * max(self._progress, 1)))
        arrays = self._arrays
        arrays.u[:n * m] = u.ravel()
        if tau is not None:
            arrays.tau[:n] = tau
        arrays.y[:n * max(p, self._progress)] = np.nan
        self._check_alive()
        _send(self._sock, b"T", _TRIAL.pack(n, tau is not None, sample == "start") + _label(k))
        kind, payload = self._reply(self.trial_timeout, k, n)
        if kind != b"K":
            self._fail("protocol", f"the worker answered a trial with message {kind!r}", k, n)
        self._check_memory(_RSS.unpack(payload)[0], k, n)
        y = arrays.y[:n * p].copy()
        return y.reshape(n, p) if self._outputs else y

    def info(self):
        """The plant's :class:`~smcilc.cosim.fmi.plant.FmuInfo` (restart method and fallbacks as of now)."""
        return self._call("info")

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        self._check_alive()
        _send(self._sock, b"A", name.encode())
        value = self._value(self.trial_timeout, f"reading plant attribute {name!r}")
        if isinstance(value, tuple) and value == _CALLABLE:
            return lambda *args, **kwargs: self._call(name, *args, **kwargs)
        return value

    def close(self) -> None:
        """Close the plant in the worker, end the worker and delete its temporary folder."""
        proc = self._proc
        if proc is not None and proc.poll() is None and self._dead is None:
            with contextlib.suppress(Exception):
                _send(self._sock, b"Q")
                self._value(CLOSE_TIMEOUT_S, "closing the FMU")
        self._dead = self._dead or "closed"
        with contextlib.suppress(OSError):
            self._sock.close()
        if proc is not None and proc.stdin is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()
        self._finalizer()
        if proc is not None and proc.stdout is not None:
            with contextlib.suppress(OSError):
                proc.stdout.close()
        with contextlib.suppress(OSError):
            os.close(self._memory)

    def __enter__(self) -> WorkerPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- channel ------------------------------------------------------------------------------------------
    def _call(self, name: str, *args, **kwargs):
        self._check_alive()
        _send(self._sock, b"C", pickle.dumps((name, args, kwargs)))
        return self._value(self.trial_timeout, f"calling plant.{name}()")

    def _grow(self, n: int) -> None:
        capacity = max(n, 2 * self._arrays.capacity)
        os.ftruncate(self._memory, _Arrays.size(capacity))
        self._check_alive()
        _send(self._sock, b"R", struct.pack("<Q", capacity))
        self._progress = self._value(self.trial_timeout, "resizing the shared trial arrays")
        self._arrays = _Arrays(self._memory, capacity)

    def run_job(self, handler: Callable, job, *, samples: int, region_bytes: int, setup: Callable,
                on_update: Callable, poll: Callable | None = None, what: str = "running the job"):
        """Run ``handler(plant, job, region, progress, send)`` in the worker, next to the FMU (see the module
        docstring; :mod:`smcilc.cosim.isolation` runs a whole campaign so).

        ``samples`` is the longest trial the job runs (the shared trial arrays grow to its output rows).  The worker
        gets ``region_bytes`` of shared memory after the trial arrays; ``setup(region)`` prepares them here first
        (``region``: a uint8 array), ``on_update(obj)`` receives each update the job sends, and ``poll()``, if
        given, is called every :data:`POLL_S` while the job runs (a progress bar).  Each FMU trial of the job
        must finish within the trial timeout (its time between trials is not limited); ``what`` names the job
        in a failure between its trials.  Returns the job's value.

        Raises
        ------
        ValueError
            If ``handler`` is not a module-level function (the worker could not import it by its path).
        """
        path = handler_path(handler)
        samples *= max(self._progress, 1)  # the plant's output rows, as it writes them
        if samples > self._arrays.capacity:
            self._grow(samples)
        capacity = self._arrays.capacity
        os.ftruncate(self._memory, _Arrays.size(capacity, region_bytes))
        self._arrays = _Arrays(self._memory, capacity, region_bytes)
        setup(self._arrays.region)
        self._check_alive()
        _send(self._sock, b"M", pickle.dumps({"handler": path, "job": job, "region_bytes": region_bytes}))
        while True:
            kind, payload = self._reply(self.trial_timeout, what, None, job=True, poll=poll)
            if kind == b"V":
                return pickle.loads(payload)
            if kind != b"U":
                self._fail("protocol", f"the worker sent message {kind!r} during a job,", "running it", None)
            try:
                on_update(pickle.loads(payload))
            except BaseException:  # the job runs on and reads no message: end it with its worker
                self._kill("the master stopped during a job")
                raise

    def _check_alive(self) -> None:
        if self._dead is not None:
            raise FmuError(f"the worker process hosting the FMU is no longer running ({self._dead})",
                           cause="dead")

    def _expect(self, kind: bytes, timeout: float, what: str) -> bytes:
        got, payload = self._reply(timeout, what, None)
        if got != kind:
            self._fail("protocol", f"the worker sent message {got!r}, expected {kind!r},", what, None)
        return payload

    def _value(self, timeout: float, what: str):
        payload = self._expect(b"V", timeout, what)
        try:
            return pickle.loads(payload)
        except Exception:  # noqa: BLE001 - a garbled channel (something in the worker wrote to it)
            self._fail("protocol", "the worker sent an unreadable message", what, None)

    def _reply(self, timeout: float, k: int | str, n: int | None, job: bool = False,
               poll: Callable | None = None) -> tuple[bytes, bytes]:
        """Wait for the worker's next message, enforcing the time and memory limits; re-raise its errors.

        Every FMU trial the worker publishes (:class:`_InFlight`; the restart check's probes too) gets
        ``timeout`` of its own, and a failure names it.  Outside a trial the deadline runs from the request
        or the last trial's end, except in a ``job``, whose own work between trials is not limited.
        """
        deadline = time.monotonic() + timeout
        token = None
        try:
            while True:
                if poll is not None:
                    poll()
                now_token, label, length = self._arrays.flight.read()
                if now_token != token or (job and label is None):
                    token, deadline = now_token, time.monotonic() + timeout
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._fail("timeout", f"no answer within the trial timeout of {timeout:g} s", k, n)
                try:
                    found = self._reader.pop()
                    if found is None and self._poller.poll(1000 * min(remaining, POLL_S)):
                        self._reader.fill()
                        found = self._reader.pop()
                except _BadFrame as exc:
                    self._fail("protocol", f"the channel to the worker carried bytes {exc.args[0]!r}, not a message "
                                           "(did the FMU write to a file descriptor it does not own?)", k, n)
                except (EOFError, OSError):
                    self._died(k, n)
                if found is not None:
                    kind, payload = found
                    if kind == b"E":
                        self._reraise(payload)
                    return kind, payload
                if self._proc.poll() is not None:
                    self._died(k, n)
                self._check_memory(private_resident(self._process), k, n)
        except (KeyboardInterrupt, SystemExit):
            self._kill("interrupted")
            raise

    def _check_memory(self, rss: int | None, k: int | str, n: int | None) -> None:
        """Kill the worker if its memory (:func:`private_resident`, bytes; None or -1: unknown) is past the limit."""
        if rss is not None and rss / (1 << 20) > self.memory_limit:
            self._fail("memory", f"the worker's memory reached {rss / (1 << 20):.0f} MB, past the limit of "
                                 f"{self.memory_limit:g} MB,", k, n)

    def _where(self, k: int | str, n: int | None) -> tuple[str, int | None]:
        _, label, length = self._arrays.flight.read()  # the trial in flight now, as the worker last published it
        k, n = (label, abs(length)) if label is not None else (k, n)
        if n is None:  # not a trial: k names what the worker was doing
            return f"while {k}", None
        sample = None
        if self._progress and n and not (label is not None and length < 0):  # _progress values per sample
            pending = np.flatnonzero(np.isnan(self._arrays.y[:n * self._progress]))
            sample = int(pending[0]) // self._progress if pending.size else n - 1
        return f"during {trial_name(k)}, sample t={'?' if sample is None else sample} of {n}", sample

    def _kill(self, reason: str) -> None:
        self._dead = reason
        _cleanup(self._proc, self._tmp)

    def _fail(self, cause: str, what: str, k: int | str, n: int | None) -> None:
        where, sample = self._where(k, n)
        self._kill(cause)
        hint = {"timeout": "; raise it with --trial-timeout or [plant] trial_timeout",
                "memory": "; raise it with --memory-limit or [plant] memory_limit"}.get(cause, "")
        raise FmuError(f"{self._fmu_name()}: {what} {where}; the worker was killed{hint}; "
                       f"FMU log: {self._log.tail()}", trial=None if n is None else k, sample=sample, cause=cause)

    def _died(self, k: int | str, n: int | None) -> None:
        where, sample = self._where(k, n)
        try:
            code = self._proc.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = None
        self._kill("ended")
        if code is not None and code < 0:
            name = signal.Signals(-code).name if -code in signal.valid_signals() else f"signal {-code}"
            what, cause = f"the worker process hosting the FMU was killed by {name} "\
                          f"({signal.strsignal(-code) or 'unknown signal'})", "signal"
        else:
            what, cause = f"the FMU ended the worker process with exit status {code}", "exit"
        raise FmuError(f"{self._fmu_name()}: {what} {where}; FMU log: {self._log.tail()}",
                       trial=None if n is None else k, sample=sample, cause=cause)

    def _reraise(self, payload: bytes) -> None:
        try:
            family, message, trial, sample, cause, extra = pickle.loads(payload)
        except Exception:  # noqa: BLE001 - a garbled channel
            self._fail("protocol", "the worker sent an unreadable error message", "running the FMU", None)
        if family == "plant":
            error = FmuError(message, trial=trial, sample=sample, cause=cause)
            error.payload = extra
            raise error
        if family == "input":
            raise FmuInputError(message)
        if family == "interrupt":
            raise KeyboardInterrupt
        if family == "attribute":
            raise AttributeError(message)
        raise WorkerError(f"in the worker process: {message}")

    def _fmu_name(self) -> str:
        return str(self.config.fmu) if self.config.bundled is None else f"bundled plant {self.config.bundled!r}"


_CALLABLE = ("smcilc.cosim.fmi.worker", "callable")
"""What the worker answers when the attribute asked for is a method (call it through ``C`` messages): a plain
value, since the worker runs as ``__main__`` and a class of its own would not unpickle in the master."""


# -- the worker's side -------------------------------------------------------------------------------------
class _TeeLog(list):
    """The plant's log list, also copied line by line to stdout, which the master keeps reading."""

    def append(self, line) -> None:
        super().append(line)
        with contextlib.suppress(OSError):
            os.write(1, (str(line).replace("\n", " ") + "\n").encode("utf-8", "replace"))


def _error_payload(exc: BaseException) -> bytes:
    if isinstance(exc, PlantError):
        family = "plant"
    elif isinstance(exc, InputError):
        family = "input"
    elif isinstance(exc, KeyboardInterrupt):
        family = "interrupt"
    elif isinstance(exc, AttributeError):
        family = "attribute"
    else:
        family = "internal"
    message = f"{type(exc).__name__}: {exc}" if family == "internal" else str(exc)
    return pickle.dumps((family, message, getattr(exc, "trial", None), getattr(exc, "sample", None),
                         getattr(exc, "cause", None), getattr(exc, "payload", None)))


def _watch_master() -> None:
    """End this worker when the master is gone (stdin, held open only by the master, reaches EOF)."""
    with contextlib.suppress(OSError):
        while os.read(0, 4096):
            pass
    os._exit(70)


def serve(sock_fd: int, memory_fd: int, capacity: int) -> None:
    """The worker's loop: open the plant, then answer trial, attribute, call, resize and quit messages."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_master, daemon=True, name="smcilc-master-watch").start()
    sock = socket.socket(fileno=sock_fd)
    arrays = _Arrays(memory_fd, capacity)
    me = psutil.Process()
    # import (and load) everything opening a plant needs before saying "started": the trial timeout that
    # covers opening is then the FMU's alone
    import smcilc.cosim.fmi.me  # noqa: F401
    import smcilc.cosim.scenario  # noqa: F401

    if trial_loop_choice() != "ctypes":
        native_library()
    _send(sock, b"S")
    reader = _Reader(sock)
    kind, payload = reader.message()
    try:
        if kind != b"O":
            raise WorkerError(f"expected the open message, got {kind!r}")
        plant = open_plant(pickle.loads(payload))
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the master
        _send(sock, b"E", _error_payload(exc))
        return
    if isinstance(getattr(plant, "log", None), list):
        for line in plant.log:
            os.write(1, (str(line) + "\n").encode("utf-8", "replace"))
        plant.log = _TeeLog(plant.log)
    progress = plant.write_outputs_to(arrays.y) if hasattr(plant, "write_outputs_to") else 0
    mimo = getattr(plant, "mimo", False)
    channels = (len(plant.input_ports), len(plant.output_ports)) if mimo else (0, 0)

    def publish(arrays: _Arrays) -> None:  # every FMU trial of the plant goes into the shared header
        arrays.flight.progress = arrays.y if progress else None
        arrays.flight.width = max(progress, 1)
        if hasattr(plant, "on_trial"):
            plant.on_trial = arrays.flight

    publish(arrays)
    _send(sock, b"V", pickle.dumps({"start_time": plant.start_time, "step_size": plant.step_size,
                                    "progress": progress, "channels": channels}))
    while True:
        try:
            kind, payload = reader.message(SPIN_S)
        except EOFError:
            break
        try:
            if kind == b"T":
                n, has_tau, at_start = _TRIAL.unpack_from(payload)
                u = arrays.u[:n * channels[0]].reshape(n, channels[0]) if mimo else arrays.u[:n]
                y = plant.trial(u, arrays.tau[:n] if has_tau else None, _unlabel(payload[_TRIAL.size:]),
                                sample="start" if at_start else "end")
                arrays.y[:y.size] = y.ravel()
                rss = private_resident(me)
                _send(sock, b"K", _RSS.pack(-1 if rss is None else rss))
            elif kind == b"R":
                capacity = struct.unpack("<Q", payload)[0]
                arrays = _Arrays(memory_fd, capacity)
                if progress:
                    progress = plant.write_outputs_to(arrays.y)
                publish(arrays)
                _send(sock, b"V", pickle.dumps(progress))
            elif kind == b"A":
                value = getattr(plant, payload.decode())
                _send(sock, b"V", pickle.dumps(_CALLABLE if callable(value) else value))
            elif kind == b"C":
                name, args, kwargs = pickle.loads(payload)
                _send(sock, b"V", pickle.dumps(getattr(plant, name)(*args, **kwargs)))
            elif kind == b"M":
                request = pickle.loads(payload)
                handler = resolve_handler(request["handler"])
                arrays = _Arrays(memory_fd, capacity, request["region_bytes"])
                if progress:
                    progress = plant.write_outputs_to(arrays.y)
                publish(arrays)
                value = handler(plant, request["job"], arrays.region, arrays.y if progress else None,
                                lambda update: _send(sock, b"U", pickle.dumps(update)))
                _send(sock, b"V", pickle.dumps(value))
            elif kind == b"Q":
                plant.close()
                _send(sock, b"V", pickle.dumps(None))
                break
            else:
                raise WorkerError(f"unknown message {kind!r}")
        except Exception as exc:  # noqa: BLE001 - every failure goes back to the master
            _send(sock, b"E", _error_payload(exc))


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
