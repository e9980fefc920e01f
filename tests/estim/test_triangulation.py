"""Triangulation: exactness for 2-4 cameras and any visible subset, agreement of the
methods, covariance, degenerate geometry, bad arguments."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import estim
from tests.conftest import K2, K3, thesis_throw

coord = st.floats(-1.0, 1.0, allow_nan=False)
METHODS = ["dlt", "linear", "optimal"]


@pytest.fixture(scope="module")
def rig4(distorted_rig) -> estim.Rig:
    """The thesis's two distorted cameras plus two more around the throw (one distorted)."""
    cam4 = estim.Camera.look_at(K2, (-2.0, 3.5, 3.0), (-2.2, -0.5, 1.3), (320, 240),
                                dist=(-0.1, 0.02, 0.002, 0.001, 0.0), name="cam4")
    cam5 = estim.Camera.look_at(K3, (-5.5, -3.5, 2.0), (-2.2, -0.5, 1.3), (320, 240), name="cam5")
    return estim.Rig([distorted_rig.cam_a, distorted_rig.cam_b, cam4, cam5])


def _in_view(rig, p):
    uv = rig.project(p)
    for i, cam in enumerate(rig.cameras):
        assert cam.in_image(uv[..., i, :]).all(), f"test point not in {cam.name}'s image"
    return uv


@pytest.mark.parametrize("method", METHODS)
def test_exact_on_noise_free_thesis_throw(rig, distorted_rig, method):
    p = thesis_throw(np.arange(20) * 0.03)
    for r in (rig, distorted_rig):
        X = estim.triangulate(r, r.project(p), method=method)
        assert np.abs(X - p).max() <= 1e-9


@settings(max_examples=150, deadline=None)
@given(dx=coord, dy=coord, dz=coord, method=st.sampled_from(METHODS))
def test_random_visible_points(distorted_rig, dx, dy, dz, method):
    p = np.array([-2.0 + 1.5 * dx, -0.6 + 0.5 * dy, 1.35 + 0.3 * dz])
    uv = distorted_rig.project(p)
    X = estim.triangulate(distorted_rig, uv, method=method)
    np.testing.assert_allclose(X, p, atol=1e-9)


@pytest.mark.parametrize("n_cams", [2, 3, 4])
@pytest.mark.parametrize("method", ["linear", "optimal"])
def test_exact_for_two_to_four_cameras(rig4, n_cams, method):
    rig = estim.Rig(rig4.cameras[:n_cams])
    p = thesis_throw(np.arange(4, 20) * 0.03)
    X = estim.triangulate(rig, _in_view(rig, p), method=method)
    assert np.abs(X - p).max() <= 1e-9


@pytest.mark.parametrize("method", ["linear", "optimal"])
def test_exact_on_every_subset_of_two_or_more_cameras(rig4, method):
    p = thesis_throw(np.arange(4, 20) * 0.03)
    uv = _in_view(rig4, p)
    masks = [m for m in itertools.product([True, False], repeat=4) if sum(m) >= 2]
    # every point sees every subset once: row k uses mask k mod len(masks)
    uv_all = np.repeat(uv, len(masks), axis=0)
    p_all = np.repeat(p, len(masks), axis=0)
    hidden = ~np.array(masks * len(p))
    uv_all[hidden] = np.nan
    X = estim.triangulate(rig4, uv_all, method=method)
    assert np.abs(X - p_all).max() <= 1e-9


@settings(max_examples=60, deadline=None)
@given(dx=coord, dy=coord, dz=coord, mask=st.lists(st.booleans(), min_size=4, max_size=4).filter(lambda m: sum(m) >= 2),
       method=st.sampled_from(["linear", "optimal"]))
def test_random_visible_points_any_subset(rig4, dx, dy, dz, mask, method):
    p = np.array([-2.0 + 0.8 * dx, -0.5 + 0.3 * dy, 1.35 + 0.2 * dz])
    uv = rig4.project(p)
    uv[~np.array(mask)] = np.nan
    np.testing.assert_allclose(estim.triangulate(rig4, uv, method=method), p, atol=1e-9)


