"""The tower task's recording (`estim.recording.tower`) from plain values, read back: its layout, its
entities on the ``step`` timeline, and the checks on what it is given."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim import recording
from estim.errors import InvalidInputError

K = [[400.0, 0.0, 319.5], [0.0, 400.0, 239.5], [0.0, 0.0, 1.0]]
SIZE = (640, 480)


@pytest.fixture
def cameras() -> tuple[estim.Camera, estim.Camera]:
    target = (0.35, 0.0, 0.05)
    return (estim.Camera.look_at(K, (1.2, 0.5, 0.8), target, SIZE, name="left"),
            estim.Camera.look_at(K, (1.2, -0.5, 0.8), target, SIZE, name="right"))


def _view(seen: bool) -> recording.TowerCameraView:
    image = np.zeros((SIZE[1], SIZE[0], 3), dtype=np.uint8)
    image[200:260, 300:340] = 255  # one block
    hull = np.array([[300.0, 200.0], [340.0, 200.0], [340.0, 260.0], [300.0, 260.0], [300.0, 200.0]])
    axis = np.array([[320.0, 200.0], [320.0, 260.0]])
    spots = np.array([[310.0, 150.0], [330.0, 152.0]]) if seen else None
    return recording.TowerCameraView(image, [hull], [axis], np.array([320.0, 180.0]), spots,
                                     None if spots is None else spots.mean(axis=0))


def _step(stage: str, right_seen: bool = True) -> recording.TowerStep:
    return recording.TowerStep(
        stage, (_view(True), _view(right_seen)), np.array([[0.35, 0.0, 0.025], [0.35, 0.1, 0.025]]),
        np.array([0.025, 0.025, 0.025]), np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.38268343, 0.92387953]]),
        np.array([[0.34, 0.0, 0.2], [0.36, 0.0, 0.2]]), np.array([[0.35, 0.0, 0.31], [0.35, 0.0, 0.185]]),
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.4], [0.1, 0.0, 0.4], [0.25, 0.0, 0.4], [0.35, 0.0, 0.4],
                  [0.35, 0.0, 0.2]]))


def test_tower_recording_reads_back_with_its_layout_and_entities(tmp_path, cameras):
    path = tmp_path / "tower.rrd"
    rec = recording.TowerRecording(path)
    points = np.vstack([[c.c_world for c in cameras], [[0.35, 0.0, 0.0]]])
    rec.start(cameras, points)
    rec.log_step(_step("scene"))
    rec.log_step(_step("goto", right_seen=False))
    rec.finish()
    views = {v.name: v for v in recording.blueprint_views(path)}
    assert set(views) == {"left camera", "right camera", "cell (simulator truth, for the viewer only)"}
    assert views["left camera"].origin.strip("/") == "images/left"
    rows = recording.entity_data_rows(path)
    for cam in recording.TOWER_CAMERAS:
        for leaf in ("image", "blobs", "axes", "target"):
            assert rows[f"/images/{cam}/{leaf}"] == 2, (cam, leaf)
    assert rows["/images/left/led_line"] == 2
    assert rows["/images/right/led_line"] == 1  # not seen at the second step: nothing logged there
    for entity in ("blocks", "arm/leds", "arm/rod", "arm/column", "arm/links", "stage"):
        assert rows[f"/world/{entity}"] == 2, entity
    shown = recording.view_entities(path)
    assert "/images/right/image" in shown["right camera"]
    assert "/world/blocks" in shown["cell (simulator truth, for the viewer only)"]


def test_tower_recording_refuses_steps_before_start_and_bad_input(tmp_path, cameras):
    rec = recording.TowerRecording(tmp_path / "early.rrd")
    with pytest.raises(InvalidInputError, match="start"):
        rec.log_step(_step("scene"))
    rec.abort()
    assert not (tmp_path / "early.rrd").exists()
    with pytest.raises(InvalidInputError, match="points_world"):
        recording.tower_blueprint(np.zeros((0, 3)))
    rec = recording.TowerRecording(tmp_path / "one_view.rrd")
    rec.start(cameras, np.zeros((1, 3)))
    bad = _step("scene")
    with pytest.raises(InvalidInputError, match="2 camera views"):
        rec.log_step(recording.TowerStep(bad.stage, bad.views[:1], bad.block_centres_world,  # type: ignore[arg-type]
                                         bad.block_half_sizes_m, bad.block_quaternions_xyzw, bad.leds_world,
                                         bad.rod_world, bad.arm_chain_world))
    rec.abort()
