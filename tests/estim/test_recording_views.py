"""Recordings read back: the default blueprint's views exist, show non-empty entities, one colour per
estimator in every view; files are published whole or not at all; the viewer is reached when spawned."""

from __future__ import annotations

import os
import sys
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

import estim
from estim import recording
from estim.errors import EstimError

K = [[456.2578, 0.0, 175.5991], [0.0, 485.4411, 113.8451], [0.0, 0.0, 1.0]]
SIZE = (320, 240)
N = 20
DT_S = 0.03
PLANE = estim.Plane.x_equals(-3.0)


@pytest.fixture
def rig() -> estim.StereoRig:
    target = (-2.0, -0.6, 1.3)
    return estim.StereoRig(estim.Camera.look_at(K, (1.0, -0.5, 1.1), target, SIZE, name="cam2"),
                           estim.Camera.look_at(K, (1.0, 0.5, 1.1), target, SIZE, name="cam3"))


@pytest.fixture
def throw(rig):
    t = np.arange(N) * DT_S
    p = np.array([0.0, 0.0, 1.0]) + np.outer(t, [-6.3, -1.575, 3.75]) + np.outer(t**2, [0.0, 0.0, -4.91])
    uv = rig.project(p).copy()
    uv[4, 1] = np.nan
    return estim.StereoTrack(t, uv), p


def _series(name: str, p_cross: np.ndarray, t: np.ndarray, offset_m: float) -> recording.EstimateSeries:
    n = t.shape[0]
    c = np.tile(p_cross + [0.0, offset_m, 0.0], (n, 1))
    c[:3] = np.nan  # nothing before frame 3
    cov = np.tile(np.diag([1e-6, 4e-6, 1e-6]), (n, 1, 1))
    return recording.EstimateSeries(name, np.arange(n), t, np.linalg.norm(c - p_cross, axis=1), c, cov)


def _catch_file(tmp_path, rig, throw, images=True) -> Path:
    track, p = throw
    crossing = np.array([-3.0, -0.75, 1.67])
    images_arr = np.zeros((N, 2, SIZE[1], SIZE[0], 3), np.uint8) if images else None
    arm = recording.ArmSeries(np.arange(N), track.t_s, np.tile([[[-3.3, 0.0, 0.0], [-3.2, -0.5, 1.2]]], (N, 1, 1)),
                              np.tile(crossing, (N, 1)), np.tile(crossing, (N, 1)), np.full(N, 0.01))
    return recording.write_catch_recording(
        tmp_path / "catch.rrd", rig, PLANE, track, p, crossing,
        [_series("isam2", crossing, track.t_s, 0.001), _series("ukf", crossing, track.t_s, -0.002)],
        images=images_arr, capture_radius_m=0.03, ball_radius_m=0.03, arms={"isam2": arm}, recording_id="t")