def test_linear_is_the_homogeneous_svd_solution(rig):
    """"linear" is the smallest right singular vector of the stacked H&Z rows (eq. 12.1)."""
    rng = np.random.default_rng(5)
    p = thesis_throw(np.arange(20) * 0.03)
    uv = rig.project(p) + rng.normal(scale=2.0, size=(20, 2, 2))
    X = estim.triangulate(rig, uv, method="linear")
    # in world coordinates centred on the cameras and scaled by their spread (H&Z sec. 4.4.4)
    centre = 0.5 * (rig.cam_a.c_world + rig.cam_b.c_world)
    scale = 0.5 * rig.baseline_m
    T = np.block([[scale * np.eye(3), centre[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
    for k in range(20):
        rows = []
        for i, cam in enumerate(rig.cameras):
            P = cam.P @ T
            u, v = uv[k, i]
            rows += [u * P[2] - P[0], v * P[2] - P[1]]
        Xh = np.linalg.svd(np.array(rows))[2][-1]
        np.testing.assert_allclose(X[k], scale * Xh[:3] / Xh[3] + centre, atol=1e-9)


def test_linear_beats_the_thesis_dlt_and_optimal_beats_both(rig):
    rng = np.random.default_rng(3)
    p = np.array([-1.5, -0.4, 1.4]) + rng.normal(scale=[0.6, 0.15, 0.1], size=(3000, 3))
    uv = rig.project(p) + rng.normal(scale=0.5, size=(3000, 2, 2))
    rmse, reproj = {}, {}
    for method in METHODS:
        X = estim.triangulate(rig, uv, method=method, on_degenerate="nan")
        rmse[method] = np.sqrt(np.nanmean(np.sum((X - p) ** 2, axis=1)))
        reproj[method] = np.sum((rig.project(X) - uv) ** 2, axis=(1, 2))
    assert rmse["linear"] < 0.8 * rmse["dlt"]
    assert rmse["optimal"] <= 1.01 * rmse["linear"]
    assert (reproj["optimal"] <= reproj["linear"] + 1e-9).all()
    assert (reproj["optimal"] <= reproj["dlt"] + 1e-9).all()


def test_optimal_is_a_stationary_point_of_the_reprojection_error(rig4):
    rng = np.random.default_rng(8)
    p = thesis_throw(np.arange(4, 20) * 0.03)
    uv = _in_view(rig4, p) + rng.normal(scale=1.0, size=(len(p), 4, 2))
    uv[3, 1] = np.nan
    X = estim.triangulate(rig4, uv, method="optimal")
    r = rig4.project(X) - uv
    J = rig4.project_jacobian(X).reshape(len(p), 4, 2, 3)
    grad = np.einsum("ncki,nck->ni", np.where(np.isnan(r)[..., None], 0.0, J), np.nan_to_num(r))
    assert np.abs(grad).max() < 1e-6


def test_covariance_matches_monte_carlo(rig):
    rng = np.random.default_rng(4)
    p = np.array([-2.5, -0.7, 1.6])
    sigma = 0.5
    uv = rig.project(p)
    X = estim.triangulate(rig, uv[None] + rng.normal(scale=sigma, size=(4000, 2, 2)), method="optimal")
    cov = estim.triangulation_covariance(rig, p, sigma)
    np.testing.assert_allclose(estim.triangulation_covariance(rig, p, sigma, visible=[True, True]), cov)
    emp = np.cov((X - p).T)
    # 4000 samples: sample covariance within ~10 % on the diagonal
    np.testing.assert_allclose(np.diag(emp), np.diag(cov), rtol=0.12)
    # and NEES averages to 3
    d = X - p
    nees = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    assert 2.85 < nees.mean() < 3.15


def test_three_camera_covariance_matches_monte_carlo_and_shrinks(rig4):
    rig3 = estim.Rig(rig4.cameras[:3])
    rng = np.random.default_rng(6)
    p = np.array([-2.0, -0.5, 1.4])
    sigma = 0.5
    X = estim.triangulate(rig3, rig3.project(p)[None] + rng.normal(scale=sigma, size=(4000, 3, 2)), "optimal")
    cov = estim.triangulation_covariance(rig3, p, sigma)
    d = X - p
    assert 2.85 < np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d).mean() < 3.15
    cov2 = estim.triangulation_covariance(rig3, p, sigma, visible=[True, True, False])
    np.testing.assert_allclose(cov2, estim.triangulation_covariance(estim.Rig(rig3.cameras[:2]), p, sigma))
    assert np.trace(cov) < np.trace(cov2)
    # one camera: depth unobservable
    with pytest.raises(estim.GeometryError, match=r"p_world\[0\] is seen by 1 camera"):
        estim.triangulation_covariance(rig3, p, sigma, visible=[True, False, False])
    # missing points stay NaN
    assert np.isnan(estim.triangulation_covariance(rig3, np.full((1, 3), np.nan), sigma)).all()


@pytest.mark.parametrize("method", ["linear", "dlt"])
def test_linear_covariances_match_monte_carlo(rig, method):
    rng = np.random.default_rng(7)
    p = np.array([-2.5, -0.7, 1.6])
    X = estim.triangulate(rig, rig.project(p)[None] + rng.normal(scale=0.5, size=(4000, 2, 2)), method)
    cov = estim.triangulation_covariance(rig, p, 0.5, method=method)
    np.testing.assert_allclose(np.diag(np.cov((X - p).T)), np.diag(cov), rtol=0.12)


def test_points_seen_by_fewer_than_two_cameras(rig):
    p = thesis_throw(np.arange(5) * 0.03)
    uv = rig.project(p)
    uv[2, 1] = np.nan
    uv[4] = np.nan
    with pytest.raises(estim.GeometryError, match=r"row 2 of uv_px: it was seen by 1 camera"):
        estim.triangulate(rig, uv, "linear")
    for method in METHODS:
        X = estim.triangulate(rig, uv, method, on_degenerate="nan")
        assert np.isnan(X[[2, 4]]).all()
        assert np.abs(np.delete(X, [2, 4], axis=0) - np.delete(p, [2, 4], axis=0)).max() < 1e-9


def test_half_nan_detection_is_rejected(rig):
    uv = rig.project(thesis_throw(np.array([0.0, 0.03])))
    uv[1, 0, 0] = np.nan
    with pytest.raises(estim.InvalidInputError, match=r"uv_px\[1, 0\] has one NaN"):
        estim.triangulate(rig, uv)


def test_parallel_rays_raise(rig):
    # both pixels chosen so that the rays are parallel: a point at infinity
    direction = np.array([-1.0, -0.2, 0.1])
    far = rig.cam_a.c_world + 1e12 * direction
    uv = np.stack([rig.cam_a.project(far), rig.cam_b.project(rig.cam_b.c_world + 1e12 * direction)])
    with pytest.raises(estim.GeometryError, match="parallel"):
        estim.triangulate(rig, uv)
    assert np.isnan(estim.triangulate(rig, uv[None], on_degenerate="nan")).all()


def test_rays_meeting_behind_cameras_raise(rig):
    # turn camera a's ray left and camera b's right until they diverge
    p = np.array([-2.0, -0.6, 1.35])
    uv = rig.project(p)
    uv[0, 0] -= 150.0
    uv[1, 0] += 120.0
    with pytest.raises(estim.GeometryError, match="row 0"):
        estim.triangulate(rig, uv, method="optimal")


@pytest.mark.parametrize("bad", [np.zeros((3, 2)), np.zeros((4, 3, 2)), "abc"])
def test_bad_shapes(rig, bad):
    with pytest.raises(estim.InvalidInputError, match="uv_px"):
        estim.triangulate(rig, bad)


def test_unknown_method(rig):
    with pytest.raises(estim.InvalidInputError, match="method"):
        estim.triangulate(rig, np.zeros((1, 2, 2)), method="magic")


def test_dlt_is_for_two_cameras_only(rig4):
    with pytest.raises(estim.InvalidInputError, match="two cameras"):
        estim.triangulate(rig4, np.zeros((1, 4, 2)), method="dlt")
    with pytest.raises(estim.InvalidInputError, match="two cameras"):
        estim.triangulation_covariance(rig4, np.zeros(3), 0.5, method="dlt")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"on_degenerate": "ignore"}, "on_degenerate"),
        ({"min_angle_rad": float("nan")}, "min_angle_rad"),
        ({"min_angle_rad": -1.0}, "min_angle_rad"),
        ({"min_angle_rad": True}, "min_angle_rad"),
        ({"min_angle_rad": "0.1"}, "min_angle_rad"),
        ({"method": None}, "method"),
    ],
)
def test_bad_options_are_refused(rig, kwargs, message):
    uv = rig.project(thesis_throw(np.array([0.1])))
    with pytest.raises(estim.InvalidInputError, match=message):
        estim.triangulate(rig, uv, **kwargs)


