"""Constraint margins are signed: >= 0 satisfied, < 0 violated by that much."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.design import CameraIntrinsics, DesignProblem, Region
from estim.design.constraints import margins
from estim.design.objective import cameras_arrays, rig_geometry
from estim.errors import InvalidInputError
from tests.conftest import K2
from tests.estim.design.cases import PLANE, T_S, thesis_state


def margins_of(cams, region, ball_radius_m=0.0, min_margin_px=10.0, min_distance_m=1.0, min_angle_deg=0.0):
    intr = [CameraIntrinsics(c.K, c.size_px, c.name) for c in cams]
    p = DesignProblem(intr, T_S, thesis_state(), PLANE, sigma_px=0.5, g=9.82, ball_radius_m=ball_radius_m)
    R, c = cameras_arrays(cams)
    return p, margins(p, rig_geometry(p, R, c), c, region, min_margin_px=min_margin_px,
                      min_distance_m=min_distance_m, min_angle_deg=min_angle_deg)


BIG = Region((-10.0, -10.0, 0.0), (10.0, 10.0, 5.0))


def test_the_thesis_rig_keeps_the_scenarios_documented_image_margins(rig):
    """datasets/scenarios/lund2002.toml: the whole ball disc >= 22.6 and 13.9 px inside the images."""
    _, m = margins_of(rig.cameras, BIG, ball_radius_m=0.03)
    np.testing.assert_allclose(m.image_px[0] + 10.0, [22.6, 13.9], atol=0.06)
    assert m.violation()[0] == 0.0


def test_a_camera_turned_away_is_outside_its_image(rig):
    away = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), (3.0, -0.5, 1.1), (320, 240), name="away")
    _, m = margins_of([away], BIG)
    assert m.image_px[0, 0] == pytest.approx(-1000.0 - 10.0)
    assert m.violation()[0] == pytest.approx(101.0)  # (1000 + 10) px / the 10 px requirement


def test_the_image_margin_is_the_nearest_edge_less_the_required_margin():
    """A camera looking at the release point: at frame 0 the ball is at the principal point."""
    cam = estim.Camera.look_at(K2, (1.0, 2.0, 1.0), (0.0, 0.0, 1.0), (320, 240), name="c")
    p, m = margins_of([cam], BIG, min_margin_px=0.0)
    uv = cam.project(p.p_world[0])
    edge = np.minimum(np.minimum(uv[:, 0] + 0.5, 319.5 - uv[:, 0]), np.minimum(uv[:, 1] + 0.5, 239.5 - uv[:, 1]))
    assert m.image_px[0, 0] == pytest.approx(edge.min(), abs=1e-9)


def test_clearance_is_signed_distance_to_the_flight():
    at_release = estim.Camera.look_at(K2, (0.0, 0.0, 1.0), (-1.0, 0.0, 1.0), (320, 240), name="a")
    far = estim.Camera.look_at(K2, (3.0, 0.0, 1.0), (-1.0, 0.0, 1.0), (320, 240), name="b")
    _, m = margins_of([at_release, far], BIG)
    assert m.clearance_m[0, 0] == pytest.approx(-1.0)
    assert m.clearance_m[0, 1] == pytest.approx(2.0)


def test_region_margin_is_signed_and_walls_cut_it():
    r = Region((0.0, 0.0, 0.0), (2.0, 4.0, 6.0))
    np.testing.assert_allclose(r.inside_m(np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0], [1.0, 2.0, 3.0]])),
                               [1.0, -1.0, 1.0])
    walled = Region((0.0, 0.0, 0.0), (2.0, 4.0, 6.0), walls=(estim.Plane((0.0, 0.0, 2.0), (0.0, 0.0, -1.0)),))
    np.testing.assert_allclose(walled.inside_m(np.array([[1.0, 1.0, 1.5], [1.0, 1.0, 2.5]])), [0.5, -0.5])


def test_an_empty_region_is_refused():
    with pytest.raises(InvalidInputError, match="empty: its y range"):
        Region((0.0, 5.0, 0.0), (1.0, 4.0, 1.0))


def test_the_ray_angle_is_the_widest_pair_of_rays_to_the_ball(rig):
    """Two cameras side by side see the ball from nearly one direction; the thesis rig's are 1 m apart."""
    p, m = margins_of(rig.cameras, BIG, min_angle_deg=5.0)
    d = p.p_world[0][:, None, :] - np.array([c.T_world_cam[:3, 3] for c in rig.cameras])[None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    want = np.degrees(np.arccos(np.einsum("fc,fc->f", d[:, 0], d[:, 1]))).min()
    assert m.angle_deg[0, 0] == pytest.approx(want - 5.0)
    a = estim.Camera.look_at(K2, (-5.0, -1.0, 1.3), (-1.0, -0.5, 1.3), (320, 240), name="a")
    b = estim.Camera.look_at(K2, (-5.0, -0.9, 1.3), (-1.0, -0.5, 1.3), (320, 240), name="b")
    _, side_by_side = margins_of([a, b], BIG, min_angle_deg=5.0)
    assert side_by_side.angle_deg[0, 0] < -3.0
    _, off = margins_of([a, b], BIG, min_angle_deg=0.0)
    assert off.angle_deg[0, 0] == 0.0
