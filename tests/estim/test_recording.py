"""Rerun recordings: write a real throw to an .rrd file and read it back with rr.chunk."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

import estim
from estim import recording
from estim.errors import DatasetError, InvalidInputError, OutputExistsError

K2 = [[456.2578, 0.0, 175.5991], [0.0, 485.4411, 113.8451], [0.0, 0.0, 1.0]]
SIZE = (320, 240)
N_FRAMES = 20
DT_S = 0.03
DROPOUTS = {(3, 0), (7, 1), (11, 0), (11, 1)}  # (frame, camera) without a detection


@pytest.fixture(autouse=True)
def _rerun_config(tmp_path_factory, monkeypatch):
    # The Rerun CLI/SDK writes ~/.config/rerun on first use: keep it out of $HOME.
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.mktemp("xdg_config")))


@pytest.fixture
def rig() -> estim.StereoRig:
    target = (-2.0, -0.6, 1.3)
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), target, SIZE, name="cam2")
    cam3 = estim.Camera.look_at(K2, (1.0, 0.5, 1.1), target, SIZE, name="cam3")
    return estim.StereoRig(cam2, cam3)


@pytest.fixture
def throw(rig):
    t = np.arange(N_FRAMES) * DT_S
    p = (np.array([0.0, 0.0, 1.0]) + np.outer(t, [-6.3, -1.575, 3.75]) + np.outer(t**2, [0.0, 0.0, -4.91]))
    uv = rig.project(p).copy()
    assert np.isfinite(uv).all()
    for k, c in DROPOUTS:
        uv[k, c] = np.nan
    return estim.StereoTrack(t, uv), p


def _disc_image(uv: np.ndarray, size=SIZE, radius_px=4) -> np.ndarray:
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    if np.isfinite(uv).all():
        vv, uu = np.mgrid[0:h, 0:w]
        img[(uu - uv[0]) ** 2 + (vv - uv[1]) ** 2 <= radius_px**2] = (0, 127, 0)
    return img


def _images(track: estim.StereoTrack) -> list[list[np.ndarray]]:
    return [[_disc_image(track.uv_px[k, c]) for c in range(2)] for k in range(track.n_frames)]


def _rows(path: Path) -> tuple[dict[str, int], dict[str, int]]:
    """(temporal rows, static rows) per entity path of the file's recording store."""
    temporal, static = defaultdict(int), defaultdict(int)
    for chunk in rr.chunk.RrdReader(path).stream():
        (static if chunk.is_static else temporal)[chunk.entity_path] += chunk.num_rows
    return dict(temporal), dict(static)


def _column(path: Path, entity: str, component: str) -> list:
    """All values of one component of one entity, in (frame) order."""
    rows = []
    for chunk in rr.chunk.RrdReader(path).stream().filter(content=entity):
        batch = chunk.to_record_batch()
        if component in batch.schema.names:
            frames = batch.column("frame").to_pylist() if "frame" in batch.schema.names else [None] * batch.num_rows
            rows += zip(frames, batch.column(component).to_pylist())
    rows.sort(key=lambda r: -1 if r[0] is None else r[0])
    return [v for _, v in rows]


def _write(tmp_path: Path, rig, track, p, images=True, **kw) -> Path:
    path = tmp_path / "throw.rrd"
    rec = recording.new_recording("estim-test", recording_id="test-throw")
    recording.save_recording(rec, path, blueprint=recording.default_blueprint(rig), **kw)
    recording.log_rig(rec, rig, plane=estim.Plane.x_equals(-3.0), ground_size_m=4.0)
    recording.log_stereo_track(rec, rig, track, images=_images(track) if images else None,
                               p_world_true=p, ball_radius_m=0.03)
    recording.finish(rec)
    return path