def test_rig_of_the_wrong_kind(rig):
    with pytest.raises(estim.InvalidInputError, match="rig must be"):
        estim.triangulate(rig.cameras, np.zeros((1, 2, 2)))
    with pytest.raises(estim.InvalidInputError, match=r"uv_px must have shape \(N, 3, 2\)"):
        estim.triangulate(estim.Rig([*rig.cameras, estim.Camera.look_at(
            K2, (0, 0, 3), (-2, 0, 1), (320, 240), name="top")]), np.zeros((1, 2, 2)), "linear")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sigma_px": "0.5"}, "sigma_px"),
        ({"sigma_px": True}, "sigma_px"),
        ({"sigma_px": None}, "sigma_px"),
        ({"sigma_px": 1e-200}, "sigma_px"),
        ({"sigma_px": float("inf")}, "sigma_px"),
        ({"p_world": "abc"}, "p_world"),
        ({"p_world": None}, "p_world"),
        ({"p_world": np.zeros((2, 2))}, "p_world"),
        ({"method": "magic"}, "method"),
        ({"visible": [1, 1]}, "visible"),
        ({"visible": [True]}, "visible"),
        ({"uv_px": "x", "method": "linear"}, "uv_px"),
        ({"uv_px": np.zeros((3, 2, 2)), "method": "linear"}, "uv_px has 3 rows"),
    ],
)
def test_bad_covariance_arguments(rig, kwargs, message):
    args = {"p_world": np.array([-2.0, -0.5, 1.4]), "sigma_px": 0.5} | kwargs
    with pytest.raises(estim.InvalidInputError, match=message):
        estim.triangulation_covariance(rig, **args)


def test_one_camera_rig_cannot_triangulate(rig):
    with pytest.raises(estim.InvalidInputError, match="at least two cameras"):
        estim.triangulate(estim.Rig([rig.cam_a]), np.zeros((1, 1, 2)), "linear")


def test_empty_and_single_inputs(rig):
    assert estim.triangulate(rig, np.zeros((0, 2, 2)), "optimal").shape == (0, 3)
    p = np.array([-2.0, -0.6, 1.35])
    np.testing.assert_allclose(estim.triangulate(rig, rig.project(p), "linear"), p, atol=1e-9)
