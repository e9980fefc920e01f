"""Fuzz: cameras, rigs, planes, triangulation (estim.geometry) and tracks (estim.tracks)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import estim
from tests.conftest import K2, K3, TARGET_CAM2, TARGET_CAM3
from tests.fuzz._common import all_finite, arrays_like, fuzz_settings, nasty_scalars, outcome


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _has_kind(value, kinds: str) -> bool:
    try:
        return np.asarray(value).dtype.kind in kinds
    except (TypeError, ValueError):
        return False


@pytest.fixture(scope="module")
def rig() -> estim.StereoRig:
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), TARGET_CAM2, (320, 240), name="cam2")
    cam3 = estim.Camera.look_at(K3, (1.0, 0.5, 1.1), TARGET_CAM3, (320, 240), name="cam3")
    return estim.StereoRig(cam2, cam3)


T_GOOD = np.array([[0.0, 0, 1, 1], [-1, 0, 0, 0], [0, -1, 0, 1], [0, 0, 0, 1]])
size_values = st.one_of(st.integers(-5, 5000), st.sampled_from([320, 240, 320.0, 320.5, True, False, np.int64(320),
                                                               np.float64(240.0), "320", None, 1e300, np.nan]))
dist_values = st.one_of(st.none(), arrays_like((5,), st.floats(-1, 1)),
                        st.sampled_from([(-0.06, 0, 0.16, 0, 0), (-0.25, 0.08, 0.001, -0.0005, -0.01), (0.0,) * 4,
                                         (0.0,) * 8, (5.0, 0, 0, 0, 0)]))


@fuzz_settings(150)
@given(K=st.one_of(st.just(K2), arrays_like((3, 3), st.floats(-1e3, 1e3)), st.just(K2.astype(complex)),
                   st.just(K2 + 1e-3j)),
       T=st.one_of(st.just(T_GOOD), arrays_like((4, 4), st.floats(-2, 2))),
       size=st.tuples(size_values, size_values), dist=dist_values,
       name=st.one_of(st.just("cam"), st.text(max_size=5), st.integers(), st.none()))
def test_camera_construction(count_case, K, T, size, dist, name):
    count_case()
    ok, cam = outcome(estim.Camera, K, T, size, dist, name)
    if ok:
        assert not any(_is_bool(v) for v in size), f"size_px={size!r} accepted: booleans are not numbers"
        assert not _has_kind(K, "cbUSO") or isinstance(K, list), f"K of dtype {np.asarray(K).dtype} accepted"
        assert all(isinstance(v, int) for v in cam.size_px) and tuple(cam.size_px) == tuple(int(v) for v in size)
        assert all_finite(cam.K) and all_finite(cam.T_world_cam)
        ok, uv = outcome(cam.project, cam.c_world + cam.R_cam_world.T @ np.array([0.01, 0.02, 2.0]))
        assert not ok or uv.shape == (2,)


@fuzz_settings(150)
@given(p=arrays_like((4, 3), st.floats(-10, 10)), uv=arrays_like((4, 2), st.floats(-500, 800)),
       depth=st.one_of(arrays_like((4,), st.floats(-5, 5)), nasty_scalars), dist=dist_values)
def test_camera_methods(count_case, rig, p, uv, depth, dist):
    count_case()
    cam = rig.cam_a
    ok, cam_d = outcome(cam.with_dist, dist)
    if ok and cam_d is not None:
        cam = cam_d
    for fn, args in ((cam.project, (p,)), (cam.back_project, (uv, depth)), (cam.ray_world, (uv,)),
                     (cam.undistort_px, (uv,)), (cam.in_image, (uv,)), (cam.depth, (p,)),
                     (cam.project_jacobian, (p,))):
        ok, out = outcome(fn, *args)
        if ok and fn in (cam.ray_world, cam.undistort_px) and all_finite(uv):
            assert all_finite(out), f"{fn.__name__} of finite pixels gave non-finite {out}"


@fuzz_settings(60)
@given(position=arrays_like((3,), st.floats(-5, 5)), target=arrays_like((3,), st.floats(-5, 5)),
       up=st.one_of(st.just((0.0, 0.0, 1.0)), arrays_like((3,), st.floats(-1, 1))),
       size=st.tuples(size_values, size_values))
def test_look_at(count_case, position, target, up, size):
    count_case()
    ok, cam = outcome(estim.Camera.look_at, K2, position, target, size, up)
    if ok:
        R = cam.R_cam_world
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)


@fuzz_settings(60)
@given(noise=hnp.arrays(np.float64, (3, 4), elements=st.floats(-1e-3, 1e-3)),
       scale=st.sampled_from([1e-5, 1e-4, 1e-2, 1.0]))
def test_from_opengl_pose_near_rotation(count_case, noise, scale):
    """A printed pose (rounded R) is the nearest rotation within a tolerance, else a clear error."""
    count_case()
    Rt = np.hstack([np.eye(3), np.array([[1.0], [0.5], [1.1]])]) + noise * scale
    ok, cam = outcome(estim.Camera.from_opengl_pose, K2, Rt, (320, 240))
    if ok:
        R = cam.R_cam_world
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    if scale <= 1e-4:
        assert ok, f"a pose orthonormal to {np.abs(noise * scale).max():.1e} was refused: {cam}"


@fuzz_settings(200)
@given(uv=arrays_like((3, 2, 2), st.floats(-200, 600)),
       method=st.sampled_from(["dlt", "midpoint", "optimal", "", "DLT", 3, None]),
       min_angle=st.one_of(st.just(1e-6), nasty_scalars),
       on_degenerate=st.sampled_from(["raise", "nan", "ignore", None, True]))
def test_triangulate(count_case, rig, uv, method, min_angle, on_degenerate):
    count_case()
    ok, p = outcome(estim.triangulate, rig, uv, method, min_angle_rad=min_angle, on_degenerate=on_degenerate)
    if ok:
        assert on_degenerate in ("raise", "nan"), f"on_degenerate={on_degenerate!r} accepted"
        assert not _is_bool(min_angle) and np.isfinite(float(min_angle)), f"min_angle_rad={min_angle!r} accepted"
        assert np.shape(p)[-1] == 3
        if on_degenerate == "raise":
            assert all_finite(p)


def _covariance_case(rig, p, sigma, method, visible):
    ok, cov = outcome(estim.triangulation_covariance, rig, p, sigma, method=method, visible=visible)
    if ok:
        assert not _is_bool(sigma), f"sigma_px={sigma!r} accepted"
        cov = np.asarray(cov)
        if np.isnan(np.asarray(p, dtype=float)).any():  # documented: NaN points (missing) give a NaN covariance
            assert cov.shape == (3, 3) and np.isnan(cov).all(), cov
            return
        assert cov.shape == (3, 3) and all_finite(cov), cov
        assert np.allclose(cov, cov.T, rtol=1e-6, atol=0)
        assert np.abs(cov).max() > 0, f"sigma_px={sigma!r} gave an all-zero covariance"


methods = st.sampled_from(["optimal", "dlt", "midpoint", "bogus"])
visibles = st.one_of(st.none(), st.just([True, True]), st.just([True, False]), st.just([1, 1]), st.just("yes"))


@fuzz_settings(150)
@given(p=hnp.arrays(np.float64, (3,), elements=st.floats(-1, 1)).map(lambda a: np.array([-1.5, 0.0, 1.2]) + 0.3 * a),
       sigma=st.one_of(st.just(0.5), nasty_scalars), method=methods, visible=visibles)
def test_triangulation_covariance(count_case, rig, p, sigma, method, visible):
    """Points in the rig's working volume (in front of both cameras), any sigma_px / method / visible."""
    count_case()
    _covariance_case(rig, p, sigma, method, visible)


