"""The network-of-Jacobians workcell (Valencia 1996, section 4): arm, cameras, LEDs, measurement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estim.errors import GeometryError, InvalidInputError
from estim.jacnet import GridSamples, JacobianNetwork, position
from sim.workcell import (
    ArmGeometry,
    GridSpec,
    Repeatability,
    Workcell,
    WorkcellPlant,
    compare_modes,
    default_cameras,
    detect_leds,
    hfov_deg,
    measure_grid,
    mm_per_px,
    visibility_margin_px,
)
from sim.workcell.cell import Observation

SMALL_GRID = GridSpec(shape=(2, 3, 2), spacing_m=0.1, origin_world=(0.3, -0.2, 0.1))


@pytest.fixture(scope="module")
def exact_cell():
    """A noise-free workcell (no repeatability, no pixel noise)."""
    with Workcell(repeatability=Repeatability.none(), sigma_px=0.0) as cell:
        yield cell


@pytest.fixture(scope="module")
def sample_q(exact_cell):
    """Motor points spread over the workspace (corners, edges, centre), with their end points."""
    p = np.array([[0.25, -0.4, 0.05], [0.45, 0.4, 0.4], [0.35, 0.0, 0.22], [0.45, -0.4, 0.4], [0.25, 0.4, 0.05],
                  [0.30, 0.2, 0.30]])
    return exact_cell.geometry.inverse_kinematics(p, exact_cell.gripper_yaw_rad), p


# ---------------------------------------------------------------------- arm
def test_urdf_geometry_matches_pybullet_forward_kinematics(exact_cell):
    g = exact_cell.geometry
    assert (g.l1_m, g.l2_m) == (0.35, 0.35)
    assert g.column_limits_m == (0.0, 0.9)
    assert np.linalg.norm(g.led_gripper[0] - g.led_gripper[1]) == pytest.approx(0.05)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q4 = np.array([rng.uniform(0, 0.9), *rng.uniform(-2.0, 2.0, 3)])
        exact_cell.set_joints(q4)
        np.testing.assert_allclose(exact_cell.arm.led_positions(), g.led_positions(q4), atol=1e-6)


def test_inverse_kinematics_round_trip_and_column_is_height(exact_cell, sample_q):
    q, p = sample_q
    g = exact_cell.geometry
    np.testing.assert_allclose(g.end_point(g.with_wrist(q, exact_cell.gripper_yaw_rad)), p, atol=1e-12)
    np.testing.assert_allclose(q[:, 0], p[:, 2], atol=1e-12)  # z_end = q_column (URDF offsets)


def test_approximate_kinematics_differs_by_the_stated_perturbation(exact_cell, sample_q):
    true = exact_cell.geometry
    approx = true.perturbed()
    assert approx.l1_m / true.l1_m == pytest.approx(1.02)
    assert approx.l2_m / true.l2_m == pytest.approx(0.98)
    assert approx.shoulder_height_m - true.shoulder_height_m == pytest.approx(0.002)
    _, p = sample_q
    yaw = exact_cell.gripper_yaw_rad
    q_approx = approx.inverse_kinematics(p, yaw)
    miss_mm = 1e3 * np.linalg.norm(true.end_point(true.with_wrist(q_approx, yaw)) - p, axis=1)
    # +-2 % of 0.35 m links is 7 mm each: the approximate IK misses by millimetres, not metres
    assert np.all(miss_mm > 1.0) and np.all(miss_mm < 20.0)


def test_repeatability_is_half_to_two_mm_at_the_gripper(exact_cell, sample_q):
    q, _ = sample_q
    q4 = exact_cell.geometry.with_wrist(q, exact_cell.gripper_yaw_rad)
    rms_mm = 1e3 * Repeatability().gripper_rms_m(exact_cell.geometry, q4)
    assert np.all((rms_mm > 0.5) & (rms_mm < 2.0))
    draws = Repeatability().sample(np.repeat(q4[:1], 2000, axis=0), np.random.default_rng(1))
    scatter = exact_cell.geometry.end_point(draws)
    assert 1e3 * np.sqrt(((scatter - scatter.mean(axis=0)) ** 2).sum(axis=1).mean()) == pytest.approx(rms_mm[0], rel=0.1)


# ---------------------------------------------------------------------- cameras
def test_cameras_are_105_degree_distorted_and_non_aligned():
    left, right = default_cameras()
    for cam in (left, right):
        assert hfov_deg(cam) == pytest.approx(105.0, abs=0.5)
        assert cam.size_px == (640, 480)
        assert cam.dist[0] <= -0.25  # strong barrel distortion
    assert abs(left.c_world[2] - right.c_world[2]) > 0.05  # different heights
    assert not np.allclose(left.R_cam_world, right.R_cam_world, atol=0.1)


def test_whole_workspace_grid_is_visible_in_both_cameras(exact_cell):
    targets = GridSpec().targets().reshape(-1, 3)  # 680 nodes and their 6 probes each
    for cam in exact_cell.cameras:
        assert np.nanmin(visibility_margin_px(cam, targets)) > 30.0
    q = exact_cell.geometry.inverse_kinematics(targets, exact_cell.gripper_yaw_rad)
    not_seen = []
    for i, qi in enumerate(q):  # also no LED hidden by the arm, none merged
        exact_cell.move(qi)
        if not exact_cell.observe("analytic").visible:
            not_seen.append(i)
    assert not_seen == []


def test_about_two_mm_per_pixel():
    p, _ = GridSpec().points()
    for cam in default_cameras():
        scale = mm_per_px(cam, p)
        assert 1.7 < np.median(scale) < 2.4  # the paper's "1 px ~ 2 mm" (section 5)


# ---------------------------------------------------------------------- LEDs
def test_led_differencing_finds_both_leds_and_their_mean_matches_the_projection(exact_cell, sample_q):
    q, _ = sample_q
    for qi in q[:2]:  # two opposite corners of the workspace, full frames
        exact_cell.move(qi)
        on, off = exact_cell.render_leds()
        leds = exact_cell.geometry.led_positions(exact_cell.q_achieved)
        for i, cam in enumerate(exact_cell.cameras):
            d = detect_leds(on[i], off[i])
            assert d.visible and d.n_spots == 2
            np.testing.assert_allclose(d.uv_px, cam.project(leds.mean(axis=0)), atol=0.5)
            spots = cam.project(leds)
            want = math.degrees(math.atan2(*(spots[1] - spots[0])[::-1])) % 180.0
            got = math.degrees(d.angle_rad) % 180.0
            assert min(abs(got - want), 180.0 - abs(got - want)) < 3.0  # slope of the LED line


def test_identical_images_have_no_led():
    img = np.full((60, 80, 3), 90, dtype=np.uint8)
    d = detect_leds(img, img)
    assert not d.visible and d.reason == "no LED spot" and np.isnan(d.uv_px).all() and math.isnan(d.slope)


def test_analytic_mode_agrees_with_rendered_mode(exact_cell, sample_q):
    q, _ = sample_q
    agreement = compare_modes(exact_cell, q)
    assert np.isfinite(agreement.uv_diff_px).all()
    assert agreement.max_abs_px < 0.5
    assert np.nanmax(np.abs(np.degrees(agreement.angle_diff_rad))) < 3.0


def test_windowed_render_equals_the_full_frame(sample_q):
    q, _ = sample_q
    with Workcell(repeatability=Repeatability.none(), sigma_px=0.0, roi_half_px=None) as full, \
            Workcell(repeatability=Repeatability.none(), sigma_px=0.0) as windowed:
        for cell in (full, windowed):
            cell.move(q[2])
        a, b = windowed.observe("rendered"), full.observe("rendered")
        np.testing.assert_allclose(a.uv_px, b.uv_px, atol=1e-9)
        np.testing.assert_allclose(a.c_px, b.c_px, atol=1e-9)


def test_an_occluded_led_is_not_visible_in_either_mode(exact_cell, sample_q):
    import pybullet

    q, _ = sample_q
    exact_cell.move(q[2])
    leds = exact_cell.geometry.led_positions(exact_cell.q_achieved)
    cam = exact_cell.cameras[0]
    blocker_at = leds[0] + 0.2 * (cam.c_world - leds[0])  # a plate on the line of sight to LED a
    c = exact_cell.client
    vis = c.createVisualShape(pybullet.GEOM_SPHERE, radius=0.015, rgbaColor=[0, 0, 1, 1])
    col = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=0.015)
    body = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                             basePosition=blocker_at.tolist())
    try:
        for mode in ("analytic", "rendered"):
            obs = exact_cell.observe(mode)
            assert not obs.visible and np.isnan(obs.c_px).all()
            assert obs.reason.startswith("left: 1 spot")
            assert obs.detections[1].visible
    finally:
        c.removeBody(body)
    assert exact_cell.observe("analytic").visible


# ---------------------------------------------------------------------- measurement
def test_rendered_small_grid_gives_valid_grid_samples():
    with Workcell() as cell:
        m = measure_grid(cell, SMALL_GRID, "rendered", rng=np.random.default_rng(3), progress=False)
    s = m.samples
    assert isinstance(s, GridSamples)
    assert (s.n_nodes, s.n_probes, s.dim_visual, s.dim_motor) == (12, 6, 3, 3)
    assert m.dropped.size == 0 and s.grid_index.shape == (12, 3)
    assert m.node_p_world.shape == (12, 3) and m.probe_p_world.shape == (12, 6, 3)
    miss_mm = 1e3 * np.linalg.norm(m.node_p_world - m.target_world[:, 0], axis=1)
    assert np.all(miss_mm < 20.0)  # the approximate model lands within a couple of cm
    # +-15 mm probes move the end point by roughly 15 mm / (2 mm/px) in the images
    step_px = np.linalg.norm(s.delta_c_px, axis=-1)
    assert 2.0 < np.median(step_px) < 20.0
    JacobianNetwork.fit(s)


def test_four_visual_coordinates():
    with Workcell(n_visual=4) as cell:
        m = measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(0), progress=False)
        assert m.samples.dim_visual == 4
        obs = cell.observe("analytic", np.random.default_rng(1))
        np.testing.assert_allclose(obs.c_px, obs.uv_px.ravel())


def test_measurement_is_deterministic_with_seeds():
    with Workcell() as cell:
        a = measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(11), progress=False)
        b = measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(11), progress=False)
        c = measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(12), progress=False)
    np.testing.assert_array_equal(a.samples.node_c_px, b.samples.node_c_px)
    np.testing.assert_array_equal(a.samples.probe_c_px, b.samples.probe_c_px)
    np.testing.assert_array_equal(a.node_p_world, b.node_p_world)
    assert not np.array_equal(a.samples.node_c_px, c.samples.node_c_px)
    np.testing.assert_array_equal(a.samples.node_q, c.samples.node_q)  # commands do not depend on the noise


# Box centres (the paper's test points, section 5).
BOX_CENTRES = np.array([[0.275, -0.325, 0.125], [0.375, 0.075, 0.275], [0.425, 0.375, 0.375],
                        [0.325, -0.125, 0.075], [0.275, 0.225, 0.225], [0.425, -0.375, 0.325]])


def _position_box_centres(repeatability: Repeatability, seed: int) -> list:
    with Workcell(repeatability=repeatability) as cell:
        m = measure_grid(cell, rng=np.random.default_rng(seed), progress=False)  # analytic, 5 x 17 x 8
        assert m.samples.n_nodes == 680
        net = JacobianNetwork.fit(m.samples)
        plant = WorkcellPlant(cell, mode="analytic", rng=np.random.default_rng(seed + 1))
        out = []
        for p in BOX_CENTRES:
            # the target is what the cameras see with the end point exactly at p
            cell.set_joints(cell.command(cell.geometry.inverse_kinematics(p, cell.gripper_yaw_rad)))
            target_c = cell.observe("analytic", pixel_noise=False).c_px
            r = position(net, target_c, plant, tol_px=1.0, max_cycles=2)
            out.append((r, 1e3 * np.linalg.norm(plant.last_tool_position() - p)))
        return out


def test_network_from_the_paper_grid_positions_the_arm_within_a_pixel():
    # at the RT100's best repeatability (0.5 mm, section 4) every target is reached
    half = Repeatability(0.25e-3, 0.75e-3, 0.75e-3, 0.0)
    for r, error_mm in _position_box_centres(half, seed=0):
        assert r.converged and r.cycles <= 2, r.errors_px
        assert error_mm < 3.0  # ~2 mm per px


def test_default_repeatability_sets_a_noise_floor_near_one_pixel():
    # ~1 mm of landing scatter per move is ~0.5 px per coordinate: 1 px is the noise floor
    results = _position_box_centres(Repeatability(), seed=0)
    final_px = np.array([r.final_error_px for r, _ in results])
    assert np.median(final_px) < 1.0
    assert sum(r.converged for r, _ in results) >= len(results) // 2
    assert max(e for _, e in results) < 4.0


# ---------------------------------------------------------------------- bad input
def test_bad_inputs_raise_clear_errors():
    with pytest.raises(InvalidInputError, match="n_visual must be 3 or 4"):
        Workcell(n_visual=5)
    with pytest.raises(InvalidInputError, match="cameras must be two"):
        Workcell(cameras=(default_cameras()[0],))
    with pytest.raises(InvalidInputError, match="GridSpec.shape"):
        GridSpec(shape=(2, 0, 2))
    with pytest.raises(InvalidInputError, match="threshold"):
        detect_leds(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8), threshold=0)
    with pytest.raises(InvalidInputError, match="same shape"):
        detect_leds(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(InvalidInputError, match="rpy must be zero|cannot read"):
        ArmGeometry.from_urdf("/nonexistent/arm.urdf")
    with pytest.raises(InvalidInputError, match="Repeatability.sigma_column_m"):
        Repeatability(sigma_column_m=-1.0)
    with Workcell() as cell:
        with pytest.raises(InvalidInputError, match="mode must be 'analytic' or 'rendered'"):
            cell.observe("raytraced")
        with pytest.raises(InvalidInputError, match="rng must be a numpy.random.Generator"):
            measure_grid(cell, SMALL_GRID, progress=False)
        with pytest.raises(InvalidInputError, match="rng must be a numpy.random.Generator"):
            WorkcellPlant(cell)
        with pytest.raises(InvalidInputError, match="q must have shape"):
            cell.move([0.1, 0.2], np.random.default_rng(0))
        with pytest.raises(GeometryError, match="out of the arm's reach"):
            measure_grid(cell, GridSpec(shape=(2, 2, 2), origin_world=(0.8, 0.0, 0.1)),
                         rng=np.random.default_rng(0), progress=False)
        with pytest.raises(GeometryError, match="column = .* outside its limits"):
            cell.move([1.5, 0.0, 1.0], np.random.default_rng(0))
        with pytest.raises(InvalidInputError, match="on_missing"):
            measure_grid(cell, SMALL_GRID, rng=np.random.default_rng(0), on_missing="skip", progress=False)
        plant = WorkcellPlant(cell, rng=np.random.default_rng(0))
        c = plant(np.array([1.5, 0.0, 1.0]))  # the arm refuses: NaN, as position() expects
        assert np.isnan(c).all() and plant.last_reason.startswith("command refused")
        assert plant.last_observation is None
    obs_type = Observation  # the public result type of observe
    assert obs_type.__dataclass_params__.frozen


def test_client_cameras_and_views_are_public_and_follow_the_cell():
    """`client` is the physics client until `close`; assigning `cameras` (a turned platform) rebuilds `views`."""
    from sim.workcell.pantilt import turned

    cell = Workcell()
    try:
        assert not cell.closed
        assert cell.client.getNumBodies() >= 2  # the table and the arm
        views = cell.views
        assert cell.views is views  # built once
        left, right = cell.cameras
        cell.cameras = (turned(left, 0.05, 0.0), right)
        assert cell.views is not views
        assert np.allclose(cell.views[0].camera.T_world_cam, cell.cameras[0].T_world_cam)
        assert not np.allclose(cell.views[0].camera.T_world_cam, left.T_world_cam)
        with pytest.raises(InvalidInputError, match="two estim.Camera"):
            cell.cameras = (left,)  # type: ignore[assignment]
    finally:
        cell.close()
    assert cell.closed
    with pytest.raises(InvalidInputError, match="closed"):
        _ = cell.client
