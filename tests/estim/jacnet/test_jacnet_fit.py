"""Fitting the network: finite differences (the paper) and the GTSAM factor graph."""

from __future__ import annotations

import numpy as np
import pytest

from estim.errors import InvalidInputError
from estim.jacnet import GridSamples, JacobianNetwork
from estim.jacnet.analytic import ScaraPlant, grid_points, measure_grid
from estim.jacnet.fit import fit_factor_graph, neighbour_edges

SIGMA_Q = np.array([1e-3, 3e-3, 3e-3])  # repeatability: z [m], shoulder [rad], elbow [rad]


@pytest.fixture(scope="module")
def plant() -> ScaraPlant:
    return ScaraPlant.default()


def _true_J(plant, shape=(5, 17, 8)):
    p, _ = grid_points(shape)
    return plant.true_jacobian(plant.inverse_kinematics(p))


def _rel_err(J, J_true):
    return np.linalg.norm(J - J_true, axis=(1, 2)) / np.linalg.norm(J_true, axis=(1, 2))


@pytest.mark.parametrize("n_visual", [3, 4])
def test_central_finite_differences_converge_at_second_order(n_visual):
    plant = ScaraPlant.default(n_visual=n_visual)
    J_true = _true_J(plant, (3, 5, 3))
    errs = []
    for h in (0.02, 0.01, 0.005):
        s = measure_grid(plant, shape=(3, 5, 3), probe_m=h)
        errs.append(np.median(_rel_err(JacobianNetwork.fit(s).node_J, J_true)))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), (errs, ratios)  # O(h^2): halving h quarters the error
    assert errs[0] < 1e-3


def test_forward_differences_converge_at_first_order(plant):
    J_true = _true_J(plant, (3, 5, 3))
    errs = [np.median(_rel_err(JacobianNetwork.fit(measure_grid(plant, shape=(3, 5, 3), probe_m=h,
                                                                 central=False)).node_J, J_true))
            for h in (0.01, 0.005)]
    assert 1.7 < errs[0] / errs[1] < 2.3, errs


def test_network_jacobian_matches_numerical_derivative_of_inverse_map(plant):
    shape = (2, 3, 2)
    s = measure_grid(plant, shape=shape, probe_m=0.005)
    net = JacobianNetwork.fit(s)
    eps = 1e-2  # [px]
    c0, q0 = net.node_c_px, net.node_q
    for v in range(3):
        dc = np.zeros(3)
        dc[v] = eps
        num = (plant.motor_from_visual(c0 + dc, q0) - plant.motor_from_visual(c0 - dc, q0)) / (2 * eps)
        np.testing.assert_allclose(net.node_J[:, :, v], num, rtol=2e-4, atol=1e-4 * np.abs(num).max())
    assert np.max(_rel_err(net.node_J, _true_J(plant, shape))) < 1e-4  # and the analytic (dc/dq)^+


@pytest.fixture(scope="module")
def noisy(plant):
    return measure_grid(plant, sigma_px=0.5, sigma_q=SIGMA_Q, rng=np.random.default_rng(20240601))


def test_factor_graph_beats_finite_differences_under_noise(plant, noisy):
    J_true = _true_J(plant)
    fd = JacobianNetwork.fit(noisy, "finite_difference")
    fg = JacobianNetwork.fit(noisy, "factor_graph", sigma_px=0.5)
    e_fd, e_fg = np.median(_rel_err(fd.node_J, J_true)), np.median(_rel_err(fg.node_J, J_true))
    # measured: FD 0.17, FG 0.043 (ratio ~4); require at least a factor 2.5
    assert e_fd / e_fg > 2.5, (e_fd, e_fg)
    assert np.mean(_rel_err(fg.node_J, J_true) < _rel_err(fd.node_J, J_true)) > 0.8
    # q_i estimates f^-1(c_i measured) better than the recorded q_i do
    q_true = plant.motor_from_visual(noisy.node_c_px, noisy.node_q)
    e_q_meas = np.median(np.abs(noisy.node_q - q_true) / SIGMA_Q)
    e_q_fg = np.median(np.abs(fg.node_q - q_true) / SIGMA_Q)
    assert e_q_fg < 0.8 * e_q_meas, (e_q_meas, e_q_fg)
    rep = fg.report
    assert rep.method == "factor_graph" and rep.solver == "multifrontal" and rep.n_edges == 1779
    # 680 node factors + one factor per edge (both links and the smoothness, stacked)
    assert rep.n_factors == 680 + 1779
    # sigma_q estimated from the probe residuals, close to the truth
    np.testing.assert_allclose(rep.sigma_q, SIGMA_Q, rtol=0.3)