@fuzz_settings(100)
@given(p=arrays_like((3,), st.floats(-3, 3)), method=methods)
def test_triangulation_covariance_anywhere(count_case, rig, p, method):
    """Any point, also behind a camera or at its centre: a finite covariance or a GeometryError."""
    count_case()
    _covariance_case(rig, p, 0.5, method, None)


@fuzz_settings(150)
@given(point=arrays_like((3,), st.floats(-1e3, 1e3)),
       normal=st.one_of(arrays_like((3,), st.floats(-1e3, 1e3)), st.sampled_from([(1e200, 1e200, 0), (1e-200, 0, 0),
                                                                                   (0, 0, 0), (1e308, 1e308, 1e308)])),
       x=nasty_scalars, q=arrays_like((5, 3), st.floats(-10, 10)))
def test_plane(count_case, point, normal, x, q):
    count_case()
    ok, plane = outcome(estim.Plane, point, normal)
    if ok:
        n = np.asarray(plane.normal)
        assert all_finite(n) and abs(np.linalg.norm(n) - 1.0) < 1e-9, f"Plane(normal={normal!r}) has normal {n}"
        outcome(plane.signed_distance, q)
        outcome(plane.basis)
    ok, px = outcome(estim.Plane.x_equals, x)
    if ok:
        assert not _is_bool(x) and np.isfinite(float(x)), f"Plane.x_equals({x!r}) accepted"


