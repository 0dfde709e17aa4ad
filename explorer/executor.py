"""One executor interface for independent per-cell work (rendering, perception, radii, CBMC).

    >>> from explorer.executor import get_executor
    >>> with get_executor(jobs=2) as ex:
    ...     results = list(ex.map(work, cells))          # in input order
    ...     for index, result in ex.as_completed(work, cells):  # as they finish
    ...         ...

``get_executor(jobs, scheduler)`` chooses:

* ``scheduler`` given (``"tcp://HOST:PORT"``, or a ``distributed.Client``): ``DaskExecutor``
  on that Dask ``distributed`` cluster;
* otherwise ``LocalExecutor``: ``jobs=1`` runs in this process (no pool, easy to debug);
  ``jobs>1`` a ``concurrent.futures.ProcessPoolExecutor`` with the ``spawn`` start method
  (no state inherited from the parent, so results never depend on what the parent did).

Work functions must be importable module-level functions and items picklable. Each worker
process keeps its module-level caches (e.g. a built pybullet world) across items.

Inside ``with reused_pools():`` every ``LocalExecutor`` with ``jobs>1`` borrows one pool of
that size, started once and shut down when the block ends, instead of starting and stopping
its own: ``explorer run``'s steps (data, perception, radii, CBMC, closed loop) start their
worker processes once per run, and each worker keeps its imports, worlds and loaded models
from one step to the next, as the workers of a Dask cluster do. A work function's result
depends only on its item, so which worker (fresh or not) computes it changes no result
(tests/test_pipeline_run.py: the Dask workers', reused across steps, equal a fresh pool's).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as futures_as_completed
from contextlib import contextmanager
from typing import Any, Protocol, Self, TypeVar

from explorer.errors import ExplorerError

T = TypeVar("T")
R = TypeVar("R")

DASK_CONNECT_TIMEOUT_S = 5.0

_shared_pools: dict[int, ProcessPoolExecutor] | None = None  # while shared: size -> pool
_shared_lock = threading.Lock()
_kept = False  # keep_pools() was called: the pools live until the process exits


def _spawn_pool(jobs: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


def _shut_down(pools: dict[int, ProcessPoolExecutor], cancel: bool) -> None:
    for pool in pools.values():
        pool.shutdown(wait=True, cancel_futures=cancel)


@contextmanager
def reused_pools() -> Iterator[None]:
    """Within the block, local executors borrow one process pool per size (module
    docstring); the pools are shut down when it ends (their pending work cancelled if it
    ends with an error). Inside another block, or after ``keep_pools()``, it uses the pools
    already shared and leaves them running."""
    global _shared_pools
    with _shared_lock:
        outer = _shared_pools is not None
        if not outer:
            _shared_pools = {}
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        if not outer:
            with _shared_lock:
                pools, _shared_pools = ({}, _shared_pools) if _kept else (_shared_pools, None)
            _shut_down(pools or {}, cancel=failed)


def keep_pools() -> None:
    """From now on, local executors borrow the shared pools (as inside ``reused_pools()``)
    until the process exits: for a long-lived process that runs many steps one call at a
    time, such as a notebook's kernel (``explorer.ui.study.Study``)."""
    global _shared_pools, _kept
    with _shared_lock:
        if _kept:
            return
        _kept = True
        if _shared_pools is None:
            _shared_pools = {}
    atexit.register(_release_kept)


def _release_kept() -> None:
    global _shared_pools, _kept
    with _shared_lock:
        pools, _shared_pools, _kept = _shared_pools or {}, None, False
    _shut_down(pools, cancel=True)


class Executor(Protocol):
    """What every executor offers."""

    jobs: int

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """Results of ``fn(item)`` in input order."""

    def as_completed(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[int, R]]:
        """``(index, result)`` pairs in completion order (for progress bars)."""

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


class LocalExecutor:
    """In-process (``jobs=1``) or a local process pool (``jobs>1``)."""

    def __init__(self, jobs: int = 1) -> None:
        jobs = int(jobs)
        if jobs < 1:
            raise ExplorerError(f"jobs must be at least 1, not {jobs}")
        self.jobs = jobs
        self._pool: ProcessPoolExecutor | None = None
        self._borrowed = False  # the pool is reused_pools()', not this executor's to shut down

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            with _shared_lock:
                if _shared_pools is not None:
                    if self.jobs not in _shared_pools:
                        _shared_pools[self.jobs] = _spawn_pool(self.jobs)
                    self._pool, self._borrowed = _shared_pools[self.jobs], True
                else:
                    self._pool, self._borrowed = _spawn_pool(self.jobs), False
        return self._pool

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        items = list(items)
        if self.jobs == 1 or len(items) <= 1:
            return (fn(item) for item in items)
        results: dict[int, Any] = {}

        def ordered() -> Iterator[R]:
            pending = iter(range(len(items)))
            next_index = next(pending, None)
            for index, result in self.as_completed(fn, items):
                results[index] = result
                while next_index is not None and next_index in results:
                    yield results.pop(next_index)
                    next_index = next(pending, None)

        return ordered()

    def as_completed(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[int, R]]:
        items = list(items)
        if self.jobs == 1 or len(items) <= 1:
            for index, item in enumerate(items):
                yield index, fn(item)
            return
        pool = self._get_pool()
        futures = {pool.submit(fn, item): index for index, item in enumerate(items)}
        try:
            for future in futures_as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            # cancel what has not started; wait for running items (no orphan processes)
            for future in futures:
                future.cancel()
            self.close(cancel=True)
            raise

    def close(self, cancel: bool = False) -> None:
        if self._pool is not None:
            if not self._borrowed:
                self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool, self._borrowed = None, False

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(cancel=exc[0] is not None)


class DaskExecutor:
    """Work on a Dask ``distributed`` cluster (``tcp://HOST:PORT`` or a ``Client``).

    Workers must be able to import ``explorer`` (install the package on them).
    """

    def __init__(self, scheduler: Any, timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> None:
        try:
            from distributed import Client
        except ImportError as error:  # pragma: no cover - distributed is a dependency
            raise ExplorerError(f"Dask distributed is not installed: {error}") from None
        self._own_client = not isinstance(scheduler, Client)
        if self._own_client:
            address = str(scheduler)
            try:
                self.client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
            except (OSError, TimeoutError) as error:
                raise ExplorerError(
                    f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                    f"({type(error).__name__}: {error}); start one with `dask scheduler` "
                    "and workers with `dask worker ADDRESS`, or leave out --scheduler"
                ) from None
        else:
            self.client = scheduler
        info = self.client.scheduler_info()
        self.jobs = max(1, sum(int(w.get("nthreads", 1)) for w in info["workers"].values()))

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        futures = self.client.map(fn, list(items), pure=False)
        try:
            for future in futures:
                yield future.result()
        finally:
            self.client.cancel(futures)

    def as_completed(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[int, R]]:
        from distributed import as_completed

        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            # this executor's client: it is not the default one (set_as_default=False)
            for future in as_completed(futures, loop=self.client.loop):
                yield index[future.key], future.result()
        finally:
            self.client.cancel(futures)

    def close(self) -> None:
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def default_jobs() -> int:
    """Local cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def get_executor(jobs: int = 1, scheduler: Any = None) -> LocalExecutor | DaskExecutor:
    """A ``DaskExecutor`` when ``scheduler`` is given, else a ``LocalExecutor(jobs)``."""
    if scheduler:
        return DaskExecutor(scheduler)
    return LocalExecutor(jobs)
