"""Fitting the network's nodes (c_i, q_i, J_i) from measured `GridSamples`.

Two methods, both returning node arrays ``(c, q, J)`` with shapes (N, dv),
(N, dm), (N, dm, dv) (J in motor units per pixel, ``dq = J dc``).

``"finite_difference"`` (Valencia 1996, eq. 12 and section 2)
    Node by node, from the probe displacements ``dC = [c_k - c_i]`` (dv x K) and
    ``dQ = [q_k - q_i]`` (dm x K): ``J_i = dQ dC^+``, the least-squares solution of
    ``dQ = J dC``. The paper measures J_c = dC/dx and J_q^-1 = dQ/dx and stores
    ``J = J_q^-1 J_c^+``; the Cartesian step cancels, so ``dQ dC^+`` is the same
    quantity from the same data without the Cartesian probe lengths. For dv > dm
    the visual samples lie on a dm-dimensional manifold, and ``dC^+`` is taken
    with its SVD truncated to rank dm (the same as J_c^+ annihilating the normal
    directions); for dv = dm it is the plain least-squares pseudoinverse. With
    central probes (+-h) the error is O(h^2); with one-sided probes O(h).
    Nodes keep their measured (c_i, q_i).

``"factor_graph"``
    One batch linear least-squares problem over all nodes at once, solved with
    GTSAM (`gtsam.GaussianFactorGraph` of `gtsam.JacobianFactor`, multifrontal
    elimination). The measured visual coordinates are treated as known (they
    anchor the nodes); the unknowns of node i are

    * ``q_i`` (dm): the motor point whose image is exactly the
      measured c_i, i.e. ``q_i = f^-1(c_i)``; and
    * ``j_i = vec(J_i)`` (dm*dv, row-major), so that
      ``J_i dc = (I_dm kron dc^T) j_i``,

    stacked into one GTSAM variable per node, ``x_i = [q_i; j_i]`` (key ``X(i)``,
    dm + dm*dv): one key per node and one factor per neighbour pair (links 3. and
    smoothness 4. stacked) keep the elimination's bookkeeping small; it solves the
    same least-squares problem as separate q and J keys, about twice as fast.

    Every factor is linear in these, so the problem is solved exactly in one
    elimination. The factors, each whitened by its noise (whitening done here;
    the Python JacobianFactor only takes diagonal noise):

    1. node prior, one per node: ``q_i^meas - q_i = e``,
       ``e ~ N(0, S_i)``, ``S_i = diag(sigma_q^2) + sigma_px^2 Jp_i Jp_i^T``
       (motor repeatability plus the pixel noise of c_i carried through the
       pilot Jacobian ``Jp_i`` of the finite-difference fit);
    2. probe, one per probe (stacked per node into one factor with 1.):
       ``q_k^meas - q_i - J_i (c_k - c_i) = e``, ``e ~ N(0, S_i)``
       (the pixel noise of c_k and the repeatability of q_k);
    3. first-order consistency between neighbours, both directions of each
       neighbour pair (symmetric): ``q_j - q_i - J_i (c_j - c_i) = r``, and
       ``q_i - q_j - J_j (c_i - c_j) = r``, ``r ~ N(0, diag(sigma_link^2))``:
       r is the second-order remainder of the linearisation over a grid step
       (the sum of the pair is a trapezoid rule, exact to third order);
    4. Jacobian smoothness between neighbours: ``j_i - j_j = s``,
       ``s ~ N(0, diag(sigma_smooth^2))`` per entry (the paper chose its grid so
       that neighbouring Jacobians differ by less than 10 %).

    Weights (all standard deviations, none is a bare tuning factor):

    * ``sigma_px`` [px]: pixel noise of every visual measurement (default 0.5).
    * ``sigma_q`` [motor units], scalar or (dm,): repeatability of the recorded
      motor coordinates. None: estimated from the pilot's probe residuals, whose
      expected sum of squares is known exactly for every node given the probe
      geometry (``tr(P (I + 1 1^T))`` times the per-probe variance, P the
      projector on the residual space), minus the pixel part.
    * ``sigma_link`` [motor units], scalar or (dm,): None: the per-coordinate RMS
      of the link residuals of the previous solution (first the pilot, then
      `n_refine` re-solves).
    * ``sigma_smooth`` [motor units per px], scalar, (dm*dv,) or (dm, dv): None:
      the per-entry RMS of neighbouring Jacobian differences of the previous
      solution, likewise refined.

    Neighbours come from ``samples.grid_index`` (6-connected for a 3-D grid), or,
    without it, the `k_neighbours` nearest nodes in visual space (symmetrised).

    Solvers: ``"multifrontal"`` is ``graph.optimize()`` (COLAMD ordering, Cholesky);
    its fill-in grows like a 3-D grid's separators (~0.07 s of CPU per solve at 680
    nodes, far too slow at 43,500). ``"subgraph"`` is `gtsam.SubgraphSolver`: conjugate gradients
    preconditioned by the node factors 1.+2. (block diagonal, eliminated exactly),
    with the link and smoothness factors as the remainder; linear in the number of
    nodes per iteration and equal to the direct solution to ~1e-9 relative, but its
    iteration count grows with the grid (measured: 0.28 s at 680 nodes, 15 s at
    5,440; multifrontal 0.15 s and 21 s, both before the stacked keys). ``"tiled"``:
    tiles of the grid (``tile`` nodes per axis, overlapping by ``tile_margin``
    nodes on each side), each solved multifrontally on its own, keeping every
    tile's core nodes; linear in the number of nodes and needs ``grid_index``. An
    approximation of the global solve: a tile's border nodes miss the links to
    the next tile (the margin nodes, if any, carry them in). All tiles share one
    set of weights: sigma_q from all the probes, sigma_link and sigma_smooth from
    the refining loop on 4 tiles spread over the grid; each tile is then solved
    once. The tiles are disjoint least-squares problems, so many of them (up to
    4096 keys) go into one GTSAM graph, each tile with its own keys: one
    elimination per batch gives every tile its own exact solution, without a
    Python set-up per tile. Measured on the 43,520-node case (2-core machine under
    load): tile 6, margin 0: 24 s before batching, about 4 s of CPU after, median
    Jacobian error 0.112; tile 4, margin 1: 76 s, 0.095 (before batching);
    per-node finite differences 0.37. The default is tile 6, margin 0.
    ``"auto"``: multifrontal up to 5000 nodes, then tiled (or subgraph without a
    grid index).

Cost (what the time goes to)
    Every factor is linear, so each solve is one elimination and one
    back-substitution, with no relinearisation or iterations. The node factors,
    the edge factors and the COLAMD ordering are built once per fit; the refining
    re-solve changes only the edge weights, which are the edge factors' diagonal
    noise model, so it swaps that model and reuses the rest. What is left is
    GTSAM's dense elimination itself: at 680 nodes, two eliminations of 8,160
    unknowns (12 per node) with the fill of a 5 x 17 x 8 grid (COLAMD gave the
    least fill of COLAMD, METIS, nested dissection and constrained orderings
    tried), about 70 ms of CPU each on the 2-core machine, most of it in Eigen's
    matrix-product kernel, against about 25 ms for building the graph, the pilot
    and the network.

One idea, so one module despite its length: fitting a network's nodes from measured samples (both methods share the samples' checks and the node layout).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X as X_KEY
from scipy.spatial import cKDTree

from estim.errors import InsufficientDataError, InvalidInputError
from estim.jacnet.samples import GridSamples, IntArray
from estim.typing import ArrayLike, FloatArray

__all__ = [
    "FitReport",
    "fit_factor_graph",
    "fit_finite_difference",
    "finite_difference_jacobians",
    "neighbour_edges",
]


_AUTO_DIRECT_MAX_NODES = 5000
_TILED_WEIGHT_TILES = 4  # tiles on which solver='tiled' estimates the shared link / smoothness weights
_TILE_BATCH_NODES = 4096  # solver='tiled': tiles solved together in one GTSAM graph, up to this many keys


@dataclass(frozen=True)
class FitReport:
    """How a network was fitted.

    Attributes
    ----------
    method : str
        ``"finite_difference"`` or ``"factor_graph"``.
    n_factors : int
        Factors in the GTSAM graph (0 for finite differences).
    n_edges : int
        Neighbour pairs used (0 for finite differences).
    sigma_q : tuple of float
        Motor repeatability used [motor units] (empty for finite differences).
    sigma_link : tuple of float
        Link remainder standard deviation per motor coordinate [motor units].
    sigma_smooth : tuple of float
        Jacobian smoothness standard deviation per entry, row-major [motor units / px].
    n_refine : int
        Re-solves done with re-estimated sigma_link / sigma_smooth.
    solver : str
        The GTSAM solver used ("" for finite differences).
    """

    method: str
    n_factors: int = 0
    n_edges: int = 0
    sigma_q: tuple[float, ...] = ()
    sigma_link: tuple[float, ...] = ()
    sigma_smooth: tuple[float, ...] = ()
    n_refine: int = 0
    solver: str = ""


# ---------------------------------------------------------------------- finite differences
def finite_difference_jacobians(delta_c_px: FloatArray, delta_q: FloatArray) -> FloatArray:
    """``J = dQ dC^+`` per node (eq. 12 of Valencia 1996 with J = J_q^-1 J_c^+).

    Parameters
    ----------
    delta_c_px : array, shape (N, K, dv)
        Probe displacements in visual space [px].
    delta_q : array, shape (N, K, dm)
        Probe displacements in motor space [motor units].

    Returns
    -------
    array, shape (N, dm, dv)
        Least-squares Jacobians [motor units / px]; dC^+ is truncated to rank dm
        (its dm largest singular values).
    """
    return _finite_differences(delta_c_px, delta_q)[0]


def _finite_differences(delta_c_px: FloatArray, delta_q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """`finite_difference_jacobians` and the kept right singular vectors of dC, Vt (N, dm, K)
    (`_estimate_sigma_q` needs them too: one batched SVD serves both)."""
    dm = delta_q.shape[2]
    dC = np.swapaxes(delta_c_px, 1, 2)  # (N, dv, K)
    dQ = np.swapaxes(delta_q, 1, 2)  # (N, dm, K)
    U, s, Vt = np.linalg.svd(dC, full_matrices=False)  # U (N,dv,r), s (N,r), Vt (N,r,K)
    U, s, Vt = U[:, :, :dm], s[:, :dm], Vt[:, :dm, :]
    dC_pinv = np.swapaxes(Vt, 1, 2) @ (np.swapaxes(U, 1, 2) / s[:, :, None])  # (N, K, dv), rank dm
    return dQ @ dC_pinv, Vt  # J = dQ dC^+


def fit_finite_difference(samples: GridSamples) -> tuple[FloatArray, FloatArray, FloatArray, FitReport]:
    """The paper's per-node fit: measured (c_i, q_i) and ``J_i = dQ dC^+``.

    Returns
    -------
    c_px (N, dv), q (N, dm), J (N, dm, dv), FitReport
    """
    J = finite_difference_jacobians(samples.delta_c_px, samples.delta_q)
    return np.array(samples.node_c_px), np.array(samples.node_q), J, FitReport("finite_difference")


# ---------------------------------------------------------------------- neighbours
def neighbour_edges(samples: GridSamples, k_neighbours: int = 6) -> IntArray:
    """Unordered neighbour pairs (E, 2), ``i < j``, sorted.

    From ``samples.grid_index`` when set (nodes whose grid coordinates differ by 1
    in exactly one axis), otherwise the `k_neighbours` nearest nodes of each node
    in visual space (Euclidean, symmetrised: a pair is kept if either node has the
    other among its nearest).
    """
    n = samples.n_nodes
    if samples.grid_index is not None:
        gi = samples.grid_index
        lo = gi.min(axis=0)
        ext = gi.max(axis=0) - lo + 2  # +1 row of slack so that +1 steps never wrap
        strides = np.cumprod(np.concatenate([[1], ext[::-1][:-1]]))[::-1].astype(np.int64)
        code = (gi - lo) @ strides
        order = np.argsort(code)
        sorted_code = code[order]
        pairs = []
        for axis in range(gi.shape[1]):
            want = code + strides[axis]
            pos = np.clip(np.searchsorted(sorted_code, want), 0, n - 1)
            hit = sorted_code[pos] == want
            pairs.append(np.column_stack([np.nonzero(hit)[0], order[pos[hit]]]))
        edges = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    else:
        if int(k_neighbours) != k_neighbours or k_neighbours < 1:
            raise InvalidInputError(f"k_neighbours must be a positive integer, got {k_neighbours!r}")
        k = min(int(k_neighbours), n - 1)
        if k < 1:
            return np.zeros((0, 2), np.int64)
        _, nn = cKDTree(samples.node_c_px).query(samples.node_c_px, k=k + 1)
        edges = np.column_stack([np.repeat(np.arange(n), k), nn[:, 1:].ravel()])
    edges = np.sort(edges, axis=1).astype(np.int64)
    edges = edges[edges[:, 0] != edges[:, 1]]
    return np.unique(edges, axis=0)


# ---------------------------------------------------------------------- factor graph
def _sigma_vector(value: ArrayLike | None, size: int, name: str, shape_txt: str) -> FloatArray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64).reshape(-1) if np.ndim(value) else np.full(size, float(value))
    if arr.size != size:
        raise InvalidInputError(
            f"{name} must be a scalar or have {shape_txt} = {size} entries, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InvalidInputError(f"{name} must be finite and > 0, got {np.asarray(value).tolist()}")
    return arr


def _rms_floor(x: FloatArray, axis: int, scale: FloatArray) -> FloatArray:
    """Per-column RMS, floored at 1e-9 of `scale` so that a noise-free fit never divides by zero."""
    rms = np.sqrt(np.mean(x**2, axis=axis)) if x.shape[axis] else np.zeros(x.shape[1 - axis])
    return np.maximum(rms, 1e-9 * np.maximum(scale, 1e-300))


def _estimate_sigma_q(samples: GridSamples, J: FloatArray, sigma_px: float,
                      Vr: FloatArray | None = None) -> FloatArray:
    """Repeatability per motor coordinate from the pilot probe residuals (see module docstring).

    `Vr` (N, dm, K): the pilot's right singular vectors of dC (`_finite_differences`), if at hand.
    """
    dC = np.swapaxes(samples.delta_c_px, 1, 2)  # (N, dv, K)
    dQ = np.swapaxes(samples.delta_q, 1, 2)  # (N, dm, K)
    dm, k = dQ.shape[1], dQ.shape[2]
    resid = dQ - J @ dC  # (N, dm, K)
    if Vr is None:
        Vr = np.linalg.svd(dC, full_matrices=False)[2][:, :dm, :]
    P = np.eye(k) - np.swapaxes(Vr, 1, 2) @ Vr  # projector on the residual space, (N, K, K)
    # Noise of probe k: e_qk - e_qi - J (e_ck - e_ci): covariance v (I + 1 1^T) per motor coordinate.
    dof = np.trace(P, axis1=1, axis2=2) + P.sum(axis=(1, 2))  # tr(P (I + 11^T))
    if dof.sum() < 0.5:
        raise InvalidInputError(
            "sigma_q cannot be estimated: the probes leave no residual degrees of freedom "
            "(e.g. K = dv one-sided probes); pass sigma_q explicitly")
    v = np.sum(resid**2, axis=(0, 2)) / dof.sum()  # (dm,)
    pixel_part = sigma_px**2 * np.mean(np.einsum("nij,nij->ni", J, J), axis=0)  # diag(J J^T) sigma_px^2
    var_q = np.maximum(v - pixel_part, 0.01 * v)
    scale = np.sqrt(np.mean(dQ**2, axis=(0, 2)))
    return np.maximum(np.sqrt(var_q), 1e-9 * np.maximum(scale, 1e-300))


def _kron_rows(dc: FloatArray, dm: int) -> FloatArray:
    """``I_dm kron dc^T`` for many displacement rows: (..., dv) -> (..., dm, dm*dv)."""
    eye = np.eye(dm)
    return np.einsum("ab,...v->...abv", eye, dc).reshape(*dc.shape[:-1], dm, dm * dc.shape[-1])


def _node_blocks(
    samples: GridSamples, nodes: IntArray | None, J_pilot: FloatArray, sigma_px: float, sigma_q: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Factors 1.+2. of `nodes` (all if None), whitened: A (n, (K+1) dm, nx) and b (n, (K+1) dm)."""
    sel = slice(None) if nodes is None else nodes
    dc, q_meas, pq, Jp = samples.delta_c_px[sel], samples.node_q[sel], samples.probe_q[sel], J_pilot[sel]
    n, k, dm = dc.shape[0], dc.shape[1], q_meas.shape[1]
    nx = dm + dm * dc.shape[2]  # one variable per node: x_i = [q_i; vec(J_i)]
    # node prior and probes, whitened by S_i = diag(sigma_q^2) + sigma_px^2 Jp Jp^T
    S = np.einsum("nij,nkj->nik", Jp, Jp) * sigma_px**2 + np.diag(sigma_q**2)
    W = np.linalg.inv(np.linalg.cholesky(S))  # (n, dm, dm): whitening L^-1
    A = np.zeros((n, k + 1, dm, nx))
    A[:, :, :, :dm] = W[:, None]  # q_i
    A[:, 1:, :, dm:] = W[:, None] @ _kron_rows(dc, dm)  # q_i + J_i dc_k = q_k
    b = np.einsum("nij,nkj->nki", W, np.concatenate([q_meas[:, None], pq], axis=1))
    return A.reshape(n, (k + 1) * dm, nx), b.reshape(n, (k + 1) * dm)


