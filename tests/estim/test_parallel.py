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
from estim.parallel import (MAX_CHUNK, WORKER_START_METHOD, check_executor, chunk_bounds, executor_from_cli,
                            executor_scope, n_workers, parallel_map, prepare_local_workers)
from tests.dask_faults import run_killing_a_busy_worker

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


def _worker_facts(_: int) -> tuple[int, list[str], int, str | None]:
    """The worker's pid, its parent's command line, its BLAS threads and OMP_NUM_THREADS."""
    import psutil
    from threadpoolctl import threadpool_info

    threads = max((p["num_threads"] for p in threadpool_info()), default=1)
    return os.getpid(), psutil.Process(os.getppid()).cmdline(), threads, os.environ.get("OMP_NUM_THREADS")


def _slow_square(x: int) -> int:
    time.sleep(0.2)
    return x * x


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


def test_guided_chunks_on_a_pool_keep_order():
    items = list(range(41))
    with concurrent.futures.ThreadPoolExecutor(3) as ex:
        assert parallel_map(math.factorial, items, executor=ex, chunk_size="guided") == [math.factorial(i)
                                                                                         for i in items]
        assert parallel_map(_square_all, items, executor=ex, chunk_size="guided", batched=True) == [
            i * i for i in items]
    assert parallel_map(_square_all, items, chunk_size="guided", batched=True) == [i * i for i in items]


def test_prepare_local_workers_starts_nothing_but_for_a_local_cluster():
    """Serial, an address, an executor: nothing starts (no fork server, no Dask import)."""
    code = ("import sys, concurrent.futures, psutil; "
            "from estim.parallel import prepare_local_workers as p; "
            "p(None); p(1); p('tcp://127.0.0.1:9'); p(concurrent.futures.ThreadPoolExecutor(1)); "
            "assert not psutil.Process().children(), psutil.Process().children(); "
            "assert not [m for m in ('dask', 'distributed') if m in sys.modules]")
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(InvalidInputError, match="executor"):
        prepare_local_workers(0)


def test_a_fork_server_that_cannot_start_falls_back_to_spawned_workers(tmp_path):
    """A module of the preload list that fails in the fork server (here: one that refuses to be
    imported by ``python -c``) does not stop the cluster: its workers are then spawned."""
    (tmp_path / "refuses_dash_c.py").write_text("import sys\nif sys.argv[0] == '-c':\n    raise RuntimeError('no')\n")
    (tmp_path / "main.py").write_text(
        "import math, os, psutil\n"
        "import refuses_dash_c\n"
        "import estim.parallel as P\n"
        "P.PRELOAD_PACKAGES = ('refuses_dash_c',)\n"
        "if __name__ == '__main__':\n"
        "    with P.executor_scope(2) as client:\n"
        "        assert P.parallel_map(math.factorial, range(6), executor=client) == [1, 1, 2, 6, 24, 120]\n"
        "        parents = client.run(lambda: psutil.Process(os.getppid()).pid)\n"
        "        assert set(parents.values()) == {os.getpid()}, parents  # spawned by this process's nannies\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.getcwd()])}
    subprocess.run([sys.executable, str(tmp_path / "main.py")], check=True, env=env, timeout=120,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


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


@pytest.mark.parametrize("n", [0, 1, 7, 40, 200, 5000])
@pytest.mark.parametrize("workers", [1, 2, 16])
def test_guided_chunks_cover_every_item_once_shrinking_to_one(n, workers):
    bounds = chunk_bounds(n, workers, "guided")
    assert [i for a, b in bounds for i in range(a, b)] == list(range(n))
    sizes = [b - a for a, b in bounds]
    assert all(1 <= s <= MAX_CHUNK for s in sizes)
    assert sizes == sorted(sizes, reverse=True)  # large first, one item at the end
    if n:
        assert sizes[-1] == 1 and sizes[0] == max(1, min(MAX_CHUNK, math.ceil(n / (4 * workers))))
    assert len(bounds) <= n


def test_guided_chunks_are_few_tasks():
    assert len(chunk_bounds(200, 2, "guided")) < 40  # against 200 tasks of one item
    assert len(chunk_bounds(5000, 2, "guided")) < 5000 / MAX_CHUNK + 40


def test_fixed_chunks():
    assert chunk_bounds(10, 2, 4) == [(0, 4), (4, 8), (8, 10)]
    assert chunk_bounds(10, 2) == [(0, 2), (2, 4), (4, 6), (6, 8), (8, 10)]  # ~4 tasks per worker
    assert chunk_bounds(0, 2, 3) == []


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "fast", ""])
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


# ---------------------------------------------------------------------- a LocalCluster started here
@pytest.fixture(scope="module")
def own_client():
    with executor_scope(2) as c:
        yield c


def test_own_cluster_workers_are_warm_forks_with_one_blas_thread(own_client):
    facts = parallel_map(_worker_facts, range(6), executor=own_client, chunk_size=1)
    pids = {pid for pid, _, _, _ in facts}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    for _, parent, threads, omp in facts:
        assert threads == 1 and omp == "1"
        if WORKER_START_METHOD == "forkserver":  # forked by the fork server, not spawned by this process
            assert any("forkserver" in part for part in parent), parent


@pytest.mark.parametrize("chunk_size", [1, "guided", 7])
def test_own_cluster_keeps_order(own_client, chunk_size):
    items = list(range(33))
    assert parallel_map(math.factorial, items, executor=own_client, chunk_size=chunk_size) == [
        math.factorial(i) for i in items]


def test_own_cluster_retries_a_killed_workers_task(own_client):
    """SIGKILL one worker of a cluster started by executor_scope while it runs a task: its nanny
    restarts it, the scheduler runs the task again, and the results are all there in order."""
    results, victim = run_killing_a_busy_worker(
        own_client, lambda: parallel_map(_slow_square, range(24), executor=own_client, chunk_size=1),
        timeout_s=30, settle_s=0.05, poll_s=0.01)
    assert results == [i * i for i in range(24)]
    assert victim not in own_client.scheduler_info()["workers"]
