"""Rig of N >= 1 cameras: projection, stacked Jacobian against finite differences,
the StereoRig as the n = 2 case, bad arguments."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import estim
from tests.conftest import K2, K3


def _numeric_jacobian(f, x, h=1e-6):
    return np.stack([(f(x + dx) - f(x - dx)) / (2 * h) for dx in h * np.eye(x.size)], axis=-1)


@pytest.fixture(scope="module")
def rig3(distorted_rig) -> estim.Rig:
    """The thesis's two distorted cameras plus a third, distorted, above and behind the throw."""
    cam4 = estim.Camera.look_at(K3, (-1.5, 2.0, 2.5), (-1.8, -0.3, 1.2), (320, 240),
                                dist=(-0.1, 0.02, 0.002, 0.001, 0.0), name="cam4")
    return estim.Rig([distorted_rig.cam_a, distorted_rig.cam_b, cam4])


def test_rig_projects_into_every_camera(rig3):
    p = np.array([[-1.8, -0.3, 1.2], [-2.5, -0.6, 1.4]])
    uv = rig3.project(p)
    assert uv.shape == (2, 3, 2)
    assert rig3.project(p[0]).shape == (3, 2)
    for i, cam in enumerate(rig3.cameras):
        np.testing.assert_array_equal(uv[:, i], cam.project(p))
    assert rig3.n_cameras == 3
    assert rig3.names == ("cam2", "cam3", "cam4")


def test_rig_jacobian_matches_finite_differences_with_distortion(rig3):
    rng = np.random.default_rng(3)
    pts = np.array([-1.8, -0.3, 1.2]) + rng.normal(scale=0.2, size=(5, 3))
    J = rig3.project_jacobian(pts)
    assert J.shape == (5, 6, 3)
    assert rig3.project_jacobian(pts[0]).shape == (6, 3)
    for p, Jp in zip(pts, J):
        num = _numeric_jacobian(lambda x: rig3.project(x).reshape(-1), p)
        np.testing.assert_allclose(Jp, num, rtol=1e-6, atol=1e-4)


def test_nan_behind_a_camera(rig3):
    behind = rig3.cameras[0].c_world - 1.0 * rig3.cameras[0].R_cam_world[2]
    uv = rig3.project(behind)
    assert np.isnan(uv[0]).all()
    assert np.isnan(rig3.project_jacobian(behind)[:2]).all()


def test_stereo_rig_is_the_two_camera_rig(rig):
    assert isinstance(rig, estim.Rig)
    assert rig.n_cameras == 2
    assert rig.cameras == (rig.cam_a, rig.cam_b)
    same = estim.StereoRig(cam_a=rig.cam_a, cam_b=rig.cam_b)
    p = np.array([[-1.8, -0.3, 1.2]])
    np.testing.assert_array_equal(same.project(p), estim.Rig([rig.cam_a, rig.cam_b]).project(p))
    assert same.project(p).shape == (1, 2, 2)
    assert same.project_jacobian(p).shape == (1, 4, 3)
    assert same.baseline_m == pytest.approx(1.0)
    assert same != rig and same == same                     # identity equality, as before (eq=False)
    assert hash(same) != hash(rig) or same is not rig
    back = pickle.loads(pickle.dumps(same))
    assert isinstance(back, estim.StereoRig)
    np.testing.assert_array_equal(back.project(p), same.project(p))


def test_one_camera_rig(rig):
    one = estim.Rig((rig.cam_a,))
    assert one.project(np.array([-1.8, -0.3, 1.2])).shape == (1, 2)
    assert one.project_jacobian(np.array([-1.8, -0.3, 1.2])).shape == (2, 3)


def test_rig_is_immutable(rig3):
    with pytest.raises(AttributeError):
        rig3.cameras = ()


@pytest.mark.parametrize(
    ("cameras", "error", "message"),
    [
        ([], estim.InvalidInputError, "at least one"),
        ("cam2", estim.InvalidInputError, "sequence of estim.Camera"),
        (None, estim.InvalidInputError, "sequence of estim.Camera"),
        (["not a camera"], estim.InvalidInputError, r"cameras\[0\] must be an estim.Camera"),
    ],
)
def test_bad_rig_arguments(cameras, error, message):
    with pytest.raises(error, match=message):
        estim.Rig(cameras)


def test_rig_refuses_coincident_centres_and_repeated_names(rig):
    twin = estim.Camera(K2, rig.cam_a.T_world_cam, (320, 240), name="twin")
    with pytest.raises(estim.GeometryError, match="zero baseline"):
        estim.Rig([rig.cam_a, twin])
    with pytest.raises(estim.InvalidInputError, match="distinct"):
        estim.Rig([rig.cam_a, rig.cam_b, rig.cam_a.with_dist(None)])
    with pytest.raises(estim.InvalidInputError, match="Camera"):
        estim.Rig(rig.cam_a)
    with pytest.raises(estim.InvalidInputError, match="cam_b"):
        estim.StereoRig(rig.cam_a, "x")