def test_catch_recording_views_are_there_and_not_empty(tmp_path, rig, throw):
    path = _catch_file(tmp_path, rig, throw)
    views = {v.name: v for v in recording.blueprint_views(path)}
    assert {v.kind for v in views.values()} == {"3D", "2D", "TimeSeries"}
    assert {"workspace", "cam2", "cam3", "crossing error [mm]", "detections [px]", "arm to target [mm]"} <= set(views)
    plane_views = [v for v in views.values() if v.origin == "catch_plane"]
    assert len(plane_views) == 2  # the capture circle's scale and the zoom
    shown = recording.view_entities(path)
    for name, entities in shown.items():
        assert any(n > 0 for n in entities.values()), f"view {name!r} shows nothing"
    world = shown["workspace"]
    for entity in ("/world/ground", "/world/catch_plane", "/world/ball/true", "/world/ball/true_crossing",
                   "/world/estimates/isam2/crossing", "/world/estimates/isam2/crossing/cov",
                   "/world/estimates/ukf/crossing", "/world/robot/isam2/links", "/world/cam2/image"):
        assert world.get(entity, 0) > 0, entity
    assert world["/world/estimates/isam2/crossing"] == N - 3  # empty rows before the first estimate
    for view in plane_views:
        for name in ("isam2", "ukf"):
            assert shown[view.name][f"/catch_plane/estimates/{name}"] == N - 3
            assert shown[view.name][f"/catch_plane/estimates/{name}/ellipse"] == N - 3
        assert shown[view.name]["/catch_plane/truth"] == 1 and shown[view.name]["/catch_plane/capture"] == 1
    assert set(shown["crossing error [mm]"]) == {"/plots/crossing_error_mm/isam2", "/plots/crossing_error_mm/ukf"}
    assert len(shown["detections [px]"]) == 4
    for cam in ("cam2", "cam3"):  # images whenever frames were rendered, and the image bounds
        assert shown[cam][f"/world/{cam}/image"] == N + 1  # N images + the pinhole
        assert shown[cam][f"/world/{cam}/image/bounds"] == 1
    # the 3-D view: one grid (Rerun's own hidden, ours fitted to the workspace) and an eye looking at the throw
    (bp,) = rr.chunk.RrdReader(path).blueprints()
    props = {}
    for chunk in rr.chunk.RrdReader(path).stream(store=bp):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("LineGrid3D:", "EyeControls3D:")):
                props[name] = batch.column(name).to_pylist()[-1][0]
    assert props["LineGrid3D:visible"] is False
    lo, hi = recording.workspace_bounds(rig.cam_a.c_world, rig.cam_b.c_world, throw[1])
    assert np.all(np.asarray(props["EyeControls3D:look_target"]) > lo) and np.all(
        np.asarray(props["EyeControls3D:look_target"]) < hi)
    ground = _static_rows(path, "/world/ground")
    assert np.ptp(ground[:, 0]) < 7.0 and np.ptp(ground[:, 1]) < 4.0  # the workspace, not a 10 m floor
    # px and mm never share a plot
    for view in views.values():
        if view.kind == "TimeSeries":
            units = {e.split("/")[2] for e in shown[view.name]}
            assert len(units) == 1, (view.name, units)


def _static_rows(path: Path, entity: str) -> np.ndarray:
    """Every point of the static LineStrips3D of `entity`, (M, 3)."""
    points = []
    for chunk in rr.chunk.RrdReader(path).stream().filter(content=entity):
        if chunk.is_static and chunk.entity_path == entity:
            for row in chunk.to_record_batch().column("LineStrips3D:strips").to_pylist():
                points += [p for strip in row for p in strip]
    return np.array(points)


def _static_color(path: Path, entity: str) -> list:
    colors = []
    for chunk in rr.chunk.RrdReader(path).stream().filter(content=entity):
        batch = chunk.to_record_batch()
        if chunk.is_static and chunk.entity_path == entity:
            colors += [c for name in batch.schema.names if name.endswith(":colors")
                       for c in batch.column(name).to_pylist() if c]
    return colors


def test_one_colour_per_estimator_in_every_view(tmp_path, rig, throw):
    path = _catch_file(tmp_path, rig, throw, images=False)
    for name in ("isam2", "ukf"):
        want = recording.estimator_color(name)
        packed = (want[0] << 24) | (want[1] << 16) | (want[2] << 8) | 255
        for entity in (f"/world/estimates/{name}/crossing", f"/world/estimates/{name}/crossing/cov",
                       f"/catch_plane/estimates/{name}", f"/catch_plane/estimates/{name}/ellipse",
                       f"/plots/crossing_error_mm/{name}"):
            assert _static_color(path, entity) == [[packed]], entity
    assert recording.estimator_color("isam2") != recording.estimator_color("ukf")
    assert recording.estimator_color("isam2") == recording.estimate_color("isam2")


