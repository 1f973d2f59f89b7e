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

import logging
import math
import sys
import time
import uuid
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from smcilc.cosim.errors import InputError

RECYCLE_AFTER = 100
RETRIES = 1
LOST = "worker lost"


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
    """

    workers: int = 0
    scheduler: str | None = None
    retries: int = RETRIES
    recycle_after: int = RECYCLE_AFTER
    progress: bool = False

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
        Why the task has no value: its worker died on every attempt.
    wall_time_s : float
        Time inside the task (nan when lost).
    worker : str
        ``serial`` or the worker's address.
    """

    value: Any
    lost: str | None
    wall_time_s: float
    worker: str


def _timed(func: Callable, item: Any) -> tuple[Any, float, str]:
    """The task as it runs on a worker: the value, its wall time and the worker's address."""
    from distributed import get_worker

    start = time.perf_counter()
    value = func(item)
    return value, time.perf_counter() - start, get_worker().address


class Engine:
    """A context manager that owns the cluster connection (if any) for one or more :meth:`map` calls.

    Parameters
    ----------
    config : EngineConfig
    """

    def __init__(self, config: EngineConfig) -> None:
        if config.workers and config.scheduler:
            raise InputError("give either --workers N or --scheduler ADDRESS, not both")
        if config.workers < 0 or config.retries < 0 or config.recycle_after < 0:
            raise InputError(f"workers, retries and recycle-after must be >= 0, found {config.workers}, "
                             f"{config.retries}, {config.recycle_after}")
        self.config = config
        self.client = None
        self.cluster = None
        self.recycled = 0
        self._can_recycle = True

    def __enter__(self) -> Engine:
        cfg = self.config
        if not (cfg.workers or cfg.scheduler):
            return self
        import dask
        from distributed import Client, LocalCluster

        if cfg.scheduler:
            try:
                self.client = Client(cfg.scheduler, timeout="20s")
                self.client.wait_for_workers(1, timeout=60)
            except (OSError, TimeoutError) as exc:
                self.close()
                raise InputError(f"--scheduler {cfg.scheduler}: cannot use the cluster ({exc})") from None
            return self
        settings = {"distributed.scheduler.allowed-failures": cfg.retries, "distributed.worker.daemon": False}
        with dask.config.set(settings):
            self.cluster = LocalCluster(n_workers=cfg.workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.CRITICAL,
                                        scheduler_kwargs={"dashboard_address": ":0"})  # no fixed port 8787
            self.client = Client(self.cluster)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and the local cluster (idempotent)."""
        for thing in (self.client, self.cluster):
            if thing is not None:
                thing.close()
        self.client = self.cluster = None

    def map(self, func: Callable, items: Sequence, names: Sequence[str], costs: Sequence[float] | None = None,
            label: str = "cases", postfix: Callable[[TaskResult], str] | None = None) -> list[TaskResult]:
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
                self._map_dask(func, items, names, order, done)
        finally:
            if bar is not None:
                bar.close()
        return results  # type: ignore[return-value]

    def _capacity(self) -> int:
        threads = sum(self.client.nthreads().values())
        if threads == 0:
            self.client.wait_for_workers(1, timeout=120)
            threads = sum(self.client.nthreads().values())
        return max(threads, 1)

    def _map_dask(self, func, items, names, order, done) -> None:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        token = uuid.uuid4().hex[:8]
        pending = deque(order)
        inflight: dict[str, int] = {}
        finished = as_completed()
        per_worker: Counter[str] = Counter()
        while pending or inflight:
            capacity = self._capacity() if pending else 0
            while pending and len(inflight) < capacity:
                i = pending.popleft()
                future = self.client.submit(_timed, func, items[i], key=f"{names[i]}-{token}-{i}", pure=False)
                inflight[future.key] = i
                finished.add(future)
            future = next(finished)
            i = inflight.pop(future.key)
            if future.status == "error":
                exc = future.exception()
                future.release()
                if not isinstance(exc, KilledWorker):
                    raise exc
                attempts = (f"{self.config.retries + 1} attempt(s)" if self.cluster is not None else
                            "every attempt the scheduler allows (distributed.scheduler.allowed-failures)")
                done(i, TaskResult(None, f"{LOST}: the Dask worker process running it died on {attempts} "
                                         "(a crash inside an FMU run with --in-process, or the worker's memory "
                                         "limit)", math.nan, "?"))
                continue
            value, wall, worker = future.result()
            future.release()
            done(i, TaskResult(value, None, wall, worker))
            per_worker[worker] += 1
            if self.config.recycle_after and per_worker[worker] >= self.config.recycle_after and self._can_recycle:
                self._recycle(worker)
                del per_worker[worker]

    def _recycle(self, worker: str) -> None:
        try:
            self.client.restart_workers([worker], timeout=120)
            self.recycled += 1
        except Exception as exc:  # noqa: BLE001 - e.g. workers started without a nanny cannot be restarted
            self._can_recycle = False
            print(f"smcilc: warning: cannot recycle worker {worker} ({exc}); workers are no longer recycled",
                  file=sys.stderr)
