"""JacobianNetwork: lookup, eq. 13, inversion, files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estim.errors import DatasetError, InvalidInputError
from estim.jacnet import JacobianNetwork, MotorVisualNetwork
from estim.jacnet.analytic import ScaraPlant, measure_grid


@pytest.fixture(scope="module")
def plant() -> ScaraPlant:
    return ScaraPlant.default()


@pytest.fixture(scope="module")
def net(plant) -> JacobianNetwork:
    return JacobianNetwork.fit(measure_grid(plant, shape=(3, 6, 4), spacing_m=0.1, origin_world=(0.25, -0.35, 0.0)))


def _random_net(rng, n=40, dv=3, dm=3):
    return JacobianNetwork(rng.uniform(0, 300, (n, dv)), rng.normal(size=(n, dm)), rng.normal(size=(n, dm, dv)))


def test_eq13_sign_is_c_minus_c0():
    # one node, an exactly linear map q = q0 + J (c - c0): the open-loop move is exact
    rng = np.random.default_rng(0)
    c0, q0, J = np.array([100.0, 200.0, 150.0]), np.array([0.1, 0.2, 0.3]), rng.normal(size=(3, 3))
    net = JacobianNetwork(c0[None], q0[None], J[None])
    c = c0 + np.array([3.0, -2.0, 1.0])
    np.testing.assert_allclose(net.motor_for(c), q0 + J @ (c - c0))
    assert not np.allclose(net.motor_for(c), q0 + J @ (c0 - c))  # the paper's printed sign


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 20))
def test_nearest_equals_brute_force(seed, m):
    rng = np.random.default_rng(seed)
    net = _random_net(rng)
    c = rng.uniform(-50, 350, (m, 3))
    idx, d = net.nearest(c)
    d_all = np.linalg.norm(c[:, None, :] - net.node_c_px[None], axis=2)
    np.testing.assert_allclose(d, d_all.min(axis=1))
    np.testing.assert_array_equal(d_all[np.arange(m), idx], d_all.min(axis=1))
    # the motor metric, with enough candidates to be exact, equals brute force under J^T J
    idx_m, d_m = net.nearest(c, "motor", k_candidates=net.n_nodes)
    dq = np.einsum("nav,mnv->mna", net.node_J, c[:, None, :] - net.node_c_px[None])
    dm_all = np.linalg.norm(dq, axis=2)
    np.testing.assert_allclose(d_m, dm_all.min(axis=1), rtol=1e-9)
    np.testing.assert_allclose(dm_all[np.arange(m), idx_m], dm_all.min(axis=1), rtol=1e-9)


def test_single_and_batch_agree_and_fast_path(net, plant):
    rng = np.random.default_rng(1)
    q = plant.inverse_kinematics(rng.uniform([0.3, -0.3, 0.05], [0.4, 0.3, 0.3], (25, 3)))
    c = plant.visual(q)
    batch = net.motor_for(c)
    assert batch.shape == (25, 3)
    for k in range(25):
        np.testing.assert_allclose(net.motor_for(c[k]), batch[k])
        q_fast, i = net.motor_for_point(c[k])
        np.testing.assert_allclose(q_fast, batch[k])
        assert i == net.nearest(c[k])[0]
    # eq. 13 from a coarse 10 cm grid: a rough open-loop move (feedback does the rest)
    assert np.max(np.abs(batch - q)) < 0.1
    with pytest.raises(InvalidInputError, match="c_px must have shape"):
        net.motor_for(np.zeros((2, 4)))
    with pytest.raises(InvalidInputError, match="c_px holds NaN"):
        net.motor_for([np.nan, 1.0, 2.0])
    with pytest.raises(InvalidInputError, match="metric must be"):
        net.motor_for(c[0], metric="mahalanobis")


def test_motor_metric_option(net, plant):
    q = plant.inverse_kinematics([0.33, 0.05, 0.12])
    c = plant.visual(q)
    q_m = net.motor_for(c, metric="motor", motor_metric=[1.0, 0.35**2, 0.35**2])
    assert np.max(np.abs(q_m - q)) < 0.05
    with pytest.raises(InvalidInputError, match="positive definite"):
        net.nearest(c, "motor", motor_metric=-np.eye(3))


def test_inverse_network(net, plant):
    inv = net.inverse()
    assert isinstance(inv, MotorVisualNetwork) and inv.node_J_inv.shape == (net.n_nodes, 3, 3)
    np.testing.assert_allclose(np.einsum("nav,nvb->nab", net.node_J, inv.node_J_inv),
                               np.broadcast_to(np.eye(3), (net.n_nodes, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(inv.visual_for(net.node_q), net.node_c_px)
    q = plant.inverse_kinematics([0.3, 0.02, 0.1])
    assert np.linalg.norm(inv.visual_for(q) - plant.visual(q)) < 10.0  # [px], 10 cm grid


def test_inverse_of_four_visual_coordinates():
    plant4 = ScaraPlant.default(n_visual=4)
    net4 = JacobianNetwork.fit(measure_grid(plant4, shape=(2, 2, 2)))
    inv = net4.inverse()
    assert inv.node_J_inv.shape == (8, 4, 3)
    np.testing.assert_allclose(np.einsum("nav,nvb->nab", net4.node_J, inv.node_J_inv),
                               np.broadcast_to(np.eye(3), (8, 3, 3)), atol=1e-9)
    # J^+ is the visual Jacobian dc/dq of the plant
    Jv = plant4.visual_jacobian(net4.node_q)
    assert np.max(np.linalg.norm(inv.node_J_inv - Jv, axis=(1, 2)) / np.linalg.norm(Jv, axis=(1, 2))) < 1e-3


def test_storage_size(net):
    assert net.nbytes_per_node == 60 <= 80
    assert net.n_nodes == 72 and net.local_radius_px.shape == (72,)


def test_save_load_round_trip(net, tmp_path):
    path = net.save(tmp_path / "net.npz")
    back = JacobianNetwork.load(path)
    for a, b in ((back.node_c_px, net.node_c_px), (back.node_q, net.node_q), (back.node_J, net.node_J)):
        assert a.dtype == np.float64
        np.testing.assert_array_equal(a, b.astype(np.float32).astype(np.float64))
    assert back.report.method == "finite_difference"
    # deterministic bytes, and float64 storage is lossless
    net.save(tmp_path / "again.npz")
    assert (tmp_path / "net.npz").read_bytes() == (tmp_path / "again.npz").read_bytes()
    exact = JacobianNetwork.load(net.save(tmp_path / "f64.npz", dtype="float64"))
    np.testing.assert_array_equal(exact.node_J, net.node_J)
    assert path.stat().st_size < 2 * 60 * net.n_nodes + 2000


def test_save_refuses_to_overwrite(net, tmp_path):
    path = net.save(tmp_path / "net.npz")
    with pytest.raises(DatasetError, match="already exists"):
        net.save(path)
    net.save(path, overwrite=True)


def test_load_bad_files(net, tmp_path):
    with pytest.raises(DatasetError, match="no such Jacobian network file"):
        JacobianNetwork.load(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(DatasetError, match="not a readable Jacobian network file"):
        JacobianNetwork.load(garbage)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(net.save(tmp_path / "full.npz").read_bytes()[:200])
    with pytest.raises(DatasetError):
        JacobianNetwork.load(truncated)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, c_px=np.zeros((2, 3)))
    with pytest.raises(DatasetError, match="no metadata"):
        JacobianNetwork.load(foreign)
    bad = JacobianNetwork(net.node_c_px, net.node_q, net.node_J)
    path = bad.save(tmp_path / "bad.npz")
    with np.load(path) as z:
        members = {k: z[k] for k in z.files}
    members["J"] = members["J"][:, :2]
    np.savez(tmp_path / "misshaped.npz", **members)
    with pytest.raises(DatasetError, match="array 'J' has shape"):
        JacobianNetwork.load(tmp_path / "misshaped.npz")


def test_grid_samples_file_round_trip(tmp_path):
    from estim.jacnet import load_samples, save_samples
    from estim.jacnet.analytic import ScaraPlant, measure_grid

    samples = measure_grid(ScaraPlant.default(), (3, 3, 2), 0.05, (0.25, -0.05, 0.1), 0.015)
    truth = {"node_p_world": np.zeros((samples.n_nodes, 3))}
    path = save_samples(samples, tmp_path / "grid.npz", truth=truth, metadata={"note": "test"})
    back, truth_back, meta = load_samples(path)
    np.testing.assert_array_equal(back.probe_c_px, samples.probe_c_px)
    np.testing.assert_array_equal(back.grid_index, samples.grid_index)
    assert set(truth_back) == {"node_p_world"} and meta["note"] == "test"
    with pytest.raises(DatasetError, match="already exists"):
        save_samples(samples, path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        load_samples(path)