def _edge_blocks(c: FloatArray, edges: IntArray, dm: int, nj: int) -> tuple[FloatArray, FloatArray]:
    """Factors 3.+4. per neighbour pair (i, j), not whitened: the blocks A_i, A_j (E, 2 dm + nj, nx).

    Rows: the forward link q_j - q_i - J_i (c_j - c_i) = r, the backward link
    q_i - q_j - J_j (c_i - c_j) = r, and the smoothness j_i - j_j = s. Their sigmas
    (sigma_link, sigma_link, sigma_smooth) go into the factors' diagonal noise model, so that
    a refining re-solve only swaps the model (`_edge_model`), not the factors.
    """
    n_e, rows, nx = edges.shape[0], 2 * dm + nj, dm + nj
    eye, kron = np.eye(dm), _kron_rows(c[edges[:, 1]] - c[edges[:, 0]], dm)
    A_i, A_j = np.zeros((n_e, rows, nx)), np.zeros((n_e, rows, nx))
    A_i[:, :dm, :dm], A_j[:, :dm, :dm], A_i[:, :dm, dm:] = -eye, eye, -kron
    A_i[:, dm:2 * dm, :dm], A_j[:, dm:2 * dm, :dm], A_j[:, dm:2 * dm, dm:] = eye, -eye, kron
    A_i[:, 2 * dm:, dm:], A_j[:, 2 * dm:, dm:] = np.eye(nj), -np.eye(nj)
    return A_i, A_j


