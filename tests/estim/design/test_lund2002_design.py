"""The lund2002 target: 2 cameras at sigma 0.5 px, the thesis throw's crossing bound <= 0.45x the thesis rig's."""

from __future__ import annotations

import numpy as np
import pytest

from estim.design import Region, design_rig, intrinsics_of
from sim.scenario import load_scenario


@pytest.mark.slow
def test_designed_rig_beats_the_thesis_rig_by_more_than_0_45():
    sc = load_scenario("lund2002")
    p0, v0 = sc.throw.nominal()
    cams = np.array([c.T_world_cam[:3, 3] for c in sc.cameras])
    t = sc.frame_times_s
    flight = p0 + np.outer(t, v0) + 0.5 * np.outer(t ** 2, [0.0, 0.0, -sc.g])
    region = Region.around(np.vstack([flight, cams]), 2.0, floor_z_m=0.0)
    kw = {"sigma_px": 0.5, "region": region, "g": sc.g, "objective": "final", "ball_radius_m": 0.03,
          "reference": sc.cameras, "seed": 0}
    d = design_rig(intrinsics_of(sc.cameras, 2), t, np.r_[p0, v0], sc.catch_plane, **kw)
    assert d.reference.feasible and d.design.feasible
    assert d.design.objective <= 0.45 * d.reference.objective