def test_recording_entities_and_row_counts(tmp_path, rig, throw):
    track, p = throw
    path = _write(tmp_path, rig, track, p)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["throw.rrd"]

    reader = rr.chunk.RrdReader(path)
    (store,) = reader.recordings()
    assert (store.application_id, store.recording_id) == ("estim-test", "test-throw")

    temporal, static = _rows(path)
    # static scene
    assert static["/world"] == 1
    for cam in ("cam2", "cam3"):
        assert static[f"/world/{cam}"] == 1  # Transform3D
        assert static[f"/world/{cam}/image"] == 1  # Pinhole
    assert static["/world/ball/true_path"] == 1
    assert static["/world/ground"] == 1
    assert static["/world/catch_plane"] == 1 and static["/world/catch_plane/outline"] == 1
    # per frame: one row per frame, missing detections included (empty, not dropped)
    assert temporal["/world/ball/true"] == N_FRAMES
    for cam in ("cam2", "cam3"):
        assert temporal[f"/world/{cam}/image"] == N_FRAMES  # images
        assert temporal[f"/world/{cam}/image/detection"] == N_FRAMES
        assert temporal[f"/plots/pixels/{cam}/u"] == N_FRAMES
        assert temporal[f"/plots/pixels/{cam}/v"] == N_FRAMES
    assert "/world/ball/true_path" not in temporal
    for cam in ("cam2", "cam3"):
        assert static[f"/world/{cam}/image/bounds"] == 1  # the image border, also without images

    # the stored transform is T_world_cam (camera -> world), the pinhole is K with RDF
    cam2 = rig.cam_a
    (translation,) = _column(path, "/world/cam2", "Transform3D:translation")
    np.testing.assert_allclose(translation[0], cam2.c_world, atol=1e-6)
    (mat,) = _column(path, "/world/cam2", "Transform3D:mat3x3")
    # Rerun stores Mat3x3 column-major
    np.testing.assert_allclose(np.reshape(mat[0], (3, 3)).T, cam2.T_world_cam[:3, :3], atol=1e-6)
    (k_flat,) = _column(path, "/world/cam2/image", "Pinhole:image_from_camera")
    np.testing.assert_allclose(np.reshape(k_flat[0], (3, 3)).T, cam2.K, rtol=1e-6)
    (res,) = _column(path, "/world/cam2/image", "Pinhole:resolution")
    assert res == [[320.0, 240.0]]

    # timelines
    for chunk in rr.chunk.RrdReader(path).stream().filter(content="/world/ball/true"):
        if not chunk.is_static:
            assert sorted(chunk.timeline_names) == ["frame", "time"]  # no wall-clock log_time
    positions = _column(path, "/world/ball/true", "Points3D:positions")
    np.testing.assert_allclose(np.array([row[0] for row in positions]), p, atol=1e-5)


def test_blueprint_is_stored(tmp_path, rig, throw):
    track, p = throw
    path = _write(tmp_path, rig, track, p, images=False)
    reader = rr.chunk.RrdReader(path)
    (bp,) = reader.blueprints()
    assert bp.application_id == "estim-test"
    origins, kinds = [], []
    for chunk in reader.stream(store=bp):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins += batch.column("ViewBlueprint:space_origin").to_pylist()
            kinds += batch.column("ViewBlueprint:class_identifier").to_pylist()
    views = sorted(zip((o[0] for o in origins), (k[0] for k in kinds)))
    assert views == [("plots/pixels", "TimeSeries"), ("world", "3D"), ("world/cam2/image", "2D"),
                     ("world/cam3/image", "2D")]


