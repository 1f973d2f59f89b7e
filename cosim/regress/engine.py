"""Run many independent tasks (suite cases, sweep points) serially or on a Dask cluster.

- ``workers = 0``: serially in this process.
- ``workers = N``: a :class:`distributed.LocalCluster` of N worker processes with one thread each.
- ``scheduler = "tcp://HOST:PORT"``: an existing cluster (``dask scheduler`` / ``dask worker``).

Each task is one Dask task; FMUs are opened only inside the workers.  The engine keeps at most one task
per worker thread in flight and submits the most expensive first (cost estimates from the caller), so a
worker that dies takes only its own task with it.  The scheduler retries a task whose worker died up to
``retries`` more times (``distributed.scheduler.allowed-failures``, set on the local cluster; an external
scheduler uses its own setting), then the task is reported as lost and the others go on.  A worker is
restarted (recycled) after ``recycle_after`` tasks, because many FMUs leak memory per instance.
Worker processes are not daemonic, so a task may start child processes (FMU isolation).

Results come back in the order of the inputs, whatever order they finish in; tasks must be
deterministic from their inputs (seeds per case), so serial and distributed runs give identical values.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smcilc.cosim.errors import ClusterError, InputError

RECYCLE_AFTER = 100
RETRIES = 1
LOST = "worker lost"
CLUSTER_WAIT = 60.0  # seconds: for a worker when none is left, and for a lost scheduler to come back
RECONNECT_ATTEMPTS = 3
TICK = 1.0  # seconds between checks of the cluster while tasks run


@dataclass(frozen=True)
class EngineConfig:
    """Where and how tasks run.

    Attributes
    ----------
    workers : int
        0 runs serially in this process; N >= 1 starts a local cluster of N worker processes.
    scheduler : str or None
        Address of an existing Dask scheduler (excludes ``workers``).
    retries : int
        Extra attempts of a task whose worker died (local cluster).
    recycle_after : int
        Tasks a worker runs before it is restarted; 0 never restarts.
    progress : bool
        Show a progress bar on stderr.
    cluster_wait : float
        Seconds to wait for a worker when none is left, and over which :data:`RECONNECT_ATTEMPTS` attempts
        to reach a lost scheduler are spread; then the tasks not finished are lost (``kind`` cluster).
    """

    workers: int = 0
    scheduler: str | None = None
    retries: int = RETRIES
    recycle_after: int = RECYCLE_AFTER
    progress: bool = False
    cluster_wait: float = CLUSTER_WAIT

    def describe(self) -> str:
        if self.scheduler:
            return f"Dask cluster at {self.scheduler}"
        if self.workers:
            return f"Dask LocalCluster, {self.workers} worker process{'es' if self.workers > 1 else ''}"
        return "serial (this process)"


@dataclass(frozen=True)
class TaskResult:
    """One task's value, or why there is none.

    Attributes
    ----------
    value : Any
        What the task returned (None when lost).
    lost : str or None
        Why the task has no value: its worker died on every attempt, or the cluster was lost before it ran.
    wall_time_s : float
        Time inside the task (nan when lost).
    worker : str
        ``serial`` or the worker's address.
    kind : str or None
        ``worker_lost`` (the worker running it died on every attempt) or ``cluster`` (scheduler lost, no
        worker left) when lost.
    """

    value: Any
    lost: str | None
    wall_time_s: float
    worker: str
    kind: str | None = None


@dataclass(frozen=True)
class _Missing:
    """What a task returns instead of running when its worker's cache lacks files sent without content."""

    digests: tuple[str, ...]


