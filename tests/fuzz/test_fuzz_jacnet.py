"""Fuzz: the network of Jacobians (GridSamples, JacobianNetwork.fit, position) on a small grid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estim.jacnet import GridSamples, JacobianNetwork, position
from estim.jacnet.analytic import ScaraPlant, measure_grid
from tests.fuzz._common import all_finite, arrays_like, fuzz_settings, nasty_scalars, outcome


@pytest.fixture(scope="module")
def plant() -> ScaraPlant:
    return ScaraPlant.default()


@pytest.fixture(scope="module")
def samples(plant) -> GridSamples:
    return measure_grid(plant, shape=(3, 4, 3), spacing_m=0.06)


@pytest.fixture(scope="module")
def net(samples) -> JacobianNetwork:
    return JacobianNetwork.fit(samples)


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


@fuzz_settings(80)
@given(data=st.data(), which=st.sampled_from(["node_c_px", "node_q", "probe_c_px", "probe_q", "grid_index"]))
def test_grid_samples(count_case, samples, data, which):
    count_case()
    fields = {k: getattr(samples, k) for k in ("node_c_px", "node_q", "probe_c_px", "probe_q", "grid_index")}
    shape = np.shape(fields[which]) if fields[which] is not None else (samples.n_nodes, 3)
    fields[which] = data.draw(st.one_of(st.none(), arrays_like(shape, st.floats(-1e3, 1e3))))
    ok, gs = outcome(GridSamples, **fields)
    if ok:
        assert all_finite(gs.node_c_px) and all_finite(gs.node_q)


@fuzz_settings(30)
@given(method=st.sampled_from(["finite_difference", "factor_graph", "bogus", "", None]),
       k=st.one_of(st.none(), st.integers(-2, 12), nasty_scalars),
       sigma=st.one_of(st.none(), st.just(0.5), nasty_scalars),
       collapse=st.sampled_from([None, "rank1", "tiny"]))
def test_fit(count_case, samples, method, k, sigma, collapse):
    """Fits on hostile settings and on nearly rank-deficient probes (all probes along one axis)."""
    count_case()
    s = samples
    if collapse is not None:  # probes that move (almost) only the first motor: J nearly rank 1
        d = np.asarray(s.probe_q) - np.asarray(s.node_q)[:, None, :]
        d[..., 1:] *= 1e-12 if collapse == "rank1" else 1e-6
        ok, s2 = outcome(GridSamples, s.node_c_px, s.node_q, s.probe_c_px, np.asarray(s.node_q)[:, None, :] + d,
                         s.grid_index)
        if ok:
            s = s2
    kwargs = {"sigma_px": sigma} if method == "factor_graph" else {}
    ok, net = outcome(JacobianNetwork.fit, s, method, k_neighbours=k, **kwargs)
    if ok:
        assert not _is_bool(k), f"k_neighbours={k!r} accepted"
        assert all_finite(net.node_J) if hasattr(net, "node_J") else True


@fuzz_settings(60)
@given(target=arrays_like((3,), st.floats(-500, 1500)), tol=st.one_of(st.just(1.0), nasty_scalars),
       cycles=st.one_of(st.just(10), st.integers(-3, 30), nasty_scalars),
       plant_out=st.sampled_from(["plant", "nan", "inf", "short", "text", "raises"]))
def test_position(count_case, net, plant, target, tol, cycles, plant_out):
    count_case()
    plants = {"plant": plant, "nan": lambda q: np.full(3, np.nan), "inf": lambda q: np.full(3, np.inf),
              "short": lambda q: np.zeros(2), "text": lambda q: ["a", "b", "c"],
              "raises": lambda q: (_ for _ in ()).throw(RuntimeError("camera unplugged"))}
    try:
        ok, r = outcome(position, net, target, plants[plant_out], tol, cycles)
    except AssertionError as exc:
        if plant_out == "raises" and "camera unplugged" in str(exc):
            return  # the plant's own error passes through: not the library's to rename
        raise
    if ok:
        assert not _is_bool(cycles) and not _is_bool(tol), f"max_cycles={cycles!r} / tol_px={tol!r} accepted"
        assert all_finite(r.q) and r.errors_px.shape == (r.cycles + 1,)
