"""The one-frame triangulation is the batch triangulation's estimate, for one frame at a time."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.geometry.frame_triangulation import FrameTriangulator
from estim.geometry.triangulation import triangulation_covariance
from tests.conftest import thesis_throw


@pytest.mark.parametrize("distorted", [False, True])
def test_one_frame_equals_the_batch_optimal_triangulation(rig, distorted_rig, distorted):
    r = distorted_rig if distorted else rig
    rng = np.random.default_rng(3)
    p = thesis_throw(np.linspace(0.0, 0.5, 12))
    uv = np.stack([cam.project(p) for cam in r.cameras], axis=1) + rng.normal(0.0, 0.5, (12, 2, 2))
    batch = estim.triangulate(r, uv, method="optimal")
    one = FrameTriangulator(r)
    for k in range(len(p)):
        X, R, chi2 = one.point([0, 1], uv[k], 0.5)
        np.testing.assert_allclose(X, batch[k], atol=1e-6)     # both stop at a Gauss-Newton step below 1 mm
        assert chi2 >= 0.0 and np.all(np.linalg.eigvalsh(R) > 0)
    C = triangulation_covariance(r, batch, 0.5, method="optimal")
    np.testing.assert_allclose(one.point([0, 1], uv[5], 0.5)[1], C[5], rtol=1e-3)


def test_a_point_behind_a_camera_has_no_triangulation(rig):
    one = FrameTriangulator(rig)
    p = np.array([5.0, 0.0, 1.1])                     # behind both cameras (they look towards -x)
    uv = np.stack([cam.project(p[None])[0] for cam in rig.cameras])
    assert one.point([0, 1], uv, 0.5) is None
