"""The single-point lookup grid (estim.jacnet.lookup) and the issue-10 input checks of estim.jacnet."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from estim.errors import EstimError, InsufficientDataError, InvalidInputError
from estim.jacnet import GridSamples, JacobianNetwork, position, save_samples
from estim.jacnet.analytic import ScaraPlant, measure_grid
from estim.jacnet.lookup import CellIndex


@pytest.fixture(scope="module")
def net() -> JacobianNetwork:
    return JacobianNetwork.fit(measure_grid(ScaraPlant.default(), shape=(4, 9, 5), sigma_px=0.3,
                                            rng=np.random.default_rng(0)))


def test_cell_index_finds_the_exact_nearest_node_inside_and_outside_the_box(net):
    rng = np.random.default_rng(1)
    c = net.node_c_px
    lo, hi = c.min(axis=0), c.max(axis=0)
    pts = np.concatenate([lo + (hi - lo) * rng.random((4000, 3)),           # inside the box
                          c[rng.integers(0, len(c), 500)] + rng.normal(0, 2.0, (500, 3)),  # near nodes (ties)
                          lo - 50 + (hi - lo + 100) * rng.random((500, 3))])  # partly outside the box
    _, want = cKDTree(c).query(pts)
    got = np.array([net.nearest_point(p)[0] for p in pts])
    d_got = np.linalg.norm(pts - c[got], axis=1)
    d_want = np.linalg.norm(pts - c[want], axis=1)
    np.testing.assert_allclose(d_got, d_want, rtol=0, atol=1e-9)  # same distance (ties may pick either node)


def test_cell_index_on_a_coarse_grid_uses_the_fallback_and_is_still_exact():
    rng = np.random.default_rng(2)
    pts = rng.random((300, 3)) * 100
    tree = cKDTree(pts)
    idx = CellIndex(pts, tree, cell_px=30.0, k_candidates=3, max_candidates=3)  # few candidates: many fall back
    assert idx.n_fallback > 0
    q = rng.random((2000, 3)) * 100
    got = np.array([idx.nearest(p) for p in q])
    np.testing.assert_array_equal(got, tree.query(q)[1])
    # the same cells asked again with more candidates: none left to the k-d tree, still exact
    grown = CellIndex(pts, tree, cell_px=30.0, k_candidates=3)
    assert grown.n_fallback < idx.n_fallback and grown.n_multi > idx.n_multi
    np.testing.assert_array_equal([grown.nearest(p) for p in q], tree.query(q)[1])


def test_fast_path_matches_public_motor_for(net):
    rng = np.random.default_rng(3)
    c = net.node_c_px[rng.integers(0, net.n_nodes, 50)] + rng.normal(0, 5, (50, 3))
    for ci in c:
        q, i = net.motor_for_point(ci)
        np.testing.assert_allclose(q, net.motor_for(ci), rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", ["3", None, 2.5, True, [3]])
def test_non_numeric_max_cycles_is_invalid_input_naming_it(net, bad):
    with pytest.raises(InvalidInputError, match="max_cycles"):
        position(net, net.node_c_px[0], lambda q: net.node_c_px[0], max_cycles=bad)


@pytest.mark.parametrize("bad", ["8", None, 0, 1.5, False])
def test_non_numeric_k_candidates_is_invalid_input_naming_it(net, bad):
    with pytest.raises(InvalidInputError, match="k_candidates"):
        net.nearest(net.node_c_px[0], metric="motor", k_candidates=bad)


@pytest.mark.parametrize("out", [["a", "b", "c"], "abc", {"u": 1}, object()])
def test_non_numeric_plant_output_is_invalid_input(net, out):
    with pytest.raises(InvalidInputError, match="plant must return numeric"):
        position(net, net.node_c_px[0] + 3.0, lambda q: out)


def test_factor_graph_on_nearly_rank_deficient_probes_is_a_clear_estim_error():
    s = measure_grid(ScaraPlant.default(), shape=(3, 4, 3))
    pc = np.array(s.probe_c_px)
    d = pc[0] - s.node_c_px[0]
    d[:, 1:] = d[:, :1] * np.array([0.5, 0.25]) + 1e-4 * d[:, 1:]  # node 0's probes nearly on one line
    pc[0] = s.node_c_px[0] + d
    bad = GridSamples(s.node_c_px, s.node_q, pc, s.probe_q, grid_index=s.grid_index)
    with pytest.raises(InsufficientDataError, match="near node 0"):
        JacobianNetwork.fit(bad, method="factor_graph")


def test_failed_save_samples_leaves_no_stray_file(tmp_path):
    s = measure_grid(ScaraPlant.default(), shape=(2, 2, 2))
    with pytest.raises(EstimError):
        save_samples(s, tmp_path / "s.npz", truth={"bad": np.array([object()])})  # object arrays are refused
    with pytest.raises(EstimError):
        save_samples(s, tmp_path / "s.npz", metadata={"x": float("nan")})  # NaN metadata is refused
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("n_visual", [3, 4])
def test_newton_kernel_is_the_modified_newton_step(n_visual):
    # the float kernel (dv = dm = 3) and the numpy one (other dv) both give q + J_i (c* - c)
    net = JacobianNetwork.fit(measure_grid(ScaraPlant.default(n_visual=n_visual), shape=(3, 5, 3)))
    rng = np.random.default_rng(4)
    for _ in range(20):
        i = int(rng.integers(net.n_nodes))
        q, t, m = rng.normal(size=3), rng.normal(0, 50, n_visual), rng.normal(0, 50, n_visual)
        got = net.newton_step(q, i, t, m)
        np.testing.assert_allclose(got, q + net.node_J[i] @ (t - m), rtol=0, atol=1e-12)
        assert got is not q and got.shape == (3,)