def _edge_sigmas(sigma_link: FloatArray, sigma_smooth: FloatArray) -> FloatArray:
    return np.concatenate([sigma_link, sigma_link, sigma_smooth])


def _node_graph(A: FloatArray, b: FloatArray, keys: list[int]) -> gtsam.GaussianFactorGraph:
    """One GTSAM factor per node (1.+2.); built once per fit and shared by every solve of it."""
    graph = gtsam.GaussianFactorGraph()
    model = gtsam.noiseModel.Unit.Create(A.shape[1])
    for key, a, bb in zip(keys, A, b):
        graph.add(gtsam.JacobianFactor(key, a, bb, model))
    return graph


def _edge_factors(keys: list[int], edges: IntArray, A_i: FloatArray, A_j: FloatArray,
                  sigmas: FloatArray) -> list[gtsam.JacobianFactor]:
    zeros, model = np.zeros(A_i.shape[1]), gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    return [gtsam.JacobianFactor(keys[i], a_i, keys[j], a_j, zeros, model)
            for (i, j), a_i, a_j in zip(edges.tolist(), A_i, A_j)]


def _poorly_conditioned(exc: RuntimeError, dm: int, names: IntArray | None = None) -> InsufficientDataError:
    """gtsam's IndeterminantLinearSystemException as estim's error, naming the node."""
    near = re.search(r"Symbol: x(\d+)", str(exc))
    if near and names is not None:
        where = f"near node {int(names[int(near.group(1))])}"
    else:
        where = f"near node {near.group(1)}" if near else "at some node"
    return InsufficientDataError(
        f"the factor graph is too poorly conditioned to solve ({where}): the probes of a node nearly fail "
        f"to span the {dm} motor directions in the image (nearly collinear or repeated probes), so its "
        "Jacobian is undetermined; re-measure that node or use method='finite_difference'")