def test_many_estimators_share_out_the_crossing_error_plots(tmp_path, rig, throw):
    """14 estimators (the tennis compare): one plot per model family, together holding each name once."""
    track, p = throw
    crossing = np.array([-3.0, -0.75, 1.67])
    names = ["thesis", "lsq", "kf", "ekf", "ukf", "gtsam", "isam2", "fixed_lag", "ekf_drag", "ukf_drag",
             "gtsam_drag", "isam2_drag", "fixed_lag_drag", "gtsam_known_drag"]
    series = [_series(n, crossing, track.t_s, 1e-4 * i) for i, n in enumerate(names)]
    path = recording.write_catch_recording(tmp_path / "many.rrd", rig, PLANE, track, p, crossing, series,
                                           capture_radius_m=0.03, ball_radius_m=0.03, recording_id="many")
    plots = [v for v in recording.blueprint_views(path) if v.name.startswith("crossing error")]
    assert sorted(v.name for v in plots) == ["crossing error [mm]: drag or spin", "crossing error [mm]: gravity only"]
    shown = sorted(q.rsplit("/", 1)[1] for v in plots for q in v.contents)
    assert shown == sorted(names)
    assert all(len(v.contents) <= 8 for v in plots)
    few = recording.blueprint_views(_catch_file(tmp_path, rig, throw, images=False))
    assert [v.name for v in few if v.name.startswith("crossing error")] == ["crossing error [mm]"]


def test_dataset_view_and_jacnet_views_are_not_empty(tmp_path, rig, throw):
    track, p = throw
    one = recording.write_throw_recording(tmp_path / "one.rrd", rig, track, p_world_true=p, plane=PLANE)
    shown = recording.view_entities(one)
    assert set(shown) == {"workspace", "cam2", "cam3", "detections [px]"}
    assert all(any(n > 0 for n in e.values()) for e in shown.values())

    nodes_p = np.stack(np.meshgrid(np.linspace(-2.2, -1.8, 3), np.linspace(-0.8, -0.4, 3), [1.2, 1.4]),
                       -1).reshape(-1, 3)
    node_c = rig.project(nodes_p).reshape(-1, 4)
    J = np.tile(np.eye(3, 4), (node_c.shape[0], 1, 1))
    rec = recording.JacnetRecorder.open(tmp_path / "j.rrd", rig, rig, node_c, nodes_p, fits=("factor_graph",),
                                        experiments=("table1",))
    rec.log_jacobians(rig, node_c, J, "factor_graph", motor_names=("a", "b", "c"))
    log = rec.positioning_logger(rig, "table1", "factor_graph")
    for i in range(3):
        c = node_c[i] + np.outer([8.0, 1.0, 0.1, 0.01], np.ones(4))
        log(i, node_c[i], c, np.tile(nodes_p[i], (4, 1)), nodes_p[i])
    rec.finish()
    shown = recording.view_entities(tmp_path / "j.rrd")
    assert all(any(n > 0 for n in e.values()) for e in shown.values()), shown
    (plot,) = [name for name in shown if name.startswith("table1")]
    assert set(shown[plot]) == {"/plots/jacnet/table1/factor_graph/median", "/plots/jacnet/table1/factor_graph/worst"}
    values = [v for chunk in rr.chunk.RrdReader(tmp_path / "j.rrd").stream().filter(
        content="/plots/jacnet/table1/factor_graph/median") if not chunk.is_static
        for v in chunk.to_record_batch().column("Scalars:scalars").to_pylist()]
    np.testing.assert_allclose(np.ravel(values), np.log10(np.linalg.norm(np.outer([8.0, 1.0, 0.1, 0.01],
                                                                                   np.ones(4)), axis=1)))


def test_a_failed_recording_leaves_nothing(tmp_path, rig):
    with pytest.raises(RuntimeError, match="boom"):
        with recording.recording_to(tmp_path / "x.rrd", blueprint=recording.default_blueprint(rig)) as rec:
            recording.log_rig(rec, rig)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    rec = recording.new_recording()
    recording.save_recording(rec, tmp_path / "y.rrd")
    assert not (tmp_path / "y.rrd").exists()  # published by finish only
    recording.log_rig(rec, rig)
    recording.abort(rec)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- the viewer
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


