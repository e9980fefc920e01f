"""Geometry against hostile input: the lens fold over the whole distortion
model, printed poses, planes with extreme normals, and arguments of the wrong type."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import estim
from estim.geometry import distortion
from tests.conftest import K2

STRONG_TANGENTIAL = (-0.06, 0.0, 0.16, 0.0, 0.0)


def _first_fold_radius(dist, n_dirs=720, r_max=3.0, n_r=3001):
    """The smallest radius where det d(x_d, y_d)/d(x, y) reaches 0, on a fine polar grid."""
    best = np.inf
    r = np.linspace(0.0, r_max, n_r)
    for theta in np.array_split(np.linspace(0.0, 2 * np.pi, n_dirs, endpoint=False), 8):
        x, y = np.cos(theta)[:, None] * r, np.sin(theta)[:, None] * r
        _, _, j00, j01, j10, j11 = distortion.distort_jacobian_xy(x, y, np.array(dist))
        folded = j00 * j11 - j01 * j10 <= 0
        if folded.any():
            best = min(best, r[np.argmax(folded, axis=1)][folded.any(axis=1)].min())
    return best


@pytest.mark.parametrize("dist", [STRONG_TANGENTIAL, (-0.25, 0.08, 0.001, -0.0005, -0.01), (0.0, 0.0, 0.0, 0.05, 0.0),
                                  (-0.3, 0.0, 0.0, 0.0, 0.0)])
def test_unfolded_disc_covers_the_whole_model(dist):
    r_fold = _first_fold_radius(dist)
    r = np.sqrt(distortion.max_radius_sq(np.array(dist)))
    # no fold inside the disc, and the disc reaches the fold (to the grid's resolution)
    assert r <= r_fold and r >= 0.99 * min(r_fold, 3.0) or (np.isinf(r_fold) and r > 3.0)


def test_strong_tangential_distortion_gives_the_right_ray():
    cam = estim.Camera(K2, np.eye(4), (320, 240), dist=STRONG_TANGENTIAL)
    # beyond the tangential fold (y ~ -1.04) but inside the radial-only one (r ~ 2.36):
    # such points used to land inside the image
    beyond = np.array([[-0.42, -1.71, 1.0], [0.41, -1.73, 1.0], [0.0, -1.2, 1.0]])
    assert np.isnan(cam.project(beyond)).all()
    rng = np.random.default_rng(1)
    d = np.column_stack([rng.uniform(-2.3, 2.3, 50000), rng.uniform(-2.3, 2.3, 50000), np.ones(50000)])
    uv = cam.project(d)
    seen = cam.in_image(uv)
    assert seen.sum() > 500
    ray = cam.ray_world(uv[seen])
    np.testing.assert_allclose(ray, d[seen] / np.linalg.norm(d[seen], axis=1, keepdims=True), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(u=st.floats(-0.5, 319.5), v=st.floats(-0.5, 239.5),
       dist=st.sampled_from([STRONG_TANGENTIAL, (-0.25, 0.08, 0.001, -0.0005, -0.01), (-0.2, 0.05, -0.001, 0.0008, 0)]))
def test_undistortion_round_trip_to_1e_12_px(u, v, dist):
    cam = estim.Camera(K2, np.eye(4), (320, 240), dist=dist)
    uv = np.array([[u, v]])
    assert np.abs(cam.distort_px(cam.undistort_px(uv)) - uv).max() <= 1e-12


def test_undistortion_refuses_pixels_without_an_unfolded_preimage():
    cam = estim.Camera(K2, np.eye(4), (320, 240), dist=(-0.3, 0.0, 0.0, 0.0, 0.0))
    # r_d peaks at 2/3 r_fold (k1 = -0.3: r_fold^2 = 1/0.9): farther pixels have no preimage
    far = cam._pixels_from_normalised(np.array([[1.0, 0.0]]))
    with pytest.raises(estim.ConvergenceError, match=r"uv_px\[0\]"):
        cam.undistort_px(far)
    T_b = np.eye(4)
    T_b[0, 3] = 1.0
    rig = estim.StereoRig(cam, estim.Camera(K2, T_b, (320, 240), name="b"))
    uv = np.stack([far[0], [160.0, 120.0]])[None]
    with pytest.raises(estim.GeometryError, match="lens model is invertible"):
        estim.triangulate(rig, uv, "linear")
    assert np.isnan(estim.triangulate(rig, uv, "optimal", on_degenerate="nan")).all()


THESIS_RT_CAM2 = np.array([[0.2065, 0, 0.9785, 1.0], [0.9785, 0, -0.2065, -0.5], [0, 1, 0, 1.1]])  # eq. 4.10


def test_printed_thesis_pose_is_the_nearest_rotation():
    R = THESIS_RT_CAM2[:, :3]
    assert 5e-5 < np.abs(R.T @ R - np.eye(3)).max() < 1e-3          # printed to 4 decimals
    cam = estim.Camera.from_opengl_pose(K2, THESIS_RT_CAM2, (320, 240), name="cam2")
    R_cv = cam.T_world_cam[:3, :3]
    np.testing.assert_allclose(R_cv.T @ R_cv, np.eye(3), atol=1e-12)
    U, _, Vt = np.linalg.svd(R)
    np.testing.assert_allclose(R_cv, U @ Vt @ np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(R_cv @ np.diag([1.0, -1.0, -1.0]), R, atol=1e-4)   # within the printing
    np.testing.assert_allclose(cam.c_world, [1.0, -0.5, 1.1])


@pytest.mark.parametrize(
    ("Rt", "message"),
    [
        (THESIS_RT_CAM2 * np.array([1.01, 1, 1, 1]), "not a rotation"),             # 2e-2 off: beyond the tolerance
        (THESIS_RT_CAM2 * np.array([-1.0, 1, 1, 1]), "det R"),                     # a reflection
        (np.zeros((3, 3)), "shape"),
        ("Rt", "Rt must be numeric"),
        (np.full((3, 4), np.nan), "NaN"),
        (np.vstack([THESIS_RT_CAM2, [1, 0, 0, 1]]), "last row"),
    ],
)
def test_bad_opengl_poses_are_refused(Rt, message):
    with pytest.raises(estim.InvalidInputError, match=message):
        estim.Camera.from_opengl_pose(K2, Rt, (320, 240))


@pytest.mark.parametrize(("normal", "expected"), [((1e200, 1e200, 0.0), (2**-0.5, 2**-0.5, 0.0)),
                                                  ((1e-200, 0.0, 0.0), (1.0, 0.0, 0.0)),
                                                  ((1e308, 1e308, 1e308), (3**-0.5,) * 3)])
def test_plane_normals_of_extreme_size(normal, expected):
    np.testing.assert_allclose(estim.Plane((0.0, 0.0, 0.0), normal).normal, expected, rtol=1e-15)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: estim.Plane((0, 0, 0), (0, 0, 0)), "non-zero"),
        (lambda: estim.Plane((0, 0, 0), "abc"), "normal"),
        (lambda: estim.Plane(None, (1, 0, 0)), "point"),
        (lambda: estim.Plane.x_equals("-3"), "x_m"),
        (lambda: estim.Plane.x_equals(None), "x_m"),
        (lambda: estim.Plane.x_equals(True), "x_m"),
        (lambda: estim.Plane.x_equals(float("nan")), "x_m"),
        (lambda: estim.Plane.x_equals(-3.0).signed_distance("abc"), "p_world"),
        (lambda: estim.Plane.x_equals(-3.0).signed_distance(np.zeros((2, 2))), "p_world"),
    ],
)
def test_bad_plane_arguments(call, message):
    with pytest.raises(estim.InvalidInputError, match=message):
        call()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"size_px": (True, True)}, "size_px"),
        ({"size_px": (320.5, 240)}, "size_px"),
        ({"size_px": "320x240"}, "size_px"),
        ({"size_px": None}, "size_px"),
        ({"size_px": (320, 240, 3)}, "size_px"),
        ({"K": K2.astype(complex)}, "K must be real"),
        ({"K": K2 + 1e-3j}, "K must be real"),
        ({"K": "K"}, "K must be numeric"),
        ({"K": None}, "K"),
        ({"T_world_cam": "eye"}, "T_world_cam"),
        ({"T_world_cam": np.eye(4).astype(bool)}, "T_world_cam"),
        ({"dist": "none"}, "dist"),
        ({"dist": (0.1, 0, 0, 0, np.inf)}, "dist"),
        ({"name": 3}, "name"),
        ({"name": None}, "name"),
    ],
)
def test_bad_camera_arguments_are_named(kwargs, message):
    args = {"K": K2, "T_world_cam": np.eye(4), "size_px": (320, 240)} | kwargs
    with pytest.raises(estim.InvalidInputError, match=message):
        estim.Camera(**args)


def test_numpy_integer_sizes_are_numbers():
    cam = estim.Camera(K2, np.eye(4), (np.int64(320), np.float64(240.0)))
    assert cam.size_px == (320, 240) and all(type(v) is int for v in cam.size_px)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("abc", 2.0), "uv_px"),
        ((None, 2.0), "uv_px"),
        ((np.zeros((3, 3)), 2.0), "uv_px"),
        ((np.zeros((3, 2)), "2"), "depth_m"),
        ((np.zeros((3, 2)), None), "depth_m"),
        ((np.zeros((3, 2)), np.ones(4)), "depth_m"),
        ((np.zeros((3, 2)), np.inf), "depth_m"),
        ((np.zeros((3, 2)), True), "depth_m"),
    ],
)
def test_bad_back_project_arguments(rig, args, message):
    with pytest.raises(estim.InvalidInputError, match=message):
        rig.cam_a.back_project(*args)


def test_back_project_inverts_project(distorted_rig):
    cam = distorted_rig.cam_a
    p = np.array([[-2.0, -0.6, 1.35], [-1.2, -0.2, 1.5]])
    np.testing.assert_allclose(cam.back_project(cam.project(p), cam.depth(p)), p, atol=1e-10)
