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
`chunk_size` (one task per chunk: a task costs some ms of CPU in the scheduler,
the client and the worker together, so a chunk should cost well above that) and
put back in order. ``chunk_size="guided"`` cuts chunks that shrink as the work
runs out (each about the remaining items over 4 per worker, at most 64, the last
ones of one item): few tasks, and no worker is left idle at the end while another
finishes a large chunk. A task must therefore depend only on its item: every
random draw of a throw comes from the throw's own seed (see ``sim/generate.py``),
never from a generator shared across items, and then the output is the same for
1, 2 or N workers and any chunking.

**A LocalCluster started here** is set up to take as little CPU from the tasks
as it can, since its scheduler and nannies share the machine with the workers
(`LOCAL_CLUSTER_CONFIG`): on Linux its worker processes are forked from a fork
server that has imported Dask and the modules of estim this process uses
(`WORKER_START_METHOD`), instead of each importing them in a fresh interpreter,
and Dask's periodic monitors (event-loop ticks every 20 ms, memory polls every
100 ms, the system monitor, work stealing) run at most once a second. A worker
that its nanny restarts after a crash starts as Dask is configured (spawn by
default).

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

One idea, so one module despite its length: running independent tasks in order, serially or on Dask.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import math
import os
import sys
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
    "distributed.admin.system-monitor.interval": "5s",  # the client's process hosts the scheduler and nannies
    "distributed.admin.system-monitor.disk": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.tick.interval": "1s",  # event-loop health check of every server, 20 ms by default
    "distributed.worker.memory.monitor-interval": "1s",  # nanny's and worker's memory polls, 100 ms by default
    "distributed.scheduler.work-stealing": False,  # queued tasks go to the worker that is free: nothing to steal
    "distributed.scheduler.worker-saturation": 1.0,  # no task waits on a busy worker while another one is free
    "distributed.deploy.cluster-repr-interval": "10s",
}
"""Dask settings of a LocalCluster started here: no profiler or fast monitors taking CPU from the tasks
(measured on 2 idle workers: the scheduler's, nannies' and workers' processes took 6x less CPU than with
Dask's defaults)."""

WORKER_START_METHOD: str | None = "forkserver" if sys.platform.startswith("linux") else None
"""How a LocalCluster started here starts its worker processes (None: as Dask is configured, spawn by
default). ``"forkserver"``: `multiprocessing`'s fork server, a fresh single-threaded process started
when the first cluster starts, imports Dask and every module of `PRELOAD_PACKAGES` that this process
has imported (numpy, scipy, pybullet, gtsam come with them), while this process sets up the scheduler;
each worker is then forked from it warm (about a second of CPU per worker saved) and safely (forking
this process itself, which runs Dask's threads, can deadlock the child). Objects of a task are still
created inside the task, on the worker. The fork server lives as long as this process: the workers of a
later cluster get the modules as they were when it started (after editing estim's code in a notebook,
restart its kernel)."""

PRELOAD_PACKAGES: tuple[str, ...] = ("estim", "sim")
"""The packages whose imported modules the fork server imports before it forks workers."""


def prepare_local_workers(executor: ExecutorSpec, modules: Sequence[str] = ()) -> None:
    """Let the workers of a LocalCluster that this process is about to start import their modules now.

    Where `executor_scope` will start a LocalCluster (`executor` an int >= 2) on the fork
    server (`WORKER_START_METHOD`), start that server now, in the background, to import
    Dask, `modules` (names, e.g. ``["sim.catch_runs"]``; one that fails to import is
    skipped) and the imported modules of `PRELOAD_PACKAGES`, while this process goes on
    with its own imports. A no-op for any other executor and once the server runs. It
    never changes a result, only when the workers are ready.
    """
    check_executor(executor)
    if (WORKER_START_METHOD == "forkserver" and isinstance(executor, int) and not isinstance(executor, bool)
            and executor >= 2):
        _start_forkserver(modules)


