"""Analytic detections (projection + seeded corruption) and detections from rendered images."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.errors import InvalidInputError
from sim.analytic import analytic_track, corrupt_track, track_from_images, visible_projection
from sim.world import BallSpec, ThrowWorld

PERIOD_S = 0.03
_THETA, _PHI = np.deg2rad(30.0), np.arctan(4.0)
V0 = 7.5 * np.array([-np.cos(_THETA) * np.sin(_PHI), -np.cos(_THETA) * np.cos(_PHI), np.sin(_THETA)])
P0 = np.array([0.0, 0.0, 1.0])


# The shared `rig` fixture (the lund2002 aim) sees the whole thesis throw.
FIRST_SEEN = 0


def thesis_positions(n: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * PERIOD_S
    return P0 + V0 * t[:, None] + 0.5 * np.array([0.0, 0.0, -9.82]) * t[:, None] ** 2, t  # eq. 4.7-4.9 (Lund 2002)


def visible_cloud(rig: estim.StereoRig, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n points that both cameras see, and their times."""
    p, _ = thesis_positions(20)
    rng = np.random.default_rng(seed)
    pts = p[rng.integers(FIRST_SEEN + 1, 20, n)] + rng.normal(0.0, 0.02, (n, 3))
    return pts, np.arange(n) * PERIOD_S


def test_noise_free_track_is_the_projection(rig):
    p, t = thesis_positions(20)
    track = analytic_track(rig, p, t, np.random.default_rng(0))
    assert isinstance(track, estim.StereoTrack)
    np.testing.assert_array_equal(track.both_detected, t >= FIRST_SEEN * PERIOD_S - 1e-9)
    np.testing.assert_allclose(track.uv_px[FIRST_SEEN:], rig.project(p[FIRST_SEEN:]), atol=1e-12)
    np.testing.assert_array_equal(track.t_s, t)


def test_noise_has_the_requested_std(rig):
    p, t = visible_cloud(rig, 5000, seed=1)
    track = analytic_track(rig, p, t, np.random.default_rng(2), sigma_px=0.7)
    err = (track.uv_px - rig.project(p)).reshape(-1, 4)
    # 5000 samples per coordinate: the sample std is within 3 % of sigma (about 4 standard errors)
    np.testing.assert_allclose(err.std(axis=0), 0.7, rtol=0.03)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.04)


def test_dropouts_happen_at_the_requested_rate(rig):
    p, t = visible_cloud(rig, 4000, seed=3)
    track = analytic_track(rig, p, t, np.random.default_rng(4), dropout_probability=0.2)
    missing = ~track.detected
    assert missing.mean() == pytest.approx(0.2, abs=0.015)
    assert abs(np.corrcoef(missing[:, 0], missing[:, 1])[0, 1]) < 0.05  # independent per camera
    np.testing.assert_allclose(track.uv_px[~missing], rig.project(p)[~missing])


def test_outliers_are_uniform_over_the_image(rig):
    p, t = visible_cloud(rig, 4000, seed=5)
    track = analytic_track(rig, p, t, np.random.default_rng(6), sigma_px=0.5, outlier_probability=0.1)
    err = np.linalg.norm(track.uv_px - rig.project(p), axis=2)
    outlier = err > 5.0  # 10 sigma: no Gaussian sample gets there
    assert outlier.mean() == pytest.approx(0.1, abs=0.015)
    uv_out = track.uv_px[outlier]
    assert (uv_out >= -0.5).all() and (uv_out[:, 0] <= 319.5).all() and (uv_out[:, 1] <= 239.5).all()
    np.testing.assert_allclose(uv_out.mean(axis=0), [159.5, 119.5], atol=8.0)  # uniform: mean at the centre


def test_nan_outside_the_image_and_behind_the_camera(rig):
    cam = rig.cam_a
    inside = cam.back_project((160.0, 120.0), 2.0)
    left_of_image = cam.back_project((-20.0, 120.0), 2.0)
    behind = cam.c_world - 2.0 * cam.T_world_cam[:3, 2]
    p = np.stack([inside, left_of_image, behind, np.full(3, np.nan)])
    track = analytic_track(rig, p, np.arange(4) * PERIOD_S, np.random.default_rng(7), sigma_px=1.0,
                           outlier_probability=0.5)
    assert track.detected[0, 0]
    assert not track.detected[1:, 0].any()
    assert not track.detected[3].any()  # a frame without the ball (NaN row)


def test_points_beyond_the_lens_fold_are_not_seen(distorted_rig):
    cam = distorted_rig.cam_a  # k3 < 0: the polynomial folds back at large angles
    direction_cam = np.array([2.5, 0.25, 1.0])  # 68 deg off axis, far outside the 19 deg half-field
    p = cam.c_world + cam.T_world_cam[:3, :3] @ direction_cam
    assert np.isnan(cam.project(p)).all()  # estim's camera knows it is beyond the fold
    assert np.isnan(visible_projection(cam, p[None])).all()
    near = cam.back_project((300.0, 20.0), 2.0)
    np.testing.assert_allclose(visible_projection(cam, near[None])[0], [300.0, 20.0], atol=1e-6)


