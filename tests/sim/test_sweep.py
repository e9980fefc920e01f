"""estim sweep: the intervals, the scenario variants, a tiny real sweep (serial and on a 2-worker
LocalCluster, the same CSV), its CSV, figure and Rerun recording read back."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from estim.errors import DatasetError, InvalidInputError, OutputExistsError
from estim.evaluation.stats import Z_95, bootstrap_rmse_interval, wilson_interval
from estim_cli import main
from sim.scenario import load_scenario
from sim.sweep import apply_parameters, run_sweep, with_baseline, with_rate, write_outputs

GRID = {"sigma_px": [0.5, 4.0], "latency_s": [0.0, 0.06]}
N_THROWS = 2


@pytest.fixture(scope="module")
def tennis():
    return load_scenario("tennis")


@pytest.fixture(scope="module")
def serial_sweep(tennis):
    return run_sweep(tennis, GRID, N_THROWS, seed=2)


def test_wilson_interval_closed_forms():
    # k = 0: [0, z^2 / (n + z^2)]; k = n: [n / (n + z^2), 1] (Brown, Cai and DasGupta 2001, eq. 4)
    n = 10
    assert wilson_interval(0, n) == pytest.approx((0.0, Z_95**2 / (n + Z_95**2)))
    assert wilson_interval(n, n) == pytest.approx((n / (n + Z_95**2), 1.0))
    lo, hi = wilson_interval(5, n)
    assert lo == pytest.approx(1 - hi) and lo < 0.5 < hi
    with pytest.raises(InvalidInputError):
        wilson_interval(3, 2)


def test_wilson_interval_covers_about_95_percent():
    rng = np.random.default_rng(0)
    n, p = 50, 0.9
    ks = rng.binomial(n, p, size=4000)
    covered = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(k), n) for k in ks)])
    assert 0.93 <= covered <= 0.975


def test_bootstrap_interval_brackets_the_rmse_and_is_reproducible():
    e = np.abs(np.random.default_rng(1).normal(0.0, 0.01, 40))
    rmse = math.sqrt(np.mean(e**2))
    a = bootstrap_rmse_interval(e, np.random.default_rng(7))
    assert a[0] < rmse < a[1]
    assert a == bootstrap_rmse_interval(e, np.random.default_rng(7))
    with pytest.raises(InvalidInputError):
        bootstrap_rmse_interval(np.array([]), np.random.default_rng(0))


def test_baseline_variant_moves_the_cameras_apart_and_keeps_them_aimed(tennis):
    wide = with_baseline(tennis, 2.0)
    a, b = wide.cameras
    assert np.linalg.norm(a.c_world - b.c_world) == pytest.approx(2.0)
    mid0 = 0.5 * (tennis.cameras[0].c_world + tennis.cameras[1].c_world)
    np.testing.assert_allclose(0.5 * (a.c_world + b.c_world), mid0, atol=1e-12)
    same = with_baseline(tennis, float(np.linalg.norm(tennis.cameras[0].c_world - tennis.cameras[1].c_world)))
    for old, new in zip(tennis.cameras, same.cameras):  # the original baseline gives the original cameras
        np.testing.assert_allclose(new.T_world_cam, old.T_world_cam, atol=1e-3)
    with pytest.raises(InvalidInputError, match="baseline_m"):
        with_baseline(tennis, 0.0)


def test_rate_variant_keeps_the_observation_window(tennis):
    fast = with_rate(tennis, 100.0)
    assert fast.frame_period_s == pytest.approx(0.01)
    assert (fast.n_frames - 1) * fast.frame_period_s == pytest.approx((tennis.n_frames - 1) * tennis.frame_period_s)


def test_apply_parameters(tennis):
    s, latency = apply_parameters(tennis, {"sigma_px": 2.0, "latency_s": 0.03, "outlier_probability": 0.1})
    assert s.noise.sigma_px == 2.0 and s.noise.outlier_probability == 0.1 and latency == 0.03
    with pytest.raises(InvalidInputError, match="sweep parameter"):
        apply_parameters(tennis, {"gain": 1.0})


def test_bad_grids_are_refused_before_any_throw(tennis):
    with pytest.raises(InvalidInputError, match="grid"):
        run_sweep(tennis, {}, 2)
    with pytest.raises(InvalidInputError, match="sweep parameter"):
        run_sweep(tennis, {"focal": [1.0]}, 2)
    with pytest.raises(InvalidInputError, match="latency_s"):
        run_sweep(tennis, {"latency_s": [-0.01]}, 2)
    with pytest.raises(InvalidInputError, match="n_throws"):
        run_sweep(tennis, {"sigma_px": [1.0]}, 0)


def test_sweep_points_and_statistics(serial_sweep):
    r = serial_sweep
    assert r.parameters == ("sigma_px", "latency_s") and len(r.points) == 4
    assert [p.values for p in r.points] == [(0.5, 0.0), (0.5, 0.06), (4.0, 0.0), (4.0, 0.06)]
    for p in r.points:
        assert p.n_throws == N_THROWS and sum(n for _, n in p.outcomes) == N_THROWS
        assert p.catch_rate_ci[0] <= p.catch_rate <= p.catch_rate_ci[1]
        if p.n_predicted:
            assert p.crossing_rmse_ci_m[0] <= p.crossing_rmse_m <= p.crossing_rmse_ci_m[1]
    # latency delays the arm, not the estimate: the same throws give the same final predictions
    assert r.points[0].crossing_rmse_m == r.points[1].crossing_rmse_m
    # 8x the pixel noise: a larger crossing error on the same throws
    assert r.points[2].crossing_rmse_m > 2 * r.points[0].crossing_rmse_m


def test_sweep_on_two_workers_gives_the_same_csv(tennis, serial_sweep):
    from distributed import Client, LocalCluster

    from estim.parallel import BLAS_ENV

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=dict(BLAS_ENV)) as cluster, Client(cluster, set_as_default=False) as client:
        got = run_sweep(tennis, GRID, N_THROWS, seed=2, executor=client)
    assert got.csv_text() == serial_sweep.csv_text()


def test_outputs_read_back(serial_sweep, tmp_path):
    import matplotlib.image
    import rerun as rr

    paths = {"csv_path": tmp_path / "s.csv", "png_path": tmp_path / "s.png", "rrd_path": tmp_path / "s.rrd"}
    write_outputs(serial_sweep, **paths)
    rows = list(csv.DictReader(io.StringIO(paths["csv_path"].read_text())))
    assert len(rows) == 4 and float(rows[0]["sigma_px"]) == 0.5 and float(rows[1]["latency_s"]) == 0.06
    assert float(rows[0]["catch_rate_lo"]) <= float(rows[0]["catch_rate"]) <= float(rows[0]["catch_rate_hi"])
    img = matplotlib.image.imread(paths["png_path"])
    assert img.shape[0] > 300 and img.shape[1] > 800
    def rows_of(content: str) -> int:
        return sum(c.num_rows for c in rr.chunk.RrdReader(paths["rrd_path"]).stream().filter(content=content))

    assert rows_of("/sweep/catch_rate_pct/**") >= 4  # one value per point (plus the static series styles)
    assert rows_of("/sweep/figure") == 1
    with pytest.raises(OutputExistsError):
        write_outputs(serial_sweep, **paths)
    before = paths["csv_path"].read_bytes()
    with pytest.raises(DatasetError, match="does not exist"):  # a bad target: nothing written, the old CSV kept
        write_outputs(serial_sweep, csv_path=paths["csv_path"], png_path=tmp_path / "no" / "s.png", overwrite=True)
    assert paths["csv_path"].read_bytes() == before


def test_cli_sweep(tmp_path, capsys):
    out = tmp_path / "sweep.json"
    assert main(["sweep", "tennis", "--vary", "sigma_px=1", "--throws", "1", "--quiet", "--json", str(out),
                 "--csv", str(tmp_path / "sweep.csv")]) == 0
    data = json.loads(out.read_text())
    assert data["parameters"] == ["sigma_px"] and len(data["points"]) == 1
    assert "1 points x 1 throws" in capsys.readouterr().out
    assert main(["sweep", "tennis", "--vary", "gain=1,2"]) == 2
    assert "--vary" in capsys.readouterr().err


def test_json_round_trip_replots_without_rerunning(serial_sweep, tmp_path):
    from estim.evaluation.sweep import SweepResult

    back = SweepResult.from_dict(json.loads(json.dumps(serial_sweep.as_dict())))
    assert back.csv_text() == serial_sweep.csv_text()
    with pytest.raises(InvalidInputError, match="not a sweep"):
        SweepResult.from_dict({"parameters": ["sigma_px"]})