@pytest.fixture
def headless_viewer(tmp_path):
    """Rerun's own binary as a headless gRPC receiver on loopback that saves what it receives."""
    port, received = _free_port(), tmp_path / "received.rrd"
    proc = subprocess.Popen([recording.viewer_executable(), "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(received)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, RERUN_APP_ONLY="true"), start_new_session=True)
    try:
        for _ in range(100):
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        else:
            pytest.fail("the headless Rerun receiver did not start")
        yield port, received
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # what the receiver saved, read while it runs
@pytest.mark.parametrize("with_file", [True, False])
def test_spawn_streams_to_the_viewer(tmp_path, rig, throw, no_display, headless_viewer, with_file):
    port, received = headless_viewer
    track, p = throw
    path = tmp_path / "spawned.rrd" if with_file else None
    rec = recording.new_recording(recording_id="spawned")
    assert recording.open_outputs(rec, path, spawn=True, port=port) == path
    recording.log_rig(rec, rig)
    recording.log_stereo_track(rec, rig, track, p_world_true=p)
    recording.finish(rec)
    deadline, got = time.time() + 10, {}
    while time.time() < deadline:
        try:
            got = recording.entity_data_rows(received) if received.exists() else {}
        except RuntimeError:  # read while the receiver writes: the file may end inside a message
            got = {}
        if got.get("/world/ball/true") == N:
            break
        time.sleep(0.2)
    assert got.get("/world/ball/true") == N and got.get("/plots/pixels/cam2/u") == N
    if with_file:
        assert recording.entity_data_rows(path) == got  # the file and the viewer got the same


def test_spawn_without_a_viewer_still_writes_the_file(tmp_path, rig, throw, no_display, caplog):
    port = _free_port()  # nobody listens, and no display to open a window on
    t0 = time.perf_counter()
    rec = recording.new_recording()
    path = recording.open_outputs(rec, tmp_path / "x.rrd", spawn=True, port=port)
    recording.log_rig(rec, rig)
    with caplog.at_level("WARNING", logger="estim.recording.streams"):
        recording.finish(rec)
    assert "no display" in caplog.text and "written completely" in caplog.text
    assert time.perf_counter() - t0 < 5.0  # no 12 s of connection retries
    assert recording.entity_data_rows(path)["/world/cam2"] == 1
    with pytest.raises(EstimError, match="cannot open the Rerun viewer"):
        recording.open_outputs(recording.new_recording(), None, spawn=True, port=port)


def test_catch_with_spawn_and_no_viewer_writes_json_and_recording(tmp_path):
    """`estim demo --spawn` on a machine without a display: the numbers and the file are still written,
    with every estimator asked for in the recording and `catch_rate` a dict also for one throw."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = subprocess.run(
        [sys.executable, "-m", "estim_cli", "catch", "--analytic", "--estimator", "isam2,ukf", "--spawn",
         "--rrd", str(tmp_path / "c.rrd"), "--json", str(tmp_path / "c.json")],
        capture_output=True, text=True, env=env, timeout=240)
    assert out.returncode == 0, out.stderr
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", recording.DEFAULT_VIEWER_PORT)) != 0:  # no viewer of someone else's there
            assert "the Rerun viewer could not be reached" in out.stderr
    import json

    report = json.loads((tmp_path / "c.json").read_text())
    assert set(report["catch_rate"]) == {"isam2", "ukf"}
    assert all(0.0 <= v <= 1.0 for v in report["catch_rate"].values())
    rows = recording.entity_data_rows(tmp_path / "c.rrd")
    for name in ("isam2", "ukf", "thesis"):
        assert rows.get(f"/plots/crossing_error_mm/{name}", 0) > 0, name
    assert rows.get("/world/estimates/ukf/crossing", 0) > 0
