"""design_rig: reproducible by seed, better than the rig it starts beside, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from estim.design import CameraIntrinsics, InfeasibleDesignError, Region, design_rig
from estim.errors import InvalidInputError
from tests.conftest import K2, K3
from tests.estim.design.cases import PLANE, T_S, thesis_state

INTR = (CameraIntrinsics(K2, (320, 240), "a"), CameraIntrinsics(K3, (320, 240), "b"))
REGION = Region((-4.0, -3.0, 0.5), (2.0, 2.0, 2.5))
TINY = {"n_starts": 2, "maxiter": 12, "popsize": 5, "polish": False}


def run(intr=INTR, region=REGION, **kw):
    opts = {**TINY, **kw}
    return design_rig(intr, T_S[::2], thesis_state(), PLANE, sigma_px=0.5, g=9.82, region=region,
                      objective="final", **opts)


def poses(design):
    return np.array([c.T_world_cam for c in design.cameras])


def test_reproducible_by_seed_and_the_seed_matters():
    a, b, c = run(seed=4), run(seed=4), run(seed=5)
    np.testing.assert_array_equal(poses(a), poses(b))
    assert a.start_objectives == b.start_objectives
    assert not np.array_equal(poses(a), poses(c))


def test_the_design_is_feasible_and_beats_the_thesis_rig(rig):
    d = run(seed=0, reference=rig.cameras, maxiter=40, polish=True)
    assert d.design.feasible and d.reference.feasible
    assert min(d.design.margins["image_px"]) >= -1e-5 and min(d.design.margins["clearance_m"]) >= -1e-6
    assert d.design.objective < d.reference.objective
    assert d.n_evaluations > 0 and len(d.start_objectives) == 2


def test_no_camera_is_refused():
    with pytest.raises(InvalidInputError, match="N = 0"):
        run(intr=())


def test_intrinsics_of_the_wrong_shape_are_refused():
    with pytest.raises(InvalidInputError, match=r"K of camera 'bad' must have shape \(3, 3\)"):
        CameraIntrinsics(np.eye(4), (320, 240), "bad")
    with pytest.raises(InvalidInputError, match="size_px of camera 'bad'"):
        CameraIntrinsics(K2, (320, 240, 3), "bad")


def test_a_region_no_camera_can_satisfy_names_the_clearance():
    """A box around the release point: every centre in it is within 1 m of the flight."""
    with pytest.raises(InfeasibleDesignError, match="'clearance_m'"):
        run(region=Region((-0.3, -0.3, 0.7), (0.3, 0.3, 1.3)))


def test_an_impossible_image_margin_names_the_image_constraint():
    with pytest.raises(InfeasibleDesignError, match=r"ball >= 130 px inside its image.*'image_px'"):
        run(min_margin_px=130.0)


def test_bad_options_are_refused():
    with pytest.raises(InvalidInputError, match="objective"):
        design_rig(INTR, T_S, thesis_state(), PLANE, sigma_px=0.5, region=REGION, objective="best")
    with pytest.raises(InvalidInputError, match="catch_radius_m"):
        design_rig(INTR, T_S, thesis_state(), PLANE, sigma_px=0.5, region=REGION, objective="margin")
    with pytest.raises(InvalidInputError, match="sigma_px"):
        design_rig(INTR, T_S, thesis_state(), PLANE, sigma_px=0.0, region=REGION)


def test_a_feasible_reference_joins_the_search_so_the_design_is_never_worse(rig):
    d = run(seed=0, reference=rig.cameras, maxiter=1, n_starts=1)
    assert d.reference.feasible
    assert d.design.objective <= d.reference.objective * (1 + 1e-12)


def test_an_impossible_ray_angle_names_the_angle_constraint():
    with pytest.raises(InfeasibleDesignError, match=r"the cameras cannot see every frame from two directions >= 89"):
        run(min_angle_deg=89.0)