def test_same_seed_same_track_other_seed_other_track(rig):
    p, t = thesis_positions(20)
    kw = dict(sigma_px=0.5, dropout_probability=0.1, outlier_probability=0.05)
    a = analytic_track(rig, p, t, np.random.default_rng(11), **kw)
    b = analytic_track(rig, p, t, np.random.default_rng(11), **kw)
    c = analytic_track(rig, p, t, np.random.default_rng(12), **kw)
    np.testing.assert_array_equal(a.uv_px, b.uv_px)
    assert not np.array_equal(a.uv_px, c.uv_px, equal_nan=True)


def test_bad_analytic_inputs_name_the_argument(rig):
    p, t = thesis_positions(5)
    rng = np.random.default_rng(0)
    half_nan = p.copy()
    half_nan[2, 1] = np.nan
    cases = [
        ((rig, half_nan, t, rng), {}, "p_world"),
        ((rig, p[:4], t, rng), {}, "p_world"),
        ((rig, p, t, rng), {"sigma_px": -1.0}, "sigma_px"),
        ((rig, p, t, rng), {"dropout_probability": 1.5}, "dropout_probability"),
        ((rig, p, t, rng), {"outlier_probability": -0.1}, "outlier_probability"),
        ((rig, p, t, 42), {}, "rng"),
        ((rig.cam_a, p, t, rng), {}, "rig"),
    ]
    for args, kwargs, name in cases:
        with pytest.raises(InvalidInputError, match=name):
            analytic_track(*args, **kwargs)


def test_rendered_track_agrees_with_the_analytic_one(rig):
    ball = BallSpec.lund2002()
    with ThrowWorld(ball, rig) as world:
        flight = world.throw(P0, V0, PERIOD_S, 20)
    rendered = track_from_images(flight.images, flight.t_s, ball.rgb)
    analytic = analytic_track(rig, flight.p_world, flight.t_s, np.random.default_rng(0))
    seen = slice(FIRST_SEEN, None)
    assert rendered.both_detected[seen].all() and analytic.both_detected[seen].all()
    assert np.abs(rendered.uv_px[seen] - analytic.uv_px[seen]).max() <= 0.3
    # frames 0-1: the ball is wholly off camera a's image in both; frame 2 is cut by the edge


def test_rendered_track_with_prediction_and_missing_ball(rig):
    ball = BallSpec.lund2002()
    with ThrowWorld(ball, rig) as world:
        flight = world.throw(P0, V0, PERIOD_S, FIRST_SEEN + 2)
    images = flight.images[FIRST_SEEN:].copy()
    t = flight.t_s[FIRST_SEEN:]
    images[1, 1] = 255  # camera b loses the ball in frame 1
    images[0, 0, 5:35, 5:35] = ball.rgb  # a bigger decoy (900 px): it wins without a prediction
    predicted = rig.project(flight.p_world[FIRST_SEEN:])
    track = track_from_images(images, t, ball.rgb, predicted_uv_px=predicted)
    np.testing.assert_array_equal(track.detected, [[True, True], [True, False]])
    assert np.abs(track.uv_px[0, 0] - predicted[0, 0]).max() < 0.3
    np.testing.assert_allclose(track_from_images(images, t, ball.rgb).uv_px[0, 0], [19.5, 19.5])


def test_bad_image_stacks_are_refused():
    t = np.arange(2) * PERIOD_S
    with pytest.raises(InvalidInputError, match="images"):
        track_from_images(np.zeros((2, 2, 4, 4, 3), dtype=np.float32), t, (0, 127, 0))
    with pytest.raises(InvalidInputError, match="images"):
        track_from_images(np.zeros((2, 0, 4, 4, 3), dtype=np.uint8), t, (0, 127, 0))  # no camera (3 is fine)
    with pytest.raises(InvalidInputError, match="images"):
        track_from_images(np.zeros((3, 2, 4, 4, 3), dtype=np.uint8), t, (0, 127, 0))
    with pytest.raises(InvalidInputError, match="predicted_uv_px"):
        track_from_images(np.zeros((2, 2, 4, 4, 3), dtype=np.uint8), t, (0, 127, 0), predicted_uv_px=np.zeros((2, 2)))


def test_corrupt_track_is_the_analytic_corruption(rig):
    p, t = thesis_positions(20)
    clean = analytic_track(rig, p, t, np.random.default_rng(0))
    kw = dict(sigma_px=0.5, dropout_probability=0.1, outlier_probability=0.05)
    corrupted = corrupt_track(clean, rig, np.random.default_rng(3), **kw)
    np.testing.assert_array_equal(corrupted.uv_px, analytic_track(rig, p, t, np.random.default_rng(3), **kw).uv_px)
    np.testing.assert_array_equal(clean.uv_px, analytic_track(rig, p, t, np.random.default_rng(0)).uv_px)  # input kept
    with pytest.raises(InvalidInputError, match="track"):
        corrupt_track(clean.uv_px, rig, np.random.default_rng(0))