def _optimize(graph: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering | None, n: int, nx: int, dm: int,
              names: IntArray | None = None) -> tuple[FloatArray, gtsam.Ordering]:
    """Multifrontal solve of a linear graph (keys X(0..n-1)); returns x (n, nx) and the ordering used.

    The graph is linear (module docstring), so one elimination is the exact least-squares
    solution: no relinearisation, no iterations. The COLAMD ordering depends only on the
    graph's structure, so the refining re-solves, which change only weights, reuse it.
    """
    try:
        if ordering is None:
            ordering = gtsam.Ordering.ColamdGaussianFactorGraph(graph)
        solution = graph.optimize(ordering)
    except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException
        if "ndetermin" not in str(exc):
            raise
        raise _poorly_conditioned(exc, dm, names) from None
    # VectorValues.vector() stacks the variables in key order, X(0), X(1), ...
    return np.asarray(solution.vector()).reshape(n, nx), ordering


def _solve_graph(
    samples: GridSamples,
    edges: IntArray,
    J_pilot: FloatArray,
    sigma_px: float,
    sigma_q: FloatArray,
    sigma_link: FloatArray,
    sigma_smooth: FloatArray,
    solver: str,
    cache: dict | None = None,
) -> tuple[FloatArray, FloatArray, int]:
    """One solve of the whole graph. `cache` (a dict kept by the caller across the refining
    re-solves) holds what does not depend on sigma_link / sigma_smooth: the node factors and
    the elimination ordering."""
    n, dv, dm = samples.n_nodes, samples.dim_visual, samples.dim_motor
    nx = dm + dm * dv
    cache = {} if cache is None else cache
    if "node_graph" not in cache:
        cache["keys"] = [X_KEY(i) for i in range(n)]
        A, b = _node_blocks(samples, None, J_pilot, sigma_px, sigma_q)
        cache["node_graph"] = _node_graph(A, b, cache["keys"])
    keys, node_graph = cache["keys"], cache["node_graph"]
    sigmas = _edge_sigmas(sigma_link, sigma_smooth)
    if "edge_factors" not in cache:
        A_i, A_j = _edge_blocks(samples.node_c_px, edges, dm, dm * dv)
        cache["edge_factors"] = _edge_factors(keys, edges, A_i, A_j, sigmas)
    else:  # a refining re-solve: same factors, new weights
        for factor in cache["edge_factors"]:
            factor.setModel(False, sigmas)
    graph = gtsam.GaussianFactorGraph()
    if solver != "subgraph":  # the subgraph solver takes the node factors as its own preconditioner graph
        graph.push_back(node_graph)
    for factor in cache["edge_factors"]:
        graph.add(factor)

    if solver == "subgraph":
        params = gtsam.SubgraphSolverParameters()
        params.maxIterations = 1000
        params.epsilon_rel = 1e-10
        params.epsilon_abs = 1e-14
        if "ordering" not in cache:
            cache["ordering"] = gtsam.Ordering.ColamdGaussianFactorGraph(node_graph)
        try:
            solution = gtsam.SubgraphSolver(node_graph, graph, params, cache["ordering"]).optimize()
        except RuntimeError as exc:
            if "ndetermin" not in str(exc):
                raise
            raise _poorly_conditioned(exc, dm) from None
        x = np.asarray(solution.vector()).reshape(n, nx)
        n_total = int(node_graph.size() + graph.size())
    else:
        x, cache["ordering"] = _optimize(graph, cache.get("ordering"), n, nx, dm)
        n_total = int(graph.size())
    return x[:, :dm], x[:, dm:].reshape(n, dm, dv), n_total


