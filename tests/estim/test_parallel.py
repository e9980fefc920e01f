"""estim.parallel: the same ordered results serially, on thread/process pools and on a real
Dask LocalCluster, whatever the chunking; BLAS pinned on the workers; errors and Ctrl-C
cancel the work."""

from __future__ import annotations

import concurrent.futures
import functools
import math
import os
import signal
import subprocess
import sys
import threading
import time

import cloudpickle
import pytest

from estim.errors import InvalidInputError
from estim.parallel import check_executor, executor_from_cli, executor_scope, n_workers, parallel_map

# The task functions below live in a test module the workers cannot import: send them by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _blas_threads(_: int) -> tuple[int, str | None]:
    from threadpoolctl import threadpool_info

    return max((p["num_threads"] for p in threadpool_info()), default=1), os.environ.get("OMP_NUM_THREADS")


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise InvalidInputError("item 3 is bad")
    return x


def _square_all(chunk: list[int]) -> list[int]:
    return [x * x for x in chunk]


def _n_tasks(dask_scheduler) -> int:  # noqa: ANN001 (distributed's keyword)
    return len(dask_scheduler.tasks)


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    from estim.parallel import BLAS_ENV

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=dict(BLAS_ENV)) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


def test_import_estim_starts_no_dask():
    code = ("import sys, estim, estim.parallel; "
            "bad = [m for m in ('dask', 'distributed', 'sim', 'pybullet') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_serial_is_a_plain_loop_in_order():
    items = list(range(23))
    assert parallel_map(math.factorial, items) == [math.factorial(i) for i in items]
    assert parallel_map(math.factorial, items, executor=1) == [math.factorial(i) for i in items]
    assert parallel_map(_square_all, items, batched=True, chunk_size=5) == [i * i for i in items]
    assert parallel_map(math.factorial, []) == []


@pytest.mark.parametrize("chunk_size", [None, 1, 4, 50])
def test_pools_keep_order_for_any_chunking(chunk_size):
    items = list(range(37))
    want = [math.factorial(i) for i in items]
    with concurrent.futures.ThreadPoolExecutor(3) as ex:
        assert parallel_map(math.factorial, items, executor=ex, chunk_size=chunk_size) == want
        assert parallel_map(_square_all, items, executor=ex, chunk_size=chunk_size,
                            batched=True) == [i * i for i in items]


def test_process_pool():
    with concurrent.futures.ProcessPoolExecutor(2) as ex:
        assert parallel_map(math.factorial, range(10), executor=ex, chunk_size=3) == [math.factorial(i)
                                                                                     for i in range(10)]
        assert n_workers(ex) == 2


@pytest.mark.parametrize("bad", [0, -2, True, 2.5, object(), "", "  "])
def test_bad_executor_is_refused(bad):
    with pytest.raises(InvalidInputError, match="executor"):
        check_executor(bad)
    with pytest.raises(InvalidInputError):
        parallel_map(math.factorial, [1], executor=bad)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_chunk_size_is_refused(bad):
    with pytest.raises(InvalidInputError, match="chunk_size"):
        parallel_map(math.factorial, [1, 2], chunk_size=bad)


def test_cli_spec():
    assert executor_from_cli(None, None) is None
    assert executor_from_cli(1, None) is None
    assert executor_from_cli(4, None) == 4
    assert executor_from_cli(None, "tcp://10.0.0.1:8786") == "tcp://10.0.0.1:8786"
    with pytest.raises(InvalidInputError, match="not both"):
        executor_from_cli(2, "tcp://10.0.0.1:8786")
    with pytest.raises(InvalidInputError, match="--workers"):
        executor_from_cli(0, None)


def test_unreachable_scheduler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("estim.parallel.CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(InvalidInputError, match="no Dask scheduler answers at 'tcp://127.0.0.1:9'"):
        parallel_map(math.factorial, [1], executor="tcp://127.0.0.1:9")


def test_task_error_keeps_its_type_on_a_pool():
    with concurrent.futures.ThreadPoolExecutor(2) as ex, pytest.raises(InvalidInputError, match="item 3"):
        parallel_map(_fail_on_three, range(8), executor=ex, chunk_size=1)


def test_batched_fn_must_return_one_result_per_item():
    with pytest.raises(InvalidInputError, match="one result per item"):
        parallel_map(lambda chunk: chunk[:1], [1, 2, 3], batched=True, chunk_size=3)


# ---------------------------------------------------------------------- a real LocalCluster
@pytest.mark.parametrize("chunk_size", [1, 3, 100])
def test_dask_keeps_order_for_any_chunking(client, chunk_size):
    items = list(range(29))
    assert parallel_map(math.factorial, items, executor=client, chunk_size=chunk_size) == [math.factorial(i)
                                                                                           for i in items]
    assert n_workers(client) == 2


def test_dask_workers_have_one_blas_thread(client):
    assert set(client.run(os.getenv, "OMP_NUM_THREADS").values()) == {"1"}
    for threads, omp in parallel_map(_blas_threads, range(4), executor=client, chunk_size=1):
        assert threads == 1 and omp == "1"


def test_dask_task_error_keeps_its_type_and_cancels_the_rest(client):
    with pytest.raises(InvalidInputError, match="item 3"):
        parallel_map(_fail_on_three, range(8), executor=client, chunk_size=1)
    deadline = time.monotonic() + 10
    while client.run_on_scheduler(_n_tasks) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.run_on_scheduler(_n_tasks) == 0


def test_ctrl_c_cancels_the_clusters_work(client):
    """A real SIGINT while waiting: KeyboardInterrupt propagates, and the scheduler forgets
    every task of the map within seconds (none keeps a worker busy)."""
    timer = threading.Timer(1.5, signal.raise_signal, (signal.SIGINT,))
    timer.start()
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        parallel_map(time.sleep, [0.5] * 40, executor=client, chunk_size=1)
    assert time.monotonic() - t0 < 8  # 40 x 0.5 s on 2 workers would take 10 s
    deadline = time.monotonic() + 10
    while client.run_on_scheduler(_n_tasks) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.run_on_scheduler(_n_tasks) == 0
    assert parallel_map(math.factorial, range(5), executor=client) == [1, 1, 2, 6, 24]  # still usable


def test_executor_scope_owns_only_what_it_starts(client):
    with executor_scope(client) as ex:
        assert ex is client
    assert client.status == "running"
    with executor_scope(None) as ex:
        assert ex is None
    assert functools.reduce(lambda a, b: a + b, parallel_map(math.factorial, range(4), executor=client)) == 10
