"""The catch Monte Carlo and dataset making on a real Dask LocalCluster (2 worker processes):
the same JSON and the same dataset bytes as a plain loop, for any chunking, also when a
worker process is killed in the middle of the run."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from estim.io import save_dataset
from sim.catch_runs import run_catches
from estim_cli import main
from sim.generate import make_dataset
from sim.scenario import load_scenario
from tests.dask_faults import run_killing_a_busy_worker

N_THROWS = 3


def _json_of(results) -> str:
    """The per-throw JSON `estim catch` writes (timings are not results: left out)."""
    rows = []
    for r in results:
        d = r.as_dict()
        d.pop("wall_time_s")
        rows.append(d)
    return json.dumps(rows)


@pytest.fixture(scope="module")
def tennis():
    return load_scenario("tennis")


@pytest.fixture(scope="module")
def serial(tennis):
    return run_catches(tennis, ["ukf_drag"], N_THROWS, seed=3, mode="analytic", progress=False)["ukf_drag"]


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    from estim.parallel import BLAS_ENV

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=dict(BLAS_ENV)) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


@pytest.mark.parametrize("chunk_size", [1, 2, "guided"])
def test_catches_on_two_workers_equal_the_plain_loop(tennis, serial, client, chunk_size):
    got = run_catches(tennis, ["ukf_drag"], N_THROWS, seed=3, mode="analytic", executor=client,
                      chunk_size=chunk_size, progress=False)["ukf_drag"]
    assert _json_of(got) == _json_of(serial)
    for a, b in zip(got, serial):  # every frame too, bit for bit
        np.testing.assert_array_equal([f.predicted_crossing for f in a.frames],
                                      [f.predicted_crossing for f in b.frames])
        np.testing.assert_array_equal([f.uv_px for f in a.frames], [f.uv_px for f in b.frames])


def test_several_estimators_keep_their_order(tennis, serial, client):
    names = ["ekf", "ukf_drag"]
    got = run_catches(tennis, names, 1, seed=3, mode="analytic", executor=client, progress=False)
    assert list(got) == names
    assert [r.estimator for r in got["ekf"]] == ["ekf"] and [r.estimator for r in got["ukf_drag"]] == ["ukf_drag"]
    assert _json_of(got["ukf_drag"]) == _json_of(serial[:1])


def test_dataset_bytes_equal_for_any_split(tennis, client, tmp_path):
    n = 7
    files = []
    for k, executor in enumerate([None, client]):
        ds = make_dataset(tennis, seed=5, n_throws=n, mode="analytic", executor=executor)
        files.append(save_dataset(ds, tmp_path / f"d{k}.npz").read_bytes())
    assert files[0] == files[1]


def test_a_killed_worker_is_retried_and_the_result_is_the_same(tennis, serial, client):
    """SIGKILL one worker process while it runs a throw: the scheduler runs its throws again
    elsewhere (the nanny restarts the process) and the results are those of the plain loop."""
    results, victim = run_killing_a_busy_worker(
        client, lambda: run_catches(tennis, ["ukf_drag"], N_THROWS, seed=3, mode="analytic", executor=client,
                                    chunk_size=1, progress=False)["ukf_drag"],
        timeout_s=60, settle_s=0.2, poll_s=0.02)   # settle: inside the throw, not before it
    assert victim not in client.scheduler_info()["workers"]  # it really died
    assert _json_of(results) == _json_of(serial)


def test_cli_json_is_identical_on_one_and_two_workers(tmp_path):
    outs = []
    for workers in ("1", "2"):
        path = tmp_path / f"catch{workers}.json"
        assert main(["catch", "--scenario", "tennis", "--throws", "2", "--seed", "1", "--analytic", "--quiet",
                     "--workers", workers, "--json", str(path)]) == 0
        outs.append(path.read_bytes())
    assert outs[0] == outs[1]
    report = json.loads(outs[0])
    assert len(report["throws"]["ukf_drag"]) == 2 and 0 <= report["catch_rate"]["ukf_drag"] <= 1


def test_workers_and_scheduler_together_are_refused(tmp_path, capsys):
    assert main(["catch", "--scenario", "tennis", "--throws", "2", "--workers", "2", "--scheduler",
                 "tcp://127.0.0.1:9"]) == 2
    assert "not both" in capsys.readouterr().err


def test_ctrl_c_on_a_cli_run_leaves_no_output_and_no_worker(tmp_path):
    """SIGINT to `estim catch --workers 2` in the middle of the run: exit status 130, no JSON,
    and the LocalCluster's worker processes are gone."""
    import subprocess
    import sys

    import psutil

    out = tmp_path / "catch.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # 400 throws: far more than the run can finish before the signal, however quick the machine
    # (40 took under 4 s on a quiet one, and the signal came after the run)
    proc = subprocess.Popen([sys.executable, "-m", "estim_cli", "catch", "--scenario", "tennis", "--throws", "400",
                             "--analytic", "--workers", "2", "--json", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True)
    workers: list[psutil.Process] = []
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:  # until both workers are up and throwing
        workers = [p for p in psutil.Process(proc.pid).children(recursive=True) if "python" in p.name().lower()]
        if len(workers) >= 2:
            break
        time.sleep(0.2)
    time.sleep(5.0)  # inside the run
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert not out.exists() and not list(tmp_path.iterdir())
    gone, alive = psutil.wait_procs(workers, timeout=15)
    assert not alive, f"worker processes left running: {alive}"


def _without_timings(d):
    """A comparison's JSON less what is measured, not computed (costs and run times)."""
    if isinstance(d, dict):
        return {k: _without_timings(v) for k, v in d.items() if not k.startswith(("cost_", "run_s"))}
    if isinstance(d, list):
        return [_without_timings(v) for v in d]
    return d


def test_compare_on_two_workers_equals_the_plain_loop(client):
    from sim.compare import compare

    lund = load_scenario("lund2002")
    a = compare(lund, n_throws=3, seed=4, mode="analytic", progress=False)
    b = compare(lund, n_throws=3, seed=4, mode="analytic", progress=False, executor=client)
    assert json.dumps(_without_timings(a.as_dict())) == json.dumps(_without_timings(b.as_dict()))
    assert a.first_throw is not None and b.first_throw is not None
    for name, preds in a.first_throw.predictions.items():  # the recorded throw's predictions too
        got = b.first_throw.predictions[name]
        assert [p is None for p in preds] == [p is None for p in got]
