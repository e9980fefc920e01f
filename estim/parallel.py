"""Many independent tasks (throws, grid cells, sweep points), run in order, serially or on Dask.

One function, `parallel_map`, runs ``fn(item)`` for every item and returns the
results in the items' order, whatever ran where. What runs it is named by an
*executor spec*:

========================================  ===============================================
``None`` or ``1``                         a plain loop in this process; Dask is never imported
``N`` (int >= 2)                          a `dask.distributed.LocalCluster` of N worker processes
                                          (one thread each), started here and closed at the end
``"tcp://host:8786"`` (str)               an existing Dask scheduler at that address
a `dask.distributed.Client`               that client's cluster (left open)
a `concurrent.futures.Executor`           that executor (left open)
========================================  ===============================================

`executor_scope` resolves a spec once so that several maps share one cluster.

**Results do not depend on the split.** The items are cut into chunks of
`chunk_size` (one task per chunk: Dask adds some hundreds of µs per task, so a
chunk should cost well above a millisecond) and put back in order. A task must
therefore depend only on its item: every random draw of a throw comes from the
throw's own seed (see ``sim/generate.py``), never from a generator shared across
items, and then the output is the same for 1, 2 or N workers and any chunking.

**Workers.** BLAS threads are pinned to one per worker: a LocalCluster's worker
processes start with ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` /
``MKL_NUM_THREADS`` = 1 (and without Dask's 10 ms profiler), and every task that runs
in another process than the caller's sets `threadpoolctl` limits of one thread there
(which also covers an external scheduler or a process pool; a thread pool of the
caller's process is left alone). Objects that must not be pickled (a pybullet
client) are created inside the task.

**Faults.** A worker that dies has its tasks run again on another worker by the
Dask scheduler (up to ``distributed.scheduler.allowed-failures`` times, 3 by
default); the result is the same because a task depends only on its item. An
exception raised by a task cancels the rest of the work and is raised here with
its own type. Ctrl-C (`KeyboardInterrupt`) cancels every future of the map on the
cluster and, for a cluster started here, shuts it down, before it propagates:
callers write their outputs only after `parallel_map` returned, so nothing is
written half-done.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import os
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, TypeVar, Union

from tqdm import tqdm

from estim.errors import InvalidInputError

if TYPE_CHECKING:  # Dask is imported only when a cluster is used
    from distributed import Client

T = TypeVar("T")
R = TypeVar("R")

ExecutorSpec = Union[None, int, str, "Client", concurrent.futures.Executor]

CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a scheduler given by address [s]."""

