"""The catching arm: URDF model, forward / inverse kinematics, pybullet motion."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from estim.errors import InvalidInputError
from sim.robot import (
    READY_APPROACH_WORLD,
    READY_TARGET_WORLD,
    ArmParameters,
    CatchingArm,
    check_limits,
    forward_kinematics,
    inverse_kinematics,
    link_transforms,
    lund2002_T_world_base,
    make_T_world_base,
    run_motion,
    urdf_xml,
)
from sim.robot.model import URDF_PATH, Box, Cylinder, composite_inertial, joint_table, link_table
from sim.scenario import load_scenario
from sim.world import BallSpec, ThrowWorld

PARAMS = ArmParameters()
T_WB = lund2002_T_world_base()
DT_S = 0.03 / 30  # ThrowWorld's physics step for the thesis's 30 ms frames
G = 9.82
PLANE_X_M = -3.0


def tennis_crossings(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Drag-free crossings of x = -3 m of `n` tennis-scenario throws: points (n, 3) [m], cup axes (n, 3)."""
    throws = load_scenario("tennis").throw
    points, approach = [], []
    for _ in range(n):
        p0, v0 = throws.sample(rng)
        t = (PLANE_X_M - p0[0]) / v0[0]
        g = np.array([0.0, 0.0, -G])
        points.append(p0 + v0 * t + 0.5 * g * t * t)
        v = v0 + g * t
        approach.append(-v / np.linalg.norm(v))  # the cup faces the incoming ball
    return np.array(points), np.array(approach)


def random_q(rng: np.random.Generator, n: int, shrink: float = 1.0) -> np.ndarray:
    mid = 0.5 * (PARAMS.lower_rad + PARAMS.upper_rad)
    half = 0.5 * (PARAMS.upper_rad - PARAMS.lower_rad) * shrink
    return mid + half * rng.uniform(-1.0, 1.0, size=(n, 6))


@pytest.fixture()
def world():
    with ThrowWorld(BallSpec.tennis(), g=G) as w:
        w.client.setPhysicsEngineParameter(fixedTimeStep=DT_S, numSubSteps=0)
        yield w


@pytest.fixture()
def arm(world):
    return CatchingArm(world.client)


# ---------------------------------------------------------------------- model and URDF
def test_shipped_urdf_is_the_generated_one():
    assert URDF_PATH.read_text(encoding="utf-8") == urdf_xml(), "regenerate with sim.robot.model.write_urdf()"


def test_urdf_joints_and_limits_come_from_the_parameters():
    root = ET.fromstring(urdf_xml())
    joints = {j.get("name"): j for j in root.iter("joint")}
    assert [j.get("type") for j in joints.values()] == ["revolute"] * 6 + ["fixed"]
    for i, lim in enumerate(PARAMS.limits):
        el = joints[f"joint{i + 1}"].find("limit")
        assert float(el.get("lower")) == pytest.approx(lim.lower_rad, abs=1e-9)
        assert float(el.get("upper")) == pytest.approx(lim.upper_rad, abs=1e-9)
        assert float(el.get("velocity")) == pytest.approx(lim.velocity_radps, rel=1e-9)
        assert float(el.get("effort")) == pytest.approx(lim.effort_nm, rel=1e-9)
    # IRB-2000-like speeds: 100-200 deg/s on the main axes, faster wrist.
    assert np.all((np.degrees(PARAMS.velocity_radps[:3]) >= 100) & (np.degrees(PARAMS.velocity_radps[:3]) <= 200))
    assert np.all(np.degrees(PARAMS.velocity_radps[3:]) <= 450)


