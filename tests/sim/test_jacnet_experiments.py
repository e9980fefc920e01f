"""The Valencia 1996 experiments (`sim.jacnet_experiments`): Tables I and II, camera bump, storage, recording."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun as rr

from estim.errors import InvalidInputError
from estim import recording
from estim.recording import jacnet_image_points
from sim.jacnet_experiments import PAPER, box_centres, bumped_cameras, central_half, run_experiments
from sim.workcell import GridSpec, default_cameras


@pytest.fixture(scope="module")
def rrd_path(tmp_path_factory):
    return tmp_path_factory.mktemp("jacnet") / "jacnet.rrd"


@pytest.fixture(scope="module")
def report(rrd_path):
    # quick: the paper's grid in analytic mode, both fits, no 43,520-node scale case (~7 s)
    return run_experiments("both", seed=0, quick=True, progress=False, rrd=rrd_path)


def test_box_centres_and_the_central_half():
    grid = GridSpec()
    p = box_centres(grid)
    assert p.shape == (4 * 16 * 7, 3)
    np.testing.assert_allclose(p.min(axis=0), [0.275, -0.375, 0.075])
    np.testing.assert_allclose(p.max(axis=0), [0.425, 0.375, 0.375])
    central = central_half(p, grid)
    assert central.sum() == p.shape[0] // 2
    centre = np.array([0.35, 0.0, 0.225])
    half = np.array([0.1, 0.4, 0.175])
    d = np.abs((p - centre) / half).max(axis=1)
    assert d[central].max() <= d[~central].min()  # zone 1 is a central parallelepiped


def test_bumped_cameras_turn_by_the_bump_and_stay_in_place():
    cams = default_cameras()
    bumped = bumped_cameras(cams, 10.0, -10.0)
    for a, b in zip(cams, bumped):
        np.testing.assert_allclose(a.c_world, b.c_world)
        cos = np.clip((np.trace(a.T_world_cam[:3, :3].T @ b.T_world_cam[:3, :3]) - 1) / 2, -1, 1)
        assert 10.0 < np.degrees(np.arccos(cos)) < 15.0  # yaw and pitch of 10 deg: ~14 deg in all
        np.testing.assert_array_equal(a.K, b.K)


def test_image_points_of_the_three_visual_coordinates():
    uv = jacnet_image_points(np.array([[10.0, 20.0, 5.0]]))
    np.testing.assert_allclose(uv, [[[10.0, 5.0], [20.0, 5.0]]])
    np.testing.assert_allclose(jacnet_image_points(np.arange(4.0)), [[0.0, 1.0], [2.0, 3.0]])
    with pytest.raises(InvalidInputError, match="cannot draw"):
        jacnet_image_points(np.zeros((2, 5)))


def test_tables_have_finite_numbers_and_errors_shrink_with_cycles(report):
    assert report.n_nodes == 680 and report.mode == "analytic" and report.scale is None
    assert 1.5 < report.mm_per_px < 2.5  # "1 px ~ 2 mm"
    for f in report.fits:
        t = f.table
        assert t.n_points == 448 and t.n_failed == 0
        for zone in ("all", "central", "outer"):
            assert np.isfinite(t.mean_mm(zone)).all() and np.isfinite(t.std_mm(zone)).all()
        mean = t.mean_mm()
        assert mean[1] < mean[0] and mean[2] <= mean[1] + 0.1  # after 1 cycle: at the repeatability floor
        assert mean[2] <= report.mm_per_px  # within one pixel's worth of distance
        assert (np.nanmean(t.errors_px, axis=0)[1:] < np.nanmean(t.errors_px, axis=0)[0]).all()


def test_factor_graph_has_the_lower_open_loop_error(report):
    fd, fg = report.fit("finite_difference"), report.fit("factor_graph")
    assert fg.table.mean_mm()[0] < fd.table.mean_mm()[0]


def test_camera_bump_converges_within_five_cycles_on_nearly_all_points(report):
    # The paper: <= 5 cycles on all 25. Here one or two of the 25 need a 6th on most seeds (seeds
    # 0-5: 0-2 points, both fits): the slowest points shrink their error by only ~0.55 per cycle.
    for f in report.fits:
        b = f.bump
        assert b.n_points == PAPER["bump_points"]
        assert np.mean(b.shift_px) > 50.0  # the bump moves the targets by tens of pixels
        assert b.converged.all() and b.max_cycles_used <= 7, b.cycles
        assert (b.cycles > PAPER["bump_max_cycles"]).sum() <= 2 and np.median(b.cycles) <= 4, b.cycles
        assert (b.final_error_px < 3.0).all() and np.isfinite(b.final_error_mm).all()


def test_storage_is_below_the_papers(report):
    for f in report.fits:
        assert f.network.nbytes_per_node == 60 <= PAPER["bytes_per_node"]
        assert f.network.nbytes_per_node * f.network.n_nodes < PAPER["total_bytes"]
        assert 0 < f.file_bytes < PAPER["total_bytes"]


def test_report_json_has_the_expected_keys(report):
    d = json.loads(json.dumps(report.as_dict(), allow_nan=False))
    assert {"seed", "mode", "grid_shape", "n_nodes", "n_box_centres", "mm_per_px", "paper", "fits", "scale",
            "checks", "notes", "elapsed_s"} <= set(d)
    assert set(d["fits"]) == {"finite_difference", "factor_graph"}
    fg = d["fits"]["factor_graph"]
    assert {"all", "central", "outer", "n_points"} <= set(fg["table"])
    assert len(fg["table"]["all"]["mean_mm"]) == 3 and len(fg["table"]["central"]["std_mm"]) == 3
    assert len(fg["bump"]["cycles"]) == 25 and fg["bytes_per_node"] == 60
    assert d["scale"] is None
    for name, ok in d["checks"].items():  # each check says what the numbers say
        if ": bump <=" in name:
            fit = report.fit(name.split(":")[0])
            assert ok == bool(fit.bump.converged.all() and fit.bump.max_cycles_used <= PAPER["bump_max_cycles"])
        else:
            assert ok, name
    text = report.table()
    for needle in ("Table I", "Table II", "3.41", "2.407", "Camera bump", "Storage", "finite_difference",
                   "factor_graph"):
        assert needle in text


def test_recording_reads_back(report, rrd_path):
    assert rrd_path.stat().st_size > 0
    stream = rr.chunk.RrdReader(rrd_path).stream()

    def rows(content: str) -> int:  # temporal rows (the drawing style is one static row besides)
        return sum(c.num_rows for c in rr.chunk.RrdReader(rrd_path).stream().filter(content=content)
                   if not c.is_static)

    assert stream is not None
    data = recording.entity_data_rows(rrd_path)
    assert data["/world/jacnet/nodes"] >= 1
    assert data["/world/left/image/jacnet/nodes"] >= 1
    for fit in ("finite_difference", "factor_graph"):
        for motor in ("column", "shoulder", "elbow"):
            assert data[f"/world/right/image/jacnet/J_{fit}/{motor}"] >= 1
        # 5 logged Table I runs, 3 measurements each, on the cycle timeline
        assert rows(f"/world/jacnet/table1_{fit}/0/tool") == 3
        assert rows(f"/world/left/image/jacnet/table1_{fit}/4/c") == 3
        # the log10 errors per cycle over the logged runs: median and worst
        assert rows(f"/plots/jacnet/table1/{fit}/median") == 3 and rows(f"/plots/jacnet/table1/{fit}/worst") == 3
        cycles = report.fit(fit).bump.cycles
        assert rows(f"/world/jacnet/bump_{fit}/0/tool") == cycles[0] + 1
        assert rows(f"/world/left_bumped/image/jacnet/bump_{fit}/0/c") == cycles[0] + 1


def test_bad_arguments_raise():
    with pytest.raises(InvalidInputError, match="fit must be"):
        run_experiments("kalman", progress=False)
    with pytest.raises(InvalidInputError, match="mode must be"):
        run_experiments(mode="raytraced", progress=False)
    with pytest.raises(InvalidInputError, match="n_bump_points"):
        run_experiments(n_bump_points=0, progress=False)