def _start_forkserver(modules: Sequence[str] = ()) -> None:
    """Start the fork server (`WORKER_START_METHOD`) if it does not run yet, without waiting for it.

    Its environment is this one plus `BLAS_ENV` (BLAS is loaded there with one thread).
    """
    from multiprocessing import forkserver

    ours = sorted(name for name, mod in list(sys.modules.items())
                  if name.split(".")[0] in PRELOAD_PACKAGES and getattr(mod, "__file__", None))
    forkserver.set_forkserver_preload(["distributed", "distributed.nanny", "distributed.worker", *modules, *ours])
    saved = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update(BLAS_ENV)
    try:
        forkserver.ensure_running()  # a no-op once it runs; the preload is imported there, not here
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _is_dask_client(obj: object) -> bool:
    # No import of distributed for the check: a Client can only exist if it is imported.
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
    if WORKER_START_METHOD == "forkserver":
        _start_forkserver()  # first: it imports while this process imports Dask and starts the scheduler
    import logging

    import dask
    from distributed import Client, LocalCluster

    def start(method: str | None) -> LocalCluster:
        config = dict(LOCAL_CLUSTER_CONFIG)
        if method is not None:  # only for the first start: a restarted worker starts as configured
            config["distributed.worker.multiprocessing-method"] = method
        with dask.config.set(config):  # the nannies hand it to their (re)started workers
            return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                                silence_logs=logging.ERROR, env=dict(BLAS_ENV))

    try:
        cluster = start(WORKER_START_METHOD)
    except Exception:  # e.g. a preloaded module that fails in a fresh fork server: workers as Dask starts them
        if WORKER_START_METHOD is None:
            raise
        cluster = start(None)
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


GUIDED = "guided"
"""`parallel_map`'s `chunk_size` for chunks that shrink as the work runs out."""
TASKS_PER_WORKER = 4
MAX_CHUNK = 64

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
    chunk_size: int | str | None = None,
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
    chunk_size : int or "guided", optional
        Items per task; default: about 4 tasks per worker, at most 64 items each.
        ``"guided"``: chunks that shrink as the work runs out (the module docstring),
        for tasks of similar cost where a few tasks and an even finish both count.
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
    if chunk_size is not None and chunk_size != GUIDED and (isinstance(chunk_size, bool)
                                                           or not isinstance(chunk_size, int) or chunk_size < 1):
        raise InvalidInputError(f"chunk_size must be an integer >= 1 or {GUIDED!r}, got {chunk_size!r}")
    with executor_scope(executor) as ex, tqdm(total=len(items), desc=desc, unit=unit,
                                              disable=not progress) as bar:
        if ex is None and not batched:
            out = []
            for item in items:
                out.append(fn(item))
                bar.update(1)
            return out
        bounds = chunk_bounds(len(items), n_workers(ex), chunk_size)
        chunks = [items[a:b] for a, b in bounds]
        if ex is None:
            parts = _map_serial(fn, chunks, bar)
        elif _is_dask_client(ex):
            parts = _map_dask(ex, fn, chunks, batched, bar)
        else:
            parts = _map_futures(ex, fn, chunks, batched, bar)
        return [r for part in parts for r in part]


def chunk_bounds(n: int, workers: int, chunk_size: int | str | None = None) -> list[tuple[int, int]]:
    """The ``(start, stop)`` of each task's chunk of n items, in order (see `parallel_map`'s `chunk_size`).

    >>> chunk_bounds(10, 2, 4)
    [(0, 4), (4, 8), (8, 10)]
    >>> [b - a for a, b in chunk_bounds(40, 2, "guided")]
    [5, 5, 4, 4, 3, 3, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1]
    """
    if chunk_size == GUIDED:
        bounds, start = [], 0
        while start < n:
            size = max(1, min(MAX_CHUNK, math.ceil((n - start) / (TASKS_PER_WORKER * workers))))
            bounds.append((start, start + size))
            start += size
        return bounds
    if chunk_size is None:
        chunk_size = max(1, min(MAX_CHUNK, math.ceil(n / (TASKS_PER_WORKER * workers))))
    return [(i, min(n, i + chunk_size)) for i in range(0, n, chunk_size)]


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
