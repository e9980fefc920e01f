"""The design objective equals estim.crlb_crossing on hand-built rigs (every objective, with drag, with dropouts)."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.design import CameraIntrinsics, DesignProblem
from estim.design.objective import (
    CHI2_2D_95,
    cameras_arrays,
    look_at_rotations,
    objective_values,
    rig_geometry,
)
from tests.conftest import K2, K3
from tests.estim.design.cases import PLANE, T_S, thesis_state


def problem_of(cams, states, **kw) -> DesignProblem:
    intr = [CameraIntrinsics(c.K, c.size_px, c.name) for c in cams]
    return DesignProblem(intr, T_S, states, PLANE, sigma_px=0.5, g=9.82, **kw)


def values(problem, cams, objective, **kw):
    R, c = cameras_arrays(cams)
    return float(objective_values(problem, rig_geometry(problem, R, c), objective, **kw)[0])


def bound_sd(cams, state, t_s=T_S, **kw) -> float:
    b = estim.crlb_crossing(estim.PixelModel(estim.Rig(list(cams)), 0.5), t_s, state, None, PLANE, g=9.82, **kw)
    return float(np.sqrt(np.trace(b.cov_p)))


def test_final_objective_is_crlb_crossing_on_the_thesis_rig(rig):
    x0 = thesis_state()
    p = problem_of(rig.cameras, x0)
    assert values(p, rig.cameras, "final") == pytest.approx(bound_sd(rig.cameras, x0), rel=1e-9)


def test_decision_objective_uses_the_frames_up_to_the_crossing_less_the_reaction(rig):
    x0 = thesis_state()
    p = problem_of(rig.cameras, x0, reaction_s=0.12)
    keep = T_S <= p.crossing_t_s[0] - 0.12
    assert 5 < keep.sum() < 20
    assert values(p, rig.cameras, "decision") == pytest.approx(bound_sd(rig.cameras, x0, T_S[keep]), rel=1e-9)
    assert values(p, rig.cameras, "decision") > values(p, rig.cameras, "final")


def test_the_mean_over_throws_with_drag(rig):
    states = np.array([thesis_state(), thesis_state(7.2, 33.0), thesis_state(7.8, 28.0)])
    p = problem_of(rig.cameras, states, drag_k_per_m=0.0204)
    want = np.mean([bound_sd(rig.cameras, x, drag_k_per_m=0.0204) for x in states])
    assert values(p, rig.cameras, "final") == pytest.approx(want, rel=1e-7)


def test_frames_a_camera_does_not_see_carry_no_information(rig):
    """A third camera that sees only the first frames: the objective is crlb_crossing with detected masks."""
    x0 = thesis_state()
    cam4 = estim.Camera.look_at(K3, (-2.0, 1.5, 1.0), (-0.2, 0.0, 1.4), (320, 240), name="cam4")
    cams = [*rig.cameras, cam4]
    p = problem_of(cams, x0)
    R, c = cameras_arrays(cams)
    seen = rig_geometry(p, R, c).seen[0, 0]          # (F, N)
    assert seen[:, :2].all() and 0 < seen[:, 2].sum() < 20
    b = estim.crlb_crossing(estim.PixelModel(estim.Rig(cams), 0.5), T_S, x0, None, PLANE, g=9.82, detected=seen)
    assert values(p, cams, "final") == pytest.approx(np.sqrt(np.trace(b.cov_p)), rel=1e-9)


def test_margin_objective_is_the_cup_left_by_the_95_percent_ellipse(rig):
    x0 = thesis_state()
    p = problem_of(rig.cameras, x0, reaction_s=0.1)
    keep = T_S <= p.crossing_t_s[0] - 0.1
    b = estim.crlb_crossing(estim.PixelModel(rig, 0.5), T_S[keep], x0, None, PLANE, g=9.82)
    C = PLANE.basis().T @ b.cov_p @ PLANE.basis()
    margin = 0.0265 - np.sqrt(CHI2_2D_95 * np.linalg.eigvalsh(C)[-1])
    assert -values(p, rig.cameras, "margin", catch_radius_m=0.0265) == pytest.approx(margin, rel=1e-9)


def test_look_at_rotations_are_camera_look_at():
    rng = np.random.default_rng(3)
    c, t = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    R = look_at_rotations(c, t)
    for i in range(5):
        cam = estim.Camera.look_at(K2, c[i], t[i], (320, 240))
        np.testing.assert_allclose(R[i], cam.T_world_cam[:3, :3].T, atol=1e-12)