def test_factor_graph_without_grid_index_uses_visual_neighbours(plant):
    s = measure_grid(plant, shape=(3, 6, 4), sigma_px=0.5, sigma_q=SIGMA_Q, rng=np.random.default_rng(7))
    s_free = GridSamples(s.node_c_px, s.node_q, s.probe_c_px, s.probe_q)  # same data, no grid coordinates
    edges = neighbour_edges(s_free, k_neighbours=6)
    assert edges.shape[1] == 2 and np.all(edges[:, 0] < edges[:, 1])
    J_true = _true_J(plant, (3, 6, 4))
    fd = JacobianNetwork.fit(s_free)
    fg = JacobianNetwork.fit(s_free, "factor_graph")
    assert np.median(_rel_err(fg.node_J, J_true)) < 0.6 * np.median(_rel_err(fd.node_J, J_true))


def test_subgraph_solver_equals_multifrontal(plant):
    s = measure_grid(plant, shape=(3, 4, 3), sigma_px=0.5, sigma_q=SIGMA_Q, rng=np.random.default_rng(1))
    kw = dict(sigma_q=SIGMA_Q, sigma_link=1e-3, sigma_smooth=1e-4, n_refine=0)
    _, q1, J1, _ = fit_factor_graph(s, solver="multifrontal", **kw)
    _, q2, J2, rep = fit_factor_graph(s, solver="subgraph", **kw)
    assert rep.solver == "subgraph"
    np.testing.assert_allclose(J2, J1, rtol=1e-6, atol=1e-9 * np.abs(J1).max())
    np.testing.assert_allclose(q2, q1, rtol=1e-6, atol=1e-9)


def test_fit_option_errors(plant):
    s = measure_grid(plant, shape=(2, 2, 2))
    with pytest.raises(InvalidInputError, match="finite_difference' takes no weights; got sigma_px"):
        JacobianNetwork.fit(s, "finite_difference", sigma_px=0.5)
    with pytest.raises(InvalidInputError, match="method must be"):
        JacobianNetwork.fit(s, "newton")
    with pytest.raises(InvalidInputError, match="sigma_q must be a scalar or have dm = 3"):
        JacobianNetwork.fit(s, "factor_graph", sigma_q=[1.0, 2.0])
    with pytest.raises(InvalidInputError, match="sigma_link must be finite and > 0"):
        JacobianNetwork.fit(s, "factor_graph", sigma_link=-1.0)
    with pytest.raises(InvalidInputError, match="solver must be"):
        JacobianNetwork.fit(s, "factor_graph", solver="cg")
    forward = measure_grid(plant, shape=(2, 2, 2), central=False)
    with pytest.raises(InvalidInputError, match="pass sigma_q explicitly"):
        JacobianNetwork.fit(forward, "factor_graph")
    assert JacobianNetwork.fit(forward, "factor_graph", sigma_q=1e-3).n_nodes == 8


def test_tiled_solver_matches_global_solve(plant):
    s = measure_grid(plant, shape=(4, 8, 4), sigma_px=0.5, sigma_q=SIGMA_Q, rng=np.random.default_rng(2))
    _, _, J_glob, _ = fit_factor_graph(s, solver="multifrontal")
    _, _, J_tile, rep = fit_factor_graph(s, solver="tiled", tile=3, tile_margin=2)
    assert rep.solver == "tiled"
    rel = np.linalg.norm(J_tile - J_glob, axis=(1, 2)) / np.linalg.norm(J_glob, axis=(1, 2))
    assert np.median(rel) < 0.02  # measured ~0.5 % on the 680-node grid
    s_free = GridSamples(s.node_c_px, s.node_q, s.probe_c_px, s.probe_q)
    with pytest.raises(InvalidInputError, match="needs samples.grid_index"):
        fit_factor_graph(s_free, solver="tiled")


def test_refined_fit_is_one_solve_with_the_reported_weights(plant):
    # the refining re-solve reuses the graph and swaps only the edge weights: its answer must be a
    # fresh single solve with the weights it reports (catches stale weights in the reused factors)
    s = measure_grid(plant, shape=(3, 5, 4), sigma_px=0.5, sigma_q=SIGMA_Q, rng=np.random.default_rng(5))
    _, q1, J1, rep = fit_factor_graph(s, solver="multifrontal", n_refine=2)
    _, q0, J0, _ = fit_factor_graph(s, solver="multifrontal", n_refine=0, sigma_q=rep.sigma_q,
                                    sigma_link=rep.sigma_link, sigma_smooth=rep.sigma_smooth)
    np.testing.assert_allclose(J1, J0, rtol=1e-9, atol=1e-12 * np.abs(J0).max())
    np.testing.assert_allclose(q1, q0, rtol=1e-9, atol=1e-12)
    pilot = fit_factor_graph(s, solver="multifrontal", n_refine=0)[3]
    assert not np.allclose(pilot.sigma_link, rep.sigma_link, rtol=1e-3)  # the weights did change