def _timed(func: Callable, item: Any, shipped: Any = None) -> tuple[Any, float, str]:
    """The task as it runs on a worker: the value, its wall time and the worker's address.

    ``shipped`` (``[(Bundle, {name: bytes} or None), ...]``, :mod:`smcilc.cosim.regress.shipping`) is passed on
    to ``func``; a bundle sent without content that this worker's cache does not hold makes the task return
    :class:`_Missing` at once (the engine sends it again with the content).
    """
    from distributed import get_worker

    start = time.perf_counter()
    if shipped is not None:
        from smcilc.cosim.regress.shipping import is_cached

        missing = tuple(bundle.digest for bundle, contents in shipped if contents is None and not is_cached(bundle))
        if missing:
            return _Missing(missing), 0.0, get_worker().address
    value = func(item) if shipped is None else func(item, shipped)
    return value, time.perf_counter() - start, get_worker().address


class _ClusterLost(Exception):
    """The scheduler is gone for good, or no worker is left: the tasks not finished cannot run."""


class _SchedulerGone(Exception):
    """The client lost the scheduler (a call failed, or its futures were cancelled)."""


def _utc_now() -> str:
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


class Engine:
    """A context manager that owns the cluster connection (if any) for one or more :meth:`map` calls.

    While it is open, the ``distributed`` loggers are silenced (a lost scheduler is reported once, in
    :attr:`events`, not as pages of tracebacks).

    Parameters
    ----------
    config : EngineConfig

    Attributes
    ----------
    recycled : int
        Workers restarted after ``recycle_after`` tasks.
    events : list of str
        What happened to the cluster: scheduler lost, reconnect attempts, no worker left.
    """

    def __init__(self, config: EngineConfig) -> None:
        if config.workers and config.scheduler:
            raise InputError("give either --workers N or --scheduler ADDRESS, not both")
        if config.workers < 0 or config.retries < 0 or config.recycle_after < 0:
            raise InputError(f"workers, retries and recycle-after must be >= 0, found {config.workers}, "
                             f"{config.retries}, {config.recycle_after}")
        if not config.cluster_wait > 0:
            raise InputError(f"--cluster-wait: expected seconds > 0, found {config.cluster_wait}")
        self.config = config
        self.client = None
        self.cluster = None
        self.recycled = 0
        self.events: list[str] = []
        self._can_recycle = True
        self._log_levels: dict[str, int] = {}

    def __enter__(self) -> Engine:
        cfg = self.config
        if not (cfg.workers or cfg.scheduler):
            return self
        import dask
        from distributed import Client, LocalCluster

        self._silence()
        if cfg.scheduler:
            try:
                self.client = Client(cfg.scheduler, timeout=f"{min(cfg.cluster_wait, 20.0):g}s")
            except (OSError, TimeoutError) as exc:
                self.close()
                raise ClusterError(f"--scheduler {cfg.scheduler}: cannot reach the scheduler ({exc})") from None
            try:
                self.client.wait_for_workers(1, timeout=cfg.cluster_wait)
            except (OSError, TimeoutError):
                self.close()
                raise ClusterError(f"--scheduler {cfg.scheduler}: no worker joined the cluster within "
                                   f"{cfg.cluster_wait:g} s (--cluster-wait)") from None
            self._silence()  # loggers of the modules the client imported
            return self
        settings = {"distributed.scheduler.allowed-failures": cfg.retries, "distributed.worker.daemon": False}
        with dask.config.set(settings):
            self.cluster = LocalCluster(n_workers=cfg.workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.CRITICAL,
                                        scheduler_kwargs={"dashboard_address": ":0"})  # no fixed port 8787
            self.client = Client(self.cluster)
        self._silence()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and the local cluster (idempotent)."""
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close(timeout=5)
                except (OSError, TimeoutError, RuntimeError):  # a lost scheduler: nothing left to close
                    pass
        self.client = self.cluster = None
        for name, level in self._log_levels.items():
            logging.getLogger(name).setLevel(level)
        self._log_levels = {}

    def _silence(self) -> None:
        """Silence every ``distributed`` logger (dask's logging config gives some their own level)."""
        names = ["distributed", *(n for n in logging.root.manager.loggerDict if n.startswith("distributed."))]
        for name in names:
            logger = logging.getLogger(name)
            self._log_levels.setdefault(name, logger.level)
            logger.setLevel(logging.CRITICAL + 1)

    def map(self, func: Callable, items: Sequence, names: Sequence[str], costs: Sequence[float] | None = None,
            label: str = "cases", postfix: Callable[[TaskResult], str] | None = None,
            shipped: Sequence[list] | None = None) -> list[TaskResult]:
        """Run ``func(item)`` for every item; results in the order of ``items``.

        Parameters
        ----------
        func : callable
            A module-level function (workers import it by name).
        items : sequence
            Picklable task inputs.
        names : sequence of str
            One name per item (Dask keys, progress).
        costs : sequence of float, optional
            Estimated cost per item; the most expensive are submitted first.
        label : str
            Progress-bar label.
        postfix : callable, optional
            Text for the progress bar after each finished task (e.g. verdict counts).
        shipped : sequence of list of Bundle, optional
            Per item, the files its task needs (:func:`smcilc.cosim.regress.shipping.case_bundles`).  On a
            cluster a task is first sent without their content; a worker whose cache lacks a bundle answers at
            once, and the task is sent again carrying the content of the bundles it lacked (every task is
            self-contained: a worker restart loses nothing another task needs).  The task runs as
            ``func(item, [(bundle, {name: bytes} or None), ...])``; serially the files are not needed
            (``func(item)``).
        """
        order = sorted(range(len(items)), key=lambda i: -costs[i]) if costs is not None else list(range(len(items)))
        bar = None
        if self.config.progress:
            from tqdm import tqdm

            bar = tqdm(total=len(items), desc=label, unit="case", file=sys.stderr, leave=False)
        results: list[TaskResult | None] = [None] * len(items)

        def done(i: int, result: TaskResult) -> None:
            results[i] = result
            if bar is not None:
                bar.update()
                if postfix is not None:
                    bar.set_postfix_str(postfix(result), refresh=False)

        try:
            if self.client is None:
                for i in order:
                    start = time.perf_counter()
                    value = func(items[i])
                    done(i, TaskResult(value, None, time.perf_counter() - start, "serial"))
            else:
                self._map_dask(func, items, names, order, done, shipped)
        finally:
            if bar is not None:
                bar.close()
        return results  # type: ignore[return-value]

    def _workers_present(self) -> int:
        """Worker threads the scheduler knows (raises :class:`_SchedulerGone` when the scheduler is gone)."""
        try:
            return sum(self.client.nthreads().values())
        except (OSError, TimeoutError, RuntimeError) as exc:
            raise _SchedulerGone(type(exc).__name__) from None

    def _capacity(self) -> int:
        threads = self._workers_present()
        if threads == 0:
            since = _utc_now()
            try:
                self.client.wait_for_workers(1, timeout=self.config.cluster_wait)
            except TimeoutError:  # (an OSError: caught first)
                message = f"no Dask worker left at {since} (waited {self.config.cluster_wait:g} s for one)"
                self.events.append(message)
                raise _ClusterLost(message) from None
            except (OSError, RuntimeError) as exc:
                raise _SchedulerGone(type(exc).__name__) from None
            threads = self._workers_present()
        return max(threads, 1)

    def _scheduler_lost(self, why: str) -> str:
        """Bounded attempts to reach the scheduler again; the message for the tasks lost, or '' if reconnected."""
        from distributed import Client

        self._silence()
        when = _utc_now()
        address = self.config.scheduler or (self.cluster.scheduler_address if self.cluster is not None else None)
        self.events.append(f"scheduler {address} lost at {when} ({why})")
        try:
            self.client.close(timeout=1)
        except (OSError, TimeoutError, RuntimeError):
            pass
        wait = self.config.cluster_wait / RECONNECT_ATTEMPTS
        for attempt in range(1, RECONNECT_ATTEMPTS + 1):
            try:
                self.client = Client(address, timeout=f"{wait:g}s")
                self.client.wait_for_workers(1, timeout=wait)
            except (OSError, TimeoutError):
                continue
            self.events.append(f"reconnected to {address} on attempt {attempt} of {RECONNECT_ATTEMPTS}")
            return ""
        self.client = None
        self.events.append(f"{RECONNECT_ATTEMPTS} reconnect attempts over {self.config.cluster_wait:g} s failed")
        return (f"scheduler lost at {when}; {RECONNECT_ATTEMPTS} reconnect attempts over "
                f"{self.config.cluster_wait:g} s failed: not run")

    def _map_dask(self, func, items, names, order, done, shipped) -> None:
        from distributed import wait
        from distributed.client import FutureCancelledError, FuturesCancelledError
        from distributed.scheduler import KilledWorker

        token = uuid.uuid4().hex[:8]
        pending = deque(order)
        inflight: dict[str, tuple[int, Any]] = {}
        per_worker: Counter[str] = Counter()
        lacking: dict[int, set[str]] = {}  # item -> digests of the bundles to send with content
        finished = 0

        def payload(i: int):
            if shipped is None:
                return None
            out = []
            for bundle in shipped[i]:
                contents = None
                if bundle.digest in lacking.get(i, ()):
                    contents = {}
                    for name, _, source in bundle.files:
                        with open(source, "rb") as fh:
                            contents[name] = fh.read()
                out.append((bundle, contents))
            return out

        def step() -> None:
            """Submit up to the capacity, then handle the tasks that finish within a tick."""
            nonlocal finished
            capacity = self._capacity() if pending else 0
            while pending and len(inflight) < capacity:
                i = pending.popleft()
                try:
                    future = self.client.submit(_timed, func, items[i], payload(i), key=f"{names[i]}-{token}-{i}",
                                                pure=False)
                except (OSError, TimeoutError, RuntimeError) as exc:
                    pending.appendleft(i)
                    raise _SchedulerGone(type(exc).__name__) from None
                inflight[future.key] = (i, future)
            try:
                ready = wait([f for _, f in inflight.values()], timeout=TICK, return_when="FIRST_COMPLETED").done
            except TimeoutError:  # (an OSError: caught first)
                if not self._workers_present():
                    self._capacity()  # tasks in flight but no worker: wait for one, bounded
                return
            except FuturesCancelledError:
                ready = [f for _, f in inflight.values() if f.done()]
            except (OSError, RuntimeError) as exc:
                raise _SchedulerGone(type(exc).__name__) from None
            gone = False
            for future in ready:
                i, _ = inflight.pop(future.key)
                if future.status == "cancelled":
                    pending.appendleft(i)
                    if self.client.status != "running":  # the client lost the scheduler: its futures are cancelled
                        gone = True
                    continue
                if future.status == "error":
                    try:
                        exc = future.exception()
                    except (OSError, FutureCancelledError):  # lost on the way: the scheduler is gone
                        pending.appendleft(i)
                        gone = True
                        continue
                    future.release()
                    if not isinstance(exc, KilledWorker):
                        raise exc
                    attempts = (f"{self.config.retries + 1} attempt(s)" if self.cluster is not None else
                                "every attempt the scheduler allows (distributed.scheduler.allowed-failures)")
                    done(i, TaskResult(None, f"{LOST}: the Dask worker process running it died on {attempts} "
                                             "(a crash inside an FMU run with --in-process, or the worker's "
                                             "memory limit)", math.nan, "?", "worker_lost"))
                    finished += 1
                    continue
                try:
                    value, wall, worker = future.result()
                except (OSError, FutureCancelledError):  # the result was lost with the scheduler
                    pending.appendleft(i)
                    gone = True
                    continue
                future.release()
                if isinstance(value, _Missing):  # that worker's cache lacks files: send them this time
                    lacking.setdefault(i, set()).update(value.digests)
                    pending.appendleft(i)
                    continue
                done(i, TaskResult(value, None, wall, worker))
                finished += 1
                per_worker[worker] += 1
                if (self.config.recycle_after and per_worker[worker] >= self.config.recycle_after
                        and self._can_recycle):
                    self._recycle(worker)
                    del per_worker[worker]
            if gone:
                raise _SchedulerGone("the client's futures were cancelled")

        try:
            while pending or inflight:
                try:
                    step()
                except _SchedulerGone as exc:
                    pending.extendleft(i for i, _ in reversed(list(inflight.values())))
                    inflight.clear()
                    message = self._scheduler_lost(f"{exc}; {finished} of {len(items)} tasks finished")
                    if message:
                        raise _ClusterLost(message) from None
        except _ClusterLost as lost:
            for i in [*(i for i, _ in inflight.values()), *pending]:
                done(i, TaskResult(None, str(lost), math.nan, "?", "cluster"))

    def _recycle(self, worker: str) -> None:
        try:
            self.client.restart_workers([worker], timeout=120)
            self.recycled += 1
        except Exception as exc:  # noqa: BLE001 - e.g. workers started without a nanny cannot be restarted
            self._can_recycle = False
            print(f"smcilc: warning: cannot recycle worker {worker} ({exc}); workers are no longer recycled",
                  file=sys.stderr)


class ExternalCluster:
    """A real ``dask scheduler`` and ``n`` single-threaded ``dask worker`` processes, as on separate machines.

    Everything listens on 127.0.0.1 only.  Each worker runs in its own folder under ``root`` (working
    directory, Dask local directory) with its own FMU cache (``SMCILC_FMU_DIR``); ``env`` adds variables for
    every process (e.g. ``PYTHONPATH`` of another installation).  Starting is bounded by ``timeout``;
    :meth:`stop` ends every process started (SIGTERM, then SIGKILL).
    """

    def __init__(self, root: Path, n: int = 2, timeout: float = 90.0, env: dict | None = None) -> None:
        self.processes: list[subprocess.Popen] = []
        try:
            self._start(Path(root), n, timeout, env)
        except BaseException:  # a failed or interrupted start leaves no process behind
            self.stop()
            raise

    def _start(self, root: Path, n: int, timeout: float, env: dict | None) -> None:
        dask_cli = str(Path(sys.executable).parent / "dask")
        self.root = root
        self.root.mkdir(parents=True, exist_ok=True)
        self.worker_dirs = [self.root / f"worker{k}" for k in range(n)]
        scheduler_file = self.root / "scheduler.json"
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False", **(env or {})}
        start = time.perf_counter()
        with (self.root / "scheduler.log").open("w") as log:
            self.scheduler = subprocess.Popen([dask_cli, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                               "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                                              cwd=self.root, env=env, stdout=log, stderr=subprocess.STDOUT)
        self.processes.append(self.scheduler)
        deadline = time.monotonic() + timeout
        self.address = None
        while self.address is None:  # the scheduler writes its file in place: read until it is whole
            if time.monotonic() > deadline or self.scheduler.poll() is not None:
                raise RuntimeError(f"dask scheduler did not start: {(self.root / 'scheduler.log').read_text()[-500:]}")
            try:
                self.address = json.loads(scheduler_file.read_text(encoding="utf-8"))["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.05)
        for folder in self.worker_dirs:
            folder.mkdir(exist_ok=True)
            with (folder / "worker.log").open("w") as log:
                self.processes.append(subprocess.Popen(
                    [dask_cli, "worker", self.address, "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1",
                     "--no-dashboard", "--local-directory", str(folder / "dask")],
                    cwd=folder, env={**env, "SMCILC_FMU_DIR": str(folder / "fmus")}, stdout=log,
                    stderr=subprocess.STDOUT))
        from distributed import Client

        with Client(self.address, timeout="30s") as client:
            client.wait_for_workers(n, timeout=max(deadline - time.monotonic(), 1.0))
        self.start_s = time.perf_counter() - start

    def kill_scheduler(self) -> None:
        """SIGKILL the scheduler (a machine gone, not a clean shutdown)."""
        self.scheduler.send_signal(signal.SIGKILL)
        self.scheduler.wait(timeout=10)

    def stop(self) -> None:
        """End every process this cluster started."""
        for proc in self.processes:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.processes:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)

    def __enter__(self) -> ExternalCluster:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
