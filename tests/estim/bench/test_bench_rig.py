"""The benchmarks' rig, built from estim alone, is the lund2002 scenario's rig to the bit."""

from __future__ import annotations

import numpy as np

from estim.bench.rig import THESIS_X0, lund2002_rig
from sim.scenario import load_scenario


def test_lund2002_rig_is_the_scenarios():
    scenario = load_scenario("lund2002")
    ours, theirs = lund2002_rig(), scenario.rig
    assert type(ours) is type(theirs)
    for a, b in zip(ours.cameras, theirs.cameras, strict=True):
        assert a.name == b.name and a.size_px == b.size_px and a.dist == b.dist
        assert np.array_equal(a.K, b.K) and np.array_equal(a.T_world_cam, b.T_world_cam)


def test_thesis_throw_is_the_scenarios_nominal_throw():
    p0, v0 = load_scenario("lund2002").throw.nominal()
    np.testing.assert_allclose(THESIS_X0, np.r_[p0, v0], atol=1e-8)
