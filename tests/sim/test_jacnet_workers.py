"""`estim jacnet` on a real Dask LocalCluster (2 worker processes): the grid measurement and the
Table I / bump runs give the same report, bit for bit, as a plain loop, for any chunking, because
every node and every run draws from its own generator (the run's seed and the item's index)."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from estim_cli import main
from sim.jacnet_experiments import TIMING_KEYS, run_experiments
from sim.workcell import GridSpec, Workcell, measure_grid

SMALL_GRID = GridSpec(shape=(2, 5, 3))


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    from estim.parallel import BLAS_ENV

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      env=dict(BLAS_ENV)) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


def _results(report) -> str:
    return json.dumps(report.as_dict(timings=False), sort_keys=True)


@pytest.fixture(scope="module")
def serial():
    # `estim jacnet --quick --fit finite_difference --seed 1`: the paper's 680-node grid, one fit, no scale case
    return run_experiments("finite_difference", seed=1, quick=True, progress=False)


def test_report_on_two_workers_equals_the_plain_loop(serial, client):
    got = run_experiments("finite_difference", seed=1, quick=True, progress=False, executor=client,
                          chunk_size=97)  # chunks that do not divide 680, 448 or 25
    assert _results(got) == _results(serial)
    for a, b in zip(got.fits, serial.fits):  # every number, not only the summary
        np.testing.assert_array_equal(a.network.node_J, b.network.node_J)
        np.testing.assert_array_equal(a.table.errors_mm, b.table.errors_mm)
        np.testing.assert_array_equal(a.table.errors_l1_px, b.table.errors_l1_px)
        np.testing.assert_array_equal(a.bump.cycles, b.bump.cycles)
        np.testing.assert_array_equal(a.bump.final_error_mm, b.bump.final_error_mm)
    d = got.as_dict(timings=False)
    assert not set(TIMING_KEYS) & set(d) and "fit_s" not in d["fits"]["finite_difference"]
    assert "elapsed_s" in got.as_dict()  # the Python report keeps its wall times


@pytest.mark.parametrize("chunk_size", [1, 4])
def test_seeded_grid_is_the_same_for_any_split(client, chunk_size):
    with Workcell() as cell:
        here = measure_grid(cell, SMALL_GRID, seed=(7, 0), progress=False)
        shared = measure_grid(cell, SMALL_GRID, rng=np.random.default_rng([7, 0]), progress=False)
    there = measure_grid(functools.partial(Workcell), SMALL_GRID, seed=(7, 0), executor=client,
                         chunk_size=chunk_size, progress=False)
    for name in ("node_c_px", "node_q", "probe_c_px", "probe_q"):
        np.testing.assert_array_equal(getattr(there.samples, name), getattr(here.samples, name))
    np.testing.assert_array_equal(there.probe_p_world, here.probe_p_world)
    np.testing.assert_array_equal(there.node_angle_rad, here.node_angle_rad)
    # one generator per node is not the shared generator of a plain loop; another seed, other noise
    assert not np.array_equal(shared.samples.probe_c_px, here.samples.probe_c_px)
    with Workcell() as cell:
        other = measure_grid(cell, SMALL_GRID, seed=(8, 0), progress=False)
    assert not np.array_equal(other.samples.probe_c_px, here.samples.probe_c_px)


def test_a_workcell_or_a_shared_rng_cannot_go_to_workers(client):
    from estim.errors import InvalidInputError

    with Workcell() as cell:
        with pytest.raises(InvalidInputError, match="needs seed="):
            measure_grid(cell, SMALL_GRID, seed=1, executor=client, progress=False)
        with pytest.raises(InvalidInputError, match="needs seed="):
            measure_grid(functools.partial(Workcell), SMALL_GRID, rng=np.random.default_rng(1), executor=client,
                         progress=False)
        with pytest.raises(InvalidInputError, match="not both"):
            measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(1), seed=1, progress=False)
        with pytest.raises(InvalidInputError, match="seed must be"):
            measure_grid(cell, SMALL_GRID, seed=-1, progress=False)
        with pytest.raises(InvalidInputError, match="or a function that builds one"):
            measure_grid("cell", SMALL_GRID, seed=1, progress=False)
    with pytest.raises(InvalidInputError, match="chunk_size"):
        run_experiments("finite_difference", quick=True, progress=False, chunk_size=0)
    with pytest.raises(InvalidInputError, match="seed must be"):
        run_experiments("finite_difference", seed=-1, quick=True, progress=False)


def test_cli_on_two_workers_writes_the_json_of_the_plain_loop(serial, tmp_path):
    path = tmp_path / "jacnet2.json"
    assert main(["jacnet", "--quick", "--fit", "finite_difference", "--seed", "1", "--quiet", "--workers", "2",
                 "--json", str(path)]) == 0
    report = json.loads(path.read_text())
    assert report == json.loads(json.dumps(serial.as_dict(timings=False)))
    assert report["n_box_centres"] == 448 and "elapsed_s" not in report and "measure_s" not in report


@pytest.mark.parametrize(("value", "words"), [("0", "--workers must be an integer >= 1, got 0"),
                                              ("x", "argument --workers: invalid int value: 'x'")])
def test_cli_refuses_bad_workers(value, words, tmp_path, capsys):
    out = tmp_path / "j.json"
    with pytest.raises(SystemExit) as exc:  # argparse exits on its own errors; ours return 2
        raise SystemExit(main(["jacnet", "--quick", "--quiet", "--workers", value, "--json", str(out)]))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("estim: error: ") and words in err, err
    assert not out.exists()


def test_cli_refuses_workers_and_scheduler_together(capsys):
    assert main(["jacnet", "--quick", "--quiet", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "not both" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["tower", "--runs", "1"], ["learn", "--positionings", "1"]])
def test_cli_refuses_workers_for_the_subcommands_that_run_here(command, tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["jacnet", "--workers", "2", *command, "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("estim: error: ") and f"not to `estim jacnet {command[0]}`" in err, err
    assert not out.exists()