@fuzz_settings(150)
@given(t=st.one_of(arrays_like((6,), st.floats(-10, 10)), st.just(np.arange(6) * 0.03)),
       uv=arrays_like((6, 2, 2), st.floats(-100, 500)), frames=st.one_of(nasty_scalars, st.lists(st.integers(-8, 8)),
                                                                         st.just(slice(0, 3)), st.just([True] * 6)),
       n=nasty_scalars)
def test_stereo_track(count_case, t, uv, frames, n):
    count_case()
    ok, track = outcome(estim.StereoTrack, t, uv)
    if ok:
        assert all_finite(track.t_s) and np.all(np.diff(track.t_s) > 0)
        outcome(track.select, frames)
        ok_h, head = outcome(track.head, n)
        if ok_h:
            assert not _is_bool(n), f"head({n!r}) accepted"


@fuzz_settings(100)
@given(t=st.one_of(arrays_like((5,), st.floats(-10, 10)), st.just(np.arange(5) * 0.008)),
       p=arrays_like((5, 3), st.floats(-3, 3)), cov=st.one_of(st.none(), arrays_like((5, 3, 3), st.floats(-1, 1)),
                                                              st.just(np.tile(np.eye(3) * 1e-6, (5, 1, 1)))))
def test_point_track(count_case, t, p, cov):
    count_case()
    ok, track = outcome(estim.PointTrack, t, p, cov)
    if ok:
        assert all_finite(track.t_s)


@fuzz_settings(80)
@given(position_b=arrays_like((3,), st.floats(-3, 3)), name_b=st.sampled_from(["cam3", "cam2", "", 3]),
       other=st.sampled_from(["camera", None, "cam", 3.0, (1, 2)]), target=arrays_like((3,), st.floats(-3, 3)))
def test_stereo_rig(count_case, rig, position_b, name_b, other, target):
    """Rigs of a camera and anything: the library's error, or a rig that projects and triangulates."""
    count_case()
    ok, cam_b = outcome(estim.Camera.look_at, K3, position_b, target, (320, 240), name=name_b)
    b = cam_b if ok else rig.cam_b
    ok, r = outcome(estim.StereoRig, rig.cam_a, b if other == "camera" else other)
    if ok:
        assert isinstance(r, estim.StereoRig) and r.cam_a.name != r.cam_b.name
        assert np.linalg.norm(r.cam_a.c_world - r.cam_b.c_world) > 0
        ok, uv = outcome(r.project, np.array([-1.5, 0.0, 1.2]))
        if ok and all_finite(uv):
            outcome(estim.triangulate, r, uv)