BLAS_ENV: dict[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The environment of every LocalCluster worker process: one BLAS thread each."""

LOCAL_CLUSTER_CONFIG: dict[str, object] = {
    "distributed.worker.profile.enabled": False,  # a stack sampler every 10 ms in each worker
    "distributed.admin.system-monitor.interval": "2s",  # the client's process hosts the scheduler and nannies
    "distributed.admin.system-monitor.gil.enabled": False,
}
"""Dask settings of a LocalCluster started here: no profiler or fast monitors taking CPU from the throws."""


def _is_dask_client(obj: object) -> bool:
    # No import of distributed for the check: a Client can only exist if it is imported.
    import sys

    mod = sys.modules.get("distributed")
    return mod is not None and isinstance(obj, mod.Client)


def check_executor(executor: ExecutorSpec, name: str = "executor") -> None:
    """Raise `InvalidInputError` unless `executor` is a valid spec (the module docstring)."""
    if executor is None or isinstance(executor, concurrent.futures.Executor) or _is_dask_client(executor):
        return
    if isinstance(executor, bool) or (isinstance(executor, int) and executor < 1):
        raise InvalidInputError(f"{name}: a number of workers must be an integer >= 1, got {executor!r}")
    if isinstance(executor, int):
        return
    if isinstance(executor, str):
        if not executor.strip():
            raise InvalidInputError(f"{name}: a scheduler address must not be empty")
        return
    raise InvalidInputError(f"{name} must be None, a number of workers, a scheduler address, a "
                            f"dask.distributed.Client or a concurrent.futures.Executor, got {type(executor).__name__}")


def executor_from_cli(workers: int | None, scheduler: str | None) -> ExecutorSpec:
    """The spec for ``--workers N`` / ``--scheduler ADDRESS`` (at most one of them)."""
    if workers is not None and scheduler is not None:
        raise InvalidInputError("give --workers or --scheduler, not both")
    if scheduler is not None:
        check_executor(scheduler, "--scheduler")
        return scheduler
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInputError(f"--workers must be an integer >= 1, got {workers!r}")
    return None if workers == 1 else workers


def _start_local_cluster(n_workers: int) -> Client:
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the nannies hand it to their (re)started workers
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR, env=dict(BLAS_ENV))
    return Client(cluster, set_as_default=False)


def _connect(address: str) -> Client:
    from distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except OSError as exc:  # also TimeoutError
        raise InvalidInputError(f"scheduler: no Dask scheduler answers at {address!r} ({exc})") from exc


@contextlib.contextmanager
def executor_scope(executor: ExecutorSpec) -> Iterator[None | Client | concurrent.futures.Executor]:
    """Resolve a spec for the duration of a block: ``None`` (serial), a `Client` or an `Executor`.

    A LocalCluster (an int >= 2) or a connection (an address) opened here is closed
    when the block ends, also on an exception or Ctrl-C; a Client or Executor passed
    in is yielded as is and left open.
    """
    check_executor(executor)
    if executor is None or (isinstance(executor, int) and executor == 1):
        yield None
        return
    if isinstance(executor, (int, str)):
        client = _start_local_cluster(executor) if isinstance(executor, int) else _connect(executor)
        try:
            yield client
        finally:
            cluster = client.cluster
            client.close()
            if cluster is not None:
                cluster.close()
        return
    yield executor


def n_workers(executor: None | Client | concurrent.futures.Executor) -> int:
    """How many tasks can run at once on a resolved executor (1 for serial)."""
    if executor is None:
        return 1
    if _is_dask_client(executor):
        return max(1, sum(executor.nthreads().values()))
    return max(1, int(getattr(executor, "_max_workers", os.cpu_count() or 1)))


_LIMITS: list[Any] = []  # the threadpoolctl limiter of this process, kept alive


def _pin_blas_threads() -> None:
    if not _LIMITS:
        from threadpoolctl import threadpool_limits

        _LIMITS.append(threadpool_limits(limits=1))


def _run_chunk(fn: Callable[..., Any], chunk: list[T], caller_pid: int, batched: bool) -> list[R]:
    """One task: the items of one chunk, in order (runs on a worker).

    BLAS is pinned to one thread in worker processes; a thread pool of the caller's
    own process is left as the caller set it up.
    """
    if os.getpid() != caller_pid:
        _pin_blas_threads()
    if not batched:
        return [fn(item) for item in chunk]
    out = list(fn(chunk))
    if len(out) != len(chunk):
        raise InvalidInputError(f"a batched fn must return one result per item: {len(out)} for {len(chunk)} items")
    return out


def parallel_map(
    fn: Callable[..., Any],
    items: Sequence[T],
    *,
    executor: ExecutorSpec = None,
    chunk_size: int | None = None,
    batched: bool = False,
    progress: bool = False,
    desc: str | None = None,
    unit: str = "task",
) -> list[R]:
    """``[fn(item) for item in items]``, on the executor, in the items' order.

    Parameters
    ----------
    fn : callable
        A module-level function (or a `functools.partial` of one) so that it pickles;
        it must depend only on its item for the result not to depend on the split.
        Called as ``fn(item)``, or with `batched` as ``fn(chunk)`` on a list of items,
        returning one result per item (to set up something costly, such as a
        pybullet world, once per task).
    items : sequence, length n
    executor : ExecutorSpec
        See the module docstring; default None (a plain loop here).
    chunk_size : int, optional
        Items per task; default: about 4 tasks per worker, at most 64 items each.
    progress : bool
        One tqdm bar over all n items, advanced as chunks complete.
    desc, unit : str
        The bar's label and unit.

    Returns
    -------
    list, length n
        ``fn(items[i])`` at index i.

    Raises
    ------
    InvalidInputError
        A bad `executor` or `chunk_size`, or no scheduler at the given address.
    Exception
        The first exception raised by a task, with its own type; the remaining
        work is cancelled.
    """
    items = list(items)
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int)
                                   or chunk_size < 1):
        raise InvalidInputError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    with executor_scope(executor) as ex, tqdm(total=len(items), desc=desc, unit=unit,
                                              disable=not progress) as bar:
        if ex is None and not batched:
            out = []
            for item in items:
                out.append(fn(item))
                bar.update(1)
            return out
        if chunk_size is None:
            chunk_size = max(1, min(64, math.ceil(len(items) / (4 * n_workers(ex)))))
        chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
        if ex is None:
            parts = _map_serial(fn, chunks, bar)
        elif _is_dask_client(ex):
            parts = _map_dask(ex, fn, chunks, batched, bar)
        else:
            parts = _map_futures(ex, fn, chunks, batched, bar)
        return [r for part in parts for r in part]


def _map_serial(fn: Callable[..., Any], chunks: list[list[T]], bar: tqdm) -> list[list[R]]:
    parts = []
    for chunk in chunks:
        parts.append(_run_chunk(fn, chunk, os.getpid(), True))
        bar.update(len(chunk))
    return parts


def _map_dask(client: Client, fn: Callable[..., Any], chunks: list[list[T]], batched: bool,
              bar: tqdm) -> list[list[R]]:
    from distributed import as_completed

    futures = [client.submit(_run_chunk, fn, chunk, os.getpid(), batched, pure=False) for chunk in chunks]
    index = {f.key: i for i, f in enumerate(futures)}
    parts: list[list[R]] = [[] for _ in chunks]
    try:
        for fut in as_completed(futures, loop=client.loop):
            parts[index[fut.key]] = fut.result()
            bar.update(len(chunks[index[fut.key]]))
    except BaseException:  # a task's error or Ctrl-C: nothing of this map keeps running
        client.cancel(futures, force=True)
        raise
    return parts


def _map_futures(ex: concurrent.futures.Executor, fn: Callable[..., Any], chunks: list[list[T]], batched: bool,
                 bar: tqdm) -> list[list[R]]:
    futures = [ex.submit(_run_chunk, fn, chunk, os.getpid(), batched) for chunk in chunks]
    index = {f: i for i, f in enumerate(futures)}
    parts: list[list[R]] = [[] for _ in chunks]
    try:
        for fut in concurrent.futures.as_completed(futures):
            parts[index[fut]] = fut.result()
            bar.update(len(chunks[index[fut]]))
    except BaseException:  # tasks already running in a process pool finish; the rest never start
        for fut in futures:
            fut.cancel()
        raise
    return parts
