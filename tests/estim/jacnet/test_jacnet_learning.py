"""The network that learns while it works (estim.jacnet.learning) on the analytic SCARA plant."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estim import Camera
from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork, position
from estim.jacnet.analytic import ScaraPlant, grid_points, measure_grid
from estim.jacnet.learning import LearningNetwork, LearningOptions, broyden_update

SHAPE = (5, 17, 8)


@pytest.fixture(scope="module")
def plant() -> ScaraPlant:
    return ScaraPlant.default()


@pytest.fixture(scope="module")
def net(plant) -> JacobianNetwork:
    return JacobianNetwork.fit(measure_grid(plant, shape=SHAPE))


def _bumped(plant: ScaraPlant, deg: float) -> ScaraPlant:
    """The plant with both cameras turned in place, yaw (+ left, - right) and pitch, as the paper's bump."""
    cams = []
    for sign, cam in zip((1.0, -1.0), (plant.cam_left, plant.cam_right)):
        T = cam.T_world_cam.copy()
        T[:3, :3] = (Rotation.from_euler("z", sign * deg, degrees=True).as_matrix() @ T[:3, :3]
                     @ Rotation.from_euler("x", -deg, degrees=True).as_matrix())
        cams.append(Camera(cam.K, T, cam.size_px, cam.dist, cam.name))
    return ScaraPlant(cams[0], cams[1], plant.l1_m, plant.l2_m, plant.base_world)


def _targets(plant: ScaraPlant, n: int, seed: int) -> np.ndarray:
    p, _ = grid_points(SHAPE)
    lo, hi = p.min(axis=0), p.max(axis=0)
    rng = np.random.default_rng(seed)
    pts = lo + 0.1 * (hi - lo) + 0.8 * (hi - lo) * rng.random((3 * n, 3))
    c = plant.visual_from_world(pts)
    return c[np.isfinite(c).all(axis=1)][:n]


def test_broyden_updates_converge_to_the_true_jacobian(plant):
    q0 = plant.inverse_kinematics(np.array([0.35, 0.05, 0.2]))
    J_true = plant.true_jacobian(q0)
    J = J_true @ Rotation.from_euler("z", 20, degrees=True).as_matrix() * 1.3  # 20 deg and 30 % off
    rng = np.random.default_rng(0)
    c0 = plant(q0)
    errs = []
    for _ in range(40):
        dq = J_true @ (0.01 * rng.standard_normal(3))  # ~0.01 px secants in random image directions
        dc = plant(q0 + dq) - c0
        J = broyden_update(J, dc, dq)
        assert np.allclose(J @ dc, dq)  # the secant equation holds after each update
        errs.append(np.linalg.norm(J - J_true) / np.linalg.norm(J_true))
    assert errs[0] > 0.05 and errs[-1] < 1e-4, errs[::8]  # the error shrinks on every direction moved


def test_broyden_refuses_a_zero_step():
    with pytest.raises(InvalidInputError, match="non-zero"):
        broyden_update(np.eye(3), np.zeros(3), np.ones(3))


def test_learning_off_is_exactly_the_fixed_network(plant, net):
    off = LearningNetwork(net, learn=False)
    for c in _targets(plant, 10, 1):
        r0 = position(net, c, plant, tol_px=0.5, max_cycles=6)
        r1, ev = off.position(c, plant, tol_px=0.5, max_cycles=6)
        np.testing.assert_allclose(r0.errors_px, r1.errors_px, rtol=0, atol=1e-9)  # eq. 13 rounding aside
        assert r0.node_index == r1.node_index and ev.n_broyden == 0 and ev.inserted == -1
    assert off.n_nodes == net.n_nodes


def test_after_a_bump_learning_detects_it_and_needs_fewer_cycles(plant, net):
    # 5 deg: this plant's narrower f = 500 px cameras move the targets by ~70 px (10 deg: ~170 px, off the
    # grid's image); the workcell's 10 deg experiment is sim.workcell.learning_run
    bumped = _bumped(plant, 5.0)
    warm, after = _targets(plant, 10, 2), _targets(bumped, 40, 3)
    cycles = {}
    for learn in (False, True):
        ln = LearningNetwork(net, learn=learn)
        for c in warm:
            ln.position(c, plant, tol_px=3.0, max_cycles=10)
        runs = [ln.position(c, bumped, tol_px=3.0, max_cycles=10) for c in after]
        cycles[learn] = np.array([r.cycles for r, _ in runs])
        assert all(r.converged for r, _ in runs)
        if learn:
            assert ln.n_bumps >= 1 and any(ev.bump_detected for _, ev in runs[:3])  # detected at once
            assert sum(ev.n_reanchored for _, ev in runs) > 0
    assert cycles[False].mean() >= 1.8
    assert cycles[True][10:].mean() <= cycles[False][10:].mean() - 0.5 and cycles[True].max() <= 5, cycles


def test_inserted_nodes_survive_the_save_load_round_trip(plant, net, tmp_path):
    bumped = _bumped(plant, 5.0)
    ln = LearningNetwork(net, LearningOptions(insert_after_cycles=1))
    for c in _targets(plant, 10, 4):
        ln.position(c, plant, tol_px=3.0, max_cycles=10)
    for c in _targets(bumped, 10, 5):
        ln.position(c, bumped, tol_px=3.0, max_cycles=10)
    assert ln.n_inserted >= 1 and ln.n_nodes == net.n_nodes + ln.n_inserted
    snap = ln.snapshot()
    path = snap.save(tmp_path / "learned.npz", dtype="float64")
    back = JacobianNetwork.load(path)
    for name in ("node_c_px", "node_q", "node_J"):
        np.testing.assert_array_equal(getattr(back, name), getattr(snap, name))
    c = _targets(bumped, 1, 6)[0]
    np.testing.assert_allclose(back.motor_for(c), snap.motor_for(c), rtol=0, atol=1e-12)


def test_options_are_checked():
    with pytest.raises(InvalidInputError, match="min_secant_px"):
        LearningOptions(min_secant_px=-1)
    with pytest.raises(InvalidInputError, match="bump_window"):
        LearningOptions(bump_window="10")
