"""Interchangeable executors for a campaign's FE runs: in-process, a local process pool, or Dask.

Each takes a picklable function and its tasks and yields ``(task, result)`` pairs as the runs finish, in
any order. The campaign's driver consumes them and is the only writer of the result store, so the
executor never touches files. Worker processes run the linear algebra single-threaded (one FE run per
core), set before MKL loads.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

logger = logging.getLogger(__name__)

SINGLE_THREADED = {"MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}

QUIET_WORKERS = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "5s",
}
"""Dask defaults that cost CPU on a worker busy with one long FE run: the statistical profiler samples every
thread's stack every 10 ms, the GIL monitor polls every 1 ms and the system and memory monitors poll every
0.1-0.5 s. With one run per core they slowed each run by 1.26x against 1.10x in a plain process pool
(scripts/bench_campaign.py); a FE run needs none of them. Applied to the LocalCluster we start (an existing
cluster keeps its own configuration)."""


class Executor(Protocol):
    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """Yield ``(task, fn(task))`` as each finishes."""

    def close(self) -> None:
        """Release workers."""


class InProcessExecutor:
    """Run every task in this process, one after the other."""

    workers = 1

    def map_unordered(self, fn, tasks):  # noqa: ANN001, ANN201
        for task in tasks:
            yield task, fn(task)

    def close(self) -> None:
        pass

    def __repr__(self) -> str:
        return "in-process"


def _single_threaded() -> None:
    os.environ.update(SINGLE_THREADED)


class ProcessPoolExecutor:
    """A local pool of ``workers`` processes (spawned, so MKL starts single-threaded in each)."""

    def __init__(self, workers: int = 2) -> None:
        if workers < 1:
            raise ValueError(f"workers: got {workers!r}; allowed: an integer >= 1")
        self.workers = workers
        self._pool = cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_single_threaded)

    def map_unordered(self, fn, tasks):  # noqa: ANN001, ANN201
        futures = {self._pool.submit(fn, t): t for t in tasks}
        for fut in cf.as_completed(futures):
            yield futures[fut], fut.result()

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)

    def __repr__(self) -> str:
        return f"process pool ({self.workers} workers)"


class DaskExecutor:
    """Dask distributed: a new ``LocalCluster`` of ``workers`` single-threaded processes, or the existing
    cluster at ``scheduler`` (``tcp://HOST:PORT``). The same code path serves both."""

    def __init__(self, scheduler: str | None = None, workers: int = 2, timeout_s: float = 10.0) -> None:
        import dask
        from distributed import Client, LocalCluster

        self._cluster = None
        if scheduler is None:
            environ = {f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in SINGLE_THREADED.items()}
            with dask.config.set({**environ, **QUIET_WORKERS}):
                self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(scheduler, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ConnectionError(f"scheduler {scheduler!r}: unreachable within {timeout_s:g} s ({exc})") from exc
        self.scheduler = scheduler or self._cluster.scheduler_address
        self.workers = len(self._client.scheduler_info().get("workers", {})) or workers

    def map_unordered(self, fn, tasks):  # noqa: ANN001, ANN201
        from distributed import as_completed

        tasks = list(tasks)
        futures = self._client.map(fn, tasks, pure=False)
        index = {f.key: t for f, t in zip(futures, tasks)}
        for fut in as_completed(futures):
            yield index[fut.key], fut.result()

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __repr__(self) -> str:
        return f"dask ({self.scheduler}, {self.workers} workers)"


EXECUTORS = ("inprocess", "process", "dask")


def make_executor(kind: str = "inprocess", workers: int = 2, scheduler: str | None = None) -> Executor:
    """The named executor; ``scheduler`` implies Dask."""
    if scheduler is not None:
        kind = "dask"
    if kind == "inprocess":
        return InProcessExecutor()
    if kind == "process":
        return ProcessPoolExecutor(workers)
    if kind == "dask":
        return DaskExecutor(scheduler, workers)
    raise ValueError(f"executor: got {kind!r}; allowed: {', '.join(EXECUTORS)}")