def test_nan_detections_are_empty_never_nan(tmp_path, rig, throw):
    track, p = throw
    path = _write(tmp_path, rig, track, p, images=False)
    temporal, _ = _rows(path)
    for c, cam in enumerate(("cam2", "cam3")):
        det = _column(path, f"/world/{cam}/image/detection", "Points2D:positions")
        assert len(det) == N_FRAMES
        for k, row in enumerate(det):
            if (k, c) in DROPOUTS:
                assert row == []  # cleared, not NaN
            else:
                assert len(row) == 1
                np.testing.assert_allclose(row[0], track.uv_px[k, c], atol=1e-3)
        for j, coord in enumerate("uv"):
            series = _column(path, f"/plots/pixels/{cam}/{coord}", "Scalars:scalars")
            assert len(series) == N_FRAMES
            for k, row in enumerate(series):
                assert row == [] if (k, c) in DROPOUTS else row == pytest.approx([track.uv_px[k, c, j]])
    # no NaN anywhere in any float column of the recording
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("Points", "Scalars", "LineStrips")):
                values = np.array(_flatten(batch.column(name).to_pylist()), dtype=float)
                assert np.isfinite(values).all(), f"{chunk.entity_path} {name}"


def _flatten(x):
    if isinstance(x, (list, tuple)):
        return [v for item in x for v in _flatten(item)]
    return [x] if isinstance(x, (int, float)) else []


def test_existing_file_is_not_overwritten(tmp_path, rig, throw):
    track, p = throw
    path = tmp_path / "throw.rrd"
    path.write_bytes(b"keep me")
    rec = recording.new_recording()
    with pytest.raises(OutputExistsError, match="throw.rrd"):
        recording.save_recording(rec, path)
    assert path.read_bytes() == b"keep me"
    # with overwrite=True it is replaced by a valid recording
    _write(tmp_path, rig, track, p, images=False, overwrite=True)
    assert _rows(path)[0]["/world/ball/true"] == N_FRAMES


def test_bad_paths_and_inputs_raise(tmp_path, rig, throw):
    track, _ = throw
    rec = recording.new_recording()
    with pytest.raises(InvalidInputError, match=r"\.rrd"):
        recording.save_recording(rec, tmp_path / "x.txt")
    with pytest.raises(DatasetError, match="does not exist"):
        recording.save_recording(rec, tmp_path / "missing" / "x.rrd")
    bad = estim.Camera(rig.cam_a.K, rig.cam_a.T_world_cam, SIZE, name="cam 2")
    with pytest.raises(InvalidInputError, match="entity path"):
        recording.log_rig(rec, [bad])
    with pytest.raises(InvalidInputError, match="unique"):
        recording.log_rig(rec, [rig.cam_a, rig.cam_a])
    with pytest.raises(InvalidInputError, match="shape"):
        recording.log_frame(rec, 0, 0.0, rig, track.uv_px[0], images=[np.zeros((10, 10, 3), np.uint8), None])
    with pytest.raises(InvalidInputError, match="one entry per frame"):
        recording.log_stereo_track(rec, rig, track, images=[None])


def test_write_throw_recording_and_several_throws(tmp_path, rig, throw):
    track, p = throw
    one = recording.write_throw_recording(tmp_path / "one.rrd", rig, track, p_world_true=p, recording_id="one")
    assert _rows(one)[0]["/world/ball/true"] == N_FRAMES
    with pytest.raises(OutputExistsError, match="already exists"):
        recording.write_throw_recording(one, rig, track)

    path = tmp_path / "many.rrd"
    rec = recording.new_recording(recording_id="many")
    recording.save_recording(rec, path, blueprint=recording.default_blueprint(rig))
    recording.log_rig(rec, rig)
    for k in range(3):
        recording.log_stereo_track(rec, rig, track, p_world_true=p + [0.0, 0.1 * k, 0.0], throw=k)
    recording.finish(rec)
    temporal, static = _rows(path)
    assert temporal["/world/ball/true"] == 3 * N_FRAMES
    assert temporal["/world/ball/true_path"] == 3  # one path per throw, on the throw timeline
    assert "/world/ball/true_path" not in static and "/world/ground" not in static
    throws = []
    for chunk in rr.chunk.RrdReader(path).stream().filter(content="/world/ball/true"):
        if chunk.is_static:
            continue  # the drawing style (radius, colour), once
        assert sorted(chunk.timeline_names) == ["frame", "throw", "time"]
        throws += chunk.to_record_batch().column("throw").to_pylist()
    assert sorted(set(throws)) == [0, 1, 2]