def test_zero_pose_geometry_matches_the_documented_lengths():
    frames = link_transforms(np.zeros(6))
    p = PARAMS
    wrist = frames["link5"][:3, 3]  # axis 5 passes through the wrist centre
    np.testing.assert_allclose(wrist, [p.forearm_m, 0.0, p.shoulder_z_m + p.upper_arm_m], atol=1e-12)
    # Spherical wrist: axes 4 and 6 are the link x axes through the wrist centre, axis 5 the y axis there.
    for name in ("link4", "link6"):
        offset = frames[name][:3, 3] - wrist
        assert np.linalg.norm(np.cross(offset, frames[name][:3, 0])) < 1e-12
    capture = frames["capture_point"]
    np.testing.assert_allclose(capture[:3, 3], wrist + [p.wrist_to_flange_m + p.tool_length_m, 0, 0], atol=1e-12)
    np.testing.assert_allclose(capture[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)  # cup axis along the flange x
    assert p.tool_length_m == 0.35  # the thesis's gripper_length (section 8)
    assert p.reach_wrist_m == pytest.approx(1.56)


def test_composite_inertia_is_exact_for_split_and_rotated_solids():
    whole = Box((0.4, 0.2, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    halves = (Box((0.2, 0.2, 0.1), (-0.1, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0),
              Box((0.2, 0.2, 0.1), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0))
    np.testing.assert_allclose(composite_inertial(halves).inertia_kgm2, whole.inertia_com(), atol=1e-15)
    turned = composite_inertial((Box((0.2, 0.4, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), 2.0),))
    np.testing.assert_allclose(turned.inertia_kgm2, whole.inertia_com(), atol=1e-15)
    rod = Cylinder(0.05, 1.0, (0.0, 0.0, 0.0), (0.0, math.pi / 2, 0.0), 3.0)  # along x
    I = np.array(composite_inertial((rod,)).inertia_kgm2)
    np.testing.assert_allclose(np.diag(I), [3 * 0.05**2 / 2, 3 * (3 * 0.05**2 + 1) / 12, 3 * (3 * 0.05**2 + 1) / 12])


def test_pybullet_loads_the_masses_and_inertias_of_the_model(arm, world):
    c = world.client
    by_name = {link.name: link for link in link_table(PARAMS)}
    for j in range(c.getNumJoints(arm.body_id)):
        name = c.getJointInfo(arm.body_id, j)[12].decode()
        mass, _, inertia_diag = c.getDynamicsInfo(arm.body_id, j)[:3]
        ours = by_name[name].inertial
        assert mass == pytest.approx(ours.mass_kg, rel=1e-9)
        I = np.array(ours.inertia_kgm2)
        assert np.abs(I - np.diag(np.diag(I))).max() < 1e-12  # principal axes = link axes
        np.testing.assert_allclose(inertia_diag, np.diag(I), rtol=1e-7)
    moving = [link.inertial.mass_kg for link in link_table(PARAMS)[1:4]]
    assert all(20.0 <= m <= 100.0 for m in moving)  # tens of kg for column, upper arm, forearm


# ---------------------------------------------------------------------- base pose
def test_base_pose_is_eq_4_5_rotated_towards_negative_y():
    printed = np.array([[0.9064, 0.4233, 0.0, -4.0], [-0.4233, 0.9064, 0.0, 0.0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(T_WB, printed, atol=1e-3)  # eq. 4.5 (Lund 2002), rounded in print
    x_axis = T_WB[:3, 0]
    assert x_axis[1] < 0  # "from the negative x-axis towards the negative y-axis": the robot faces the throws
    assert math.degrees(math.atan2(-x_axis[1], x_axis[0])) == pytest.approx(25.0, abs=1e-9)
    np.testing.assert_allclose(T_WB[:3, :3].T @ T_WB[:3, :3], np.eye(3), atol=1e-15)


# ---------------------------------------------------------------------- forward kinematics
def test_forward_kinematics_matches_pybullet_link_states(arm, world):
    rng = np.random.default_rng(11)
    c = world.client
    names = {c.getJointInfo(arm.body_id, j)[12].decode(): j for j in range(c.getNumJoints(arm.body_id))}
    worst_p = worst_r = 0.0
    for q in random_q(rng, 40):
        arm.reset(q)
        frames = link_transforms(q)
        for name, j in names.items():
            ls = c.getLinkState(arm.body_id, j, computeForwardKinematics=True)
            R_pb = np.array(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            T = T_WB @ frames[name]
            worst_p = max(worst_p, float(np.abs(np.array(ls[4]) - T[:3, 3]).max()))
            worst_r = max(worst_r, float(np.abs(R_pb - T[:3, :3]).max()))
        p, R = arm.capture_point_world()
        T = forward_kinematics(q, T_world_base=T_WB)
        np.testing.assert_allclose(p, T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-6)
    assert worst_p <= 1e-6 and worst_r <= 1e-6


# ---------------------------------------------------------------------- inverse kinematics
def test_ik_round_trip_over_the_tennis_catch_region(arm):
    points, approach = tennis_crossings(200, np.random.default_rng(5))
    assert points[:, 1].min() < -0.9 and points[:, 1].max() > -0.6 and np.ptp(points[:, 2]) > 0.5
    for i, (p, a) in enumerate(zip(points, approach)):
        r = inverse_kinematics(p, a, T_world_base=T_WB)
        assert r.reachable, (p, a, r.reason)
        assert check_limits(r.q_rad).ok
        T = forward_kinematics(r.q_rad, T_world_base=T_WB)
        assert np.linalg.norm(T[:3, 3] - p) <= 0.5e-3 and r.position_error_m <= 1e-9
        assert math.acos(min(1.0, T[:3, 2] @ a)) <= 1e-6 and r.orientation_error_rad <= 1e-6
        if i % 20 == 0:  # and by pybullet's own kinematics
            arm.reset(r.q_rad)
            p_pb, R_pb = arm.capture_point_world()
            assert np.linalg.norm(p_pb - p) <= 0.5e-3 and R_pb[:, 2] @ a > math.cos(1e-5)


def test_ik_with_fixed_roll_reproduces_the_whole_frame():
    rng = np.random.default_rng(7)
    for q in random_q(rng, 100, shrink=0.6):
        T = forward_kinematics(q, T_world_base=T_WB)
        r = inverse_kinematics(T[:3, 3], R_world_capture=T[:3, :3], T_world_base=T_WB, q_seed_rad=q)
        assert r.reachable, r.reason
        T_back = forward_kinematics(r.q_rad, T_world_base=T_WB)
        np.testing.assert_allclose(T_back, T, atol=1e-9)
        np.testing.assert_allclose(r.q_rad, q, atol=1e-8)  # seeded with itself: the same branch


def test_ik_handles_shoulder_and_elbow_offsets():
    params = ArmParameters(shoulder_offset_m=0.15, elbow_offset_m=0.12)
    rng = np.random.default_rng(8)
    solved = 0
    for q in random_q(rng, 100, shrink=0.7):
        T = forward_kinematics(q, params)
        r = inverse_kinematics(T[:3, 3], T[:3, 2], params=params, q_seed_rad=q)
        if not r.reachable:  # another branch may be needed only outside the limits: must say so
            assert "joint" in r.reason
            continue
        solved += 1
        T_back = forward_kinematics(r.q_rad, params)
        assert np.linalg.norm(T_back[:3, 3] - T[:3, 3]) < 1e-9 and T_back[:3, 2] @ T[:3, 2] > 1 - 1e-12
    assert solved >= 95


def test_unreachable_targets_are_flagged_not_clipped():
    far = inverse_kinematics([1.0, 0.0, 1.5], [1.0, 0.0, 0.0], T_world_base=T_WB)  # 5 m from the base
    assert not far.reachable and "beyond reach" in far.reason and np.isnan(far.q_rad).all()
    # Just below the pedestal's foot, in front: axis 2 would have to bend beyond its range.
    low = inverse_kinematics([-3.0, -0.75, 0.3], READY_APPROACH_WORLD, T_world_base=T_WB)
    assert not low.reachable and "joint limits" in low.reason
    assert not check_limits(low.q_rad).ok  # the offending solution, not a clipped one
    # Base frame: the wrist centre 0.45 m below the capture point, 5 cm from axis 2 (the arm folds to 0.14 m).
    inside = inverse_kinematics([0.0, 0.0, PARAMS.shoulder_z_m + 0.45 + 0.05], [0.0, 0.0, 1.0])
    assert not inside.reachable and "too close" in inside.reason and np.isnan(inside.q_rad).all()


def test_ik_rejects_bad_inputs():
    with pytest.raises(InvalidInputError):
        inverse_kinematics([-3.0, -0.75, 1.6], T_world_base=T_WB)
    with pytest.raises(InvalidInputError):
        inverse_kinematics([-3.0, -0.75, 1.6], [1, 0, 0], R_world_capture=np.eye(3))
    with pytest.raises(InvalidInputError):
        inverse_kinematics([-3.0, -0.75, 1.6], [0, 0, 0])
    with pytest.raises(InvalidInputError):
        inverse_kinematics([-3.0, -0.75], [1, 0, 0])


def test_ready_pose_is_a_catch_pose_near_the_middle_of_the_region():
    q_ready = np.array(PARAMS.q_ready_rad)
    assert check_limits(q_ready).ok
    T = forward_kinematics(q_ready, T_world_base=T_WB)
    assert np.linalg.norm(T[:3, 3] - READY_TARGET_WORLD) < 0.15
    assert T[:3, 2] @ np.array(READY_APPROACH_WORLD) > math.cos(math.radians(5.0))
    # READY_* is the drag-free nominal crossing of the thesis throw, facing the ball.
    throws = load_scenario("tennis").throw
    p0, v0 = throws.nominal()
    t = (PLANE_X_M - p0[0]) / v0[0]
    v = v0 + np.array([0.0, 0.0, -G]) * t
    np.testing.assert_allclose(p0 + v0 * t + [0, 0, -0.5 * G * t * t], READY_TARGET_WORLD, atol=1e-6)
    np.testing.assert_allclose(-v / np.linalg.norm(v), READY_APPROACH_WORLD, atol=1e-7)


# ---------------------------------------------------------------------- the arm in pybullet
def test_arm_starts_at_ready_and_holds_still_under_gravity(arm, world):
    np.testing.assert_allclose(arm.joint_positions(), PARAMS.q_ready_rad, atol=1e-12)
    for _ in range(500):
        world.client.stepSimulation()
    np.testing.assert_allclose(arm.joint_positions(), PARAMS.q_ready_rad, atol=1e-5)
    assert np.abs(arm.joint_velocities()).max() < 1e-3
    assert arm.at_target(1e-5, tol_radps=1e-3) and arm.check_limits().ok


def test_commands_outside_the_limits_are_refused(arm):
    q = np.array(PARAMS.q_ready_rad)
    q[2] = PARAMS.upper_rad[2] + 0.01
    with pytest.raises(InvalidInputError, match="joint3"):
        arm.command(q)
    with pytest.raises(InvalidInputError):
        arm.command([0.0] * 5)
    with pytest.raises(InvalidInputError):
        arm.command([np.nan] * 6)
    np.testing.assert_array_equal(arm.q_target_rad, PARAMS.q_ready_rad)  # unchanged


def test_moves_from_ready_to_catch_poses_in_time_and_within_limits(arm, world):
    points, approach = tennis_crossings(300, np.random.default_rng(9))
    solutions = [inverse_kinematics(p, a, T_world_base=T_WB) for p, a in zip(points, approach)]
    assert all(s.reachable for s in solutions)
    q_ready = np.array(PARAMS.q_ready_rad)
    lower_bound = np.array([arm.minimum_move_time_s(s.q_rad, q_ready) for s in solutions])
    hardest = np.argsort(lower_bound)[-8:]  # the longest moves, plus a few ordinary ones
    chosen = list(hardest) + [0, 1, 2, 3]
    c = world.client
    for k in chosen:
        arm.reset(q_ready)  # a new throw: set up at the ready pose
        trace = run_motion(arm, solutions[k].q_rad, dt_s=DT_S, duration_s=0.45, tol_rad=1e-4)
        assert trace.reached and trace.time_to_target_s <= 0.4, (k, trace.time_to_target_s)
        assert trace.time_to_target_s >= lower_bound[k] - DT_S  # no faster than full speed allows
        # Never beyond the limits (the constraint solver overshoots the speed by ~1e-5 relative).
        assert np.all(np.abs(trace.qd_radps) <= PARAMS.velocity_radps * (1 + 1e-3))
        assert np.all((trace.q_rad >= PARAMS.lower_rad) & (trace.q_rad <= PARAMS.upper_rad))
        torques = np.array([s[3] for s in c.getJointStates(arm.body_id, arm.joint_indices)])
        assert np.all(np.abs(torques) <= PARAMS.effort_nm * (1 + 1e-6))
        p, R = arm.capture_point_world()
        assert np.linalg.norm(p - points[k]) <= 0.5e-3
        assert R[:, 2] @ approach[k] > math.cos(math.radians(0.05))


def test_an_offset_arm_on_another_base_matches_its_forward_kinematics(tmp_path, world):
    params = dataclasses.replace(PARAMS, shoulder_offset_m=0.1, elbow_offset_m=0.1)
    path = tmp_path / "offset.urdf"
    path.write_text(urdf_xml(params))
    T_world_base = make_T_world_base((1.0, 2.0, 0.0), math.pi)  # any base pose, here turned half a turn
    arm = CatchingArm(world.client, T_world_base, params=params, urdf_path=path, q_ready_rad=np.zeros(6))
    q = random_q(np.random.default_rng(3), 1, shrink=0.5)[0]
    arm.reset(q)
    p, _ = arm.capture_point_world()
    T = forward_kinematics(q, params, arm.T_world_base)
    np.testing.assert_allclose(p, T[:3, 3], atol=1e-6)
    assert len(joint_table(params)) == 7


def test_accelerations_stay_within_the_limits(arm):
    """The reference trajectory respects the acceleration limits, and so do the joints themselves."""
    for target in ((-3.0, -1.1, 1.2), (-3.0, -0.45, 2.1), (-3.0, -1.0, 2.1)):
        arm.reset(PARAMS.q_ready_rad)
        ik = arm.inverse_kinematics(np.array(target), np.array([0.958, 0.24, 0.144]))
        trace = run_motion(arm, ik.q_rad, dt_s=DT_S, duration_s=0.6, tol_rad=1e-4)
        assert trace.reached and trace.time_to_target_s <= 0.5
        qdd = np.abs(np.diff(trace.qd_radps, axis=0)) / DT_S
        assert np.all(qdd <= PARAMS.acceleration_radps2 * 1.02), (qdd.max(axis=0) / PARAMS.acceleration_radps2)