def _tile_members(rel: IntArray, tile: int, margin: int) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Tiles of the grid and their members (nodes within `margin` of the tile's core box).

    Returns ``blocks`` (T, 3) the tiles' block coordinates (sorted), ``starts`` (T + 1,)
    offsets into ``members`` (node indices, ascending within each tile) and ``core``
    (bool per member: the node's own tile).
    """
    block = rel // tile
    blocks, own = np.unique(block, axis=0, return_inverse=True)
    own = np.asarray(own).reshape(-1)
    reach = -(-margin // tile) if margin else 0  # tiles a node's margin can reach, per axis
    ext = block.max(axis=0) + 1
    code_of = {tuple(b): t for t, b in enumerate(blocks.tolist())}
    tiles, nodes = [], []
    offsets = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * rel.shape[1], indexing="ij"),
                       axis=-1).reshape(-1, rel.shape[1])
    for off in offsets:
        b = block + off
        inside = np.all((b >= 0) & (b < ext), axis=1)
        lo, hi = b * tile - margin, (b + 1) * tile - 1 + margin
        inside &= np.all((rel >= lo) & (rel <= hi), axis=1)
        idx = np.nonzero(inside)[0]
        if not off.any():
            tiles.append(own[idx])
        else:  # a block coordinate holding no node of its own is no tile
            t = np.array([code_of.get(tuple(v), -1) for v in b[idx].tolist()], dtype=np.int64)
            idx, t = idx[t >= 0], t[t >= 0]
            tiles.append(t)
        nodes.append(idx)
    tile_id, members = np.concatenate(tiles), np.concatenate(nodes)
    order = np.lexsort((members, tile_id))
    tile_id, members = tile_id[order], members[order]
    starts = np.searchsorted(tile_id, np.arange(len(blocks) + 1))
    core = own[members] == tile_id
    return blocks, starts, members, core


def _fit_tiled(
    samples: GridSamples,
    sigma_px: float,
    sigma_q: FloatArray | None,
    sigma_link: FloatArray | None,
    sigma_smooth: FloatArray | None,
    n_refine: int,
    tile: int,
    tile_margin: int,
    J_pilot: FloatArray | None = None,
    edges: IntArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FitReport]:
    if samples.grid_index is None:
        raise InvalidInputError("solver='tiled' needs samples.grid_index")
    if int(tile) != tile or tile < 1 or int(tile_margin) != tile_margin or tile_margin < 0:
        raise InvalidInputError(f"tile must be >= 1 and tile_margin >= 0 integers, got {tile!r}, {tile_margin!r}")
    tile, tile_margin = int(tile), int(tile_margin)
    if J_pilot is None:
        J_pilot = finite_difference_jacobians(samples.delta_c_px, samples.delta_q)
    if sigma_q is None:  # one global estimate, shared by every tile
        sigma_q = _estimate_sigma_q(samples, J_pilot, sigma_px)
    if edges is None:
        edges = neighbour_edges(samples)
    gi = samples.grid_index
    rel = gi - gi.min(axis=0)
    n, dm, dv = samples.n_nodes, samples.dim_motor, samples.dim_visual
    nx = dm + dm * dv
    blocks, starts, members, core = _tile_members(rel, tile, tile_margin)
    n_tiles = len(blocks)

    if sigma_link is None or sigma_smooth is None:
        # One set of weights for every tile: estimated with the refining loop on a few tiles spread
        # over the grid (their mean squares pooled), then each tile is solved once with them.
        n_sampled = min(_TILED_WEIGHT_TILES, n_tiles)
        links, smooths = [], []
        for t in np.linspace(0, n_tiles - 1, n_sampled).round().astype(int):
            rep = fit_factor_graph(samples.subset(members[starts[t]:starts[t + 1]]), sigma_px=sigma_px,
                                   sigma_q=sigma_q, sigma_link=sigma_link, sigma_smooth=sigma_smooth,
                                   n_refine=n_refine, solver="multifrontal")[3]
            links.append(rep.sigma_link)
            smooths.append(rep.sigma_smooth)
        if sigma_link is None:
            sigma_link = np.sqrt(np.mean(np.square(links), axis=0))
        if sigma_smooth is None:
            sigma_smooth = np.sqrt(np.mean(np.square(smooths), axis=0))

    # Every tile is its own least-squares problem, but many go into one GTSAM graph (disjoint
    # components, each tile with its own keys: its elimination is exactly the tile's own), which
    # spares the per-tile Python set-up; batches of about _TILE_BATCH_NODES keep memory bounded.
    # A tile's edges: the grid's neighbour pairs with both nodes among its members.
    pos = np.full(n, -1, dtype=np.int64)
    e_start = np.searchsorted(edges[:, 0], np.arange(n + 1)) if edges.shape[0] else np.zeros(n + 1, np.int64)
    c = samples.node_c_px
    q, J = np.empty((n, dm)), np.empty((n, dm, dv))
    n_factors = n_edges = 0
    t0 = 0
    while t0 < n_tiles:
        t1 = t0 + 1
        while t1 < n_tiles and starts[t1 + 1] - starts[t0] <= _TILE_BATCH_NODES:
            t1 += 1
        mem = members[starts[t0]:starts[t1]]  # batch positions -> nodes
        local_edges = []
        for t in range(t0, t1):
            lo, hi = starts[t] - starts[t0], starts[t + 1] - starts[t0]
            m_t = mem[lo:hi]
            pos[m_t] = np.arange(lo, hi)
            cnt = e_start[m_t + 1] - e_start[m_t]
            e_idx = np.repeat(e_start[m_t] - np.cumsum(cnt) + cnt, cnt) + np.arange(cnt.sum())
            pi, pj = pos[edges[e_idx, 0]], pos[edges[e_idx, 1]]
            ok = pj >= 0
            local_edges.append(np.column_stack([pi[ok], pj[ok]]))
            pos[m_t] = -1
        le = np.concatenate(local_edges) if local_edges else np.zeros((0, 2), np.int64)
        keys = [X_KEY(p) for p in range(mem.size)]
        A, b = _node_blocks(samples, mem, J_pilot, sigma_px, sigma_q)
        graph = _node_graph(A, b, keys)
        A_i, A_j = _edge_blocks(c[mem], le, dm, dm * dv)
        for factor in _edge_factors(keys, le, A_i, A_j, _edge_sigmas(sigma_link, sigma_smooth)):
            graph.add(factor)
        x, _ = _optimize(graph, None, mem.size, nx, dm, names=mem)
        keep = core[starts[t0]:starts[t1]]
        q[mem[keep]], J[mem[keep]] = x[keep, :dm], x[keep, dm:].reshape(-1, dm, dv)
        n_factors += int(graph.size())
        n_edges += int(le.shape[0])
        t0 = t1
    report = FitReport("factor_graph", n_factors, n_edges, tuple(np.asarray(sigma_q).tolist()),
                       tuple(np.asarray(sigma_link).tolist()), tuple(np.asarray(sigma_smooth).tolist()),
                       int(n_refine), "tiled")
    return np.array(samples.node_c_px), q, J, report


def _link_residuals(c: FloatArray, q: FloatArray, J: FloatArray, edges: IntArray) -> FloatArray:
    i, j = edges[:, 0], edges[:, 1]
    dc = c[j] - c[i]
    fw = q[j] - q[i] - np.einsum("eab,eb->ea", J[i], dc)
    bw = q[i] - q[j] + np.einsum("eab,eb->ea", J[j], dc)
    return np.concatenate([fw, bw])


def fit_factor_graph(
    samples: GridSamples,
    *,
    sigma_px: float = 0.5,
    sigma_q: float | ArrayLike | None = None,
    sigma_link: float | ArrayLike | None = None,
    sigma_smooth: float | ArrayLike | None = None,
    k_neighbours: int = 6,
    n_refine: int = 1,
    solver: str = "auto",
    tile: int = 6,
    tile_margin: int = 0,
) -> tuple[FloatArray, FloatArray, FloatArray, FitReport]:
    """Fit all nodes in one GTSAM linear batch solve (model and weights: module docstring).

    Parameters
    ----------
    samples : GridSamples
    sigma_px : float
        Pixel noise of every visual measurement [px].
    sigma_q : float or array, shape (dm,), optional
        Motor repeatability [motor units]; None: estimated from the probes.
    sigma_link : float or array, shape (dm,), optional
        Remainder of the first-order link between neighbours [motor units];
        None: estimated (RMS of the previous solution's link residuals).
    sigma_smooth : float or array, shape (dm, dv) or (dm*dv,), optional
        Difference between neighbouring Jacobians [motor units / px]; None:
        estimated (RMS of the previous solution's neighbour differences).
    k_neighbours : int
        Neighbours per node in visual space when ``samples.grid_index`` is None.
    n_refine : int
        Extra solves with re-estimated `sigma_link` / `sigma_smooth` (only those
        left None are re-estimated). 0: one solve with pilot estimates. On the
        analytic plant, 1 gave the lowest Jacobian error (more refinement shrinks
        the weights towards over-smoothing).
    solver : {"auto", "multifrontal", "subgraph", "tiled"}
        How GTSAM solves the linear graph (module docstring).
    tile, tile_margin : int
        Core tile edge and overlap [grid nodes] for ``solver="tiled"``.

    Returns
    -------
    c_px (N, dv), q (N, dm), J (N, dm, dv), FitReport
        ``c_px`` is the measured node visual coordinates (the anchors).
    """
    dv, dm = samples.dim_visual, samples.dim_motor
    try:
        sp = float(sigma_px)
    except (TypeError, ValueError):
        raise InvalidInputError(f"sigma_px must be a number, got {sigma_px!r}") from None
    if not np.isfinite(sp) or sp < 0:
        raise InvalidInputError(f"sigma_px must be finite and >= 0, got {sigma_px!r}")
    if int(n_refine) != n_refine or n_refine < 0:
        raise InvalidInputError(f"n_refine must be a non-negative integer, got {n_refine!r}")
    sq = _sigma_vector(sigma_q, dm, "sigma_q", "dm")
    sl_user = _sigma_vector(sigma_link, dm, "sigma_link", "dm")
    ss_user = _sigma_vector(sigma_smooth, dm * dv, "sigma_smooth", "dm*dv")

    c = np.array(samples.node_c_px)
    J_pilot, Vr = _finite_differences(samples.delta_c_px, samples.delta_q)
    if sq is None:
        sq = _estimate_sigma_q(samples, J_pilot, sp, Vr)
    edges = neighbour_edges(samples, k_neighbours)
    q_scale = np.sqrt(np.mean(samples.delta_q**2, axis=(0, 1)))
    J_scale = np.sqrt(np.mean(J_pilot.reshape(-1, dm * dv) ** 2, axis=0))

    if solver not in ("auto", "multifrontal", "subgraph", "tiled"):
        raise InvalidInputError(f"solver must be 'auto', 'multifrontal', 'subgraph' or 'tiled', got {solver!r}")
    if solver == "auto":
        if samples.n_nodes <= _AUTO_DIRECT_MAX_NODES:
            solver = "multifrontal"
        else:
            solver = "subgraph" if samples.grid_index is None else "tiled"
    if solver == "tiled":
        return _fit_tiled(samples, sp, sq, sl_user, ss_user, n_refine, tile, tile_margin, J_pilot, edges)
    q, J = np.array(samples.node_q), J_pilot
    n_factors = 0
    sl, ss = sl_user, ss_user
    cache: dict = {}  # node factors and ordering, shared by the refining re-solves
    for _ in range(int(n_refine) + 1):
        if sl_user is None:
            sl = _rms_floor(_link_residuals(c, q, J, edges), 0, q_scale)
        if ss_user is None:
            dJ = (J[edges[:, 0]] - J[edges[:, 1]]).reshape(-1, dm * dv)
            ss = _rms_floor(dJ, 0, J_scale)
        q, J, n_factors = _solve_graph(samples, edges, J_pilot, sp, sq, sl, ss, solver, cache)
    report = FitReport("factor_graph", n_factors, int(edges.shape[0]), tuple(sq.tolist()), tuple(sl.tolist()),
                       tuple(ss.tolist()), int(n_refine), solver)
    return c, q, J, report
