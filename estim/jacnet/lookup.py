"""Exact nearest-node lookup of one visual point in a few Python operations: a uniform grid of cells.

`JacobianNetwork`'s single-target path (`position`, the benchmark's "lookup +
one Newton step") needs the nearest node of one point at a time, where a
`scipy.spatial.cKDTree.query` call is mostly Python-level argument handling, not
the search. `CellIndex` answers the same question exactly with a handful of Python
operations: the nodes' bounding box is cut into cubic cells (edge `cell_px`,
half the median node spacing by default), and each cell stores the few nodes
that can be nearest to some point inside it.

Candidates of a cell
    Let m be the node nearest to the cell's centre. Another node n can be the
    nearest node of a point p of the cell only if p lies on n's side of the
    bisector plane of m and n, ``(p - (m + n)/2) . (n - m) > 0``. The left side is
    linear in p, so its maximum over the cell is exact:
    ``(centre - (m + n)/2) . (n - m) + (cell_px / 2) |n - m|_1``. A cell keeps m and
    every n, among the centre's `k_candidates` nearest nodes, for which that
    maximum is positive. If even the last of those k passes the test, the cell
    might miss a candidate: it is examined again with 4x as many (up to
    `max_candidates`), and only if that still does not settle it is it marked for the
    k-d tree (as are points outside the box, and cells farther from every node than
    about a grid step: outside the network). The answer is therefore always the true
    nearest node (ties aside).

Layout (why it is plain Python, not numpy)
    A query touches a handful of numbers, where each numpy call on a tiny array
    costs about a microsecond of dispatch; Python float arithmetic costs tens of
    nanoseconds per operation. So a query converts its point once (`tolist`) and
    then only indexes: the cell table is one `array.array` of int32 codes (4 bytes
    a cell: code >= 0 is the cell's only candidate node, -1 sends the point to the
    k-d tree, -2 - m names the m-th tuple of several candidates, each candidate
    stored with its coordinates, ``(node, x, y, z)``). Three dimensions (the
    paper's dv = 3) have an unrolled path; other dimensions a generic loop.

Build cost: a bounded nearest-node query over all cells (at most 32 N cells, N
nodes), then a k-nearest query for the cells near the nodes only (a quarter of
them on the industrial bench grid; `estim.bench.jacnet.time_query` reports the
build as ``index_build_s``). It is built on the first single-point query and kept;
memory about 1 kB per node (the cell codes, 4 bytes a cell, and the shared
candidate sets).
"""

from __future__ import annotations

import math
from array import array

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray, NDArray

__all__ = ["CellIndex"]

_FALLBACK = -1
_MAX_CANDIDATES = 192  # most nodes examined for one cell when building


class CellIndex:
    """Exact nearest neighbour of single points among fixed nodes (module docstring).

    Parameters
    ----------
    points : array, shape (N, d)
        The nodes [px].
    tree : cKDTree
        A k-d tree of the same points (used to build, and for the fallback).
    cell_px : float, optional
        Cell edge [px]; default half the median nearest-neighbour spacing,
        enlarged if the box would need more than `max_cells` cells.
    k_candidates : int
        Nodes examined per cell when building (default 12).
    max_cells : int, optional
        Upper bound on the number of cells (default ``max(4096, 32 N)``).
    max_candidates : int
        Where `k_candidates` do not settle a cell, it is asked again with 4x as many,
        up to this many (default 192); a cell still unsettled is left to the k-d tree.

    Attributes
    ----------
    points_list : list of list of float, length N
        The nodes as Python floats [px] (what a query's distance is measured against).
    cell_px, shape, n_fallback, n_multi
        Cell edge [px], cells per axis, and how many cells go to the k-d tree or hold
        several candidates.
    """

    def __init__(self, points: FloatArray, tree: cKDTree, cell_px: float | None = None, k_candidates: int = 12,
                 max_cells: int | None = None, max_candidates: int = _MAX_CANDIDATES) -> None:
        pts = np.asarray(points, dtype=np.float64)
        n, d = pts.shape
        self._tree = tree
        self._points = pts
        self.dim = d
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if cell_px is None:
            if n > 1:
                spacing = float(np.median(tree.query(pts, k=2)[0][:, 1]))
            else:
                spacing = 1.0
            cell_px = max(0.5 * spacing, 1e-9)
        cell = float(cell_px)
        if not (math.isfinite(cell) and cell > 0):
            raise InvalidInputError(f"cell_px must be finite and > 0, got {cell_px!r}")
        max_cells = max(4096, 32 * n) if max_cells is None else int(max_cells)
        ext = np.maximum(hi - lo, 1e-9)
        while np.prod(np.ceil(ext / cell) + 1) > max_cells:
            cell *= 1.25
        shape = (np.ceil(ext / cell) + 1).astype(np.int64)
        self.cell_px = cell
        self.shape = tuple(int(s) for s in shape)
        self._lo = tuple(float(v) for v in lo)
        self._inv = 1.0 / cell
        self._strides = tuple(int(v) for v in np.cumprod(np.concatenate([[1], shape[::-1][:-1]]))[::-1])
        n_cells = int(np.prod(shape))
        # cell centres, C order (last axis fastest), matching self._strides
        axes = [lo[a] + (np.arange(shape[a]) + 0.5) * cell for a in range(d)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(n_cells, d)
        # Only cells near the nodes get candidates: a point farther than `reach` from every
        # node lies outside the network (and such cells, most of the box, would cost most of
        # the build); they go to the k-d tree. reach: the largest distance from a node to its
        # (2 d)-th nearest (about the longest grid step, see JacobianNetwork.local_radius_px)
        # plus half a cell diagonal, so that no point within that distance of a node is missed.
        if n > 2 * d:
            reach = float(tree.query(pts, k=2 * d + 1)[0][:, -1].max()) + 0.5 * cell * math.sqrt(d)
        else:
            reach = math.inf
        near = np.nonzero(np.isfinite(tree.query(centres, k=1, distance_upper_bound=reach)[0]))[0]
        code = np.full(n_cells, _FALLBACK, dtype=np.int64)
        k = min(int(k_candidates), n)
        nn, keep = self._candidates(pts, centres[near], k, cell)
        code[near] = nn[:, 0]
        # a cell whose k-th candidate still passes might miss one: ask again with 4x the
        # candidates, for those cells only (a few percent), so that the k-d tree is needed
        # at query time only far from the nodes
        fallback = keep[:, -1] & (k > 1) & (k < n)
        cand_rows: list[np.ndarray] = []
        cand_cells: list[np.ndarray] = []
        for_cells = near
        while True:
            multi = np.nonzero((keep.sum(axis=1) > 1) & ~fallback)[0]
            cand_cells.append(for_cells[multi])
            cand_rows.append(np.where(keep[multi], nn[multi], -1))
            if not fallback.any() or k >= min(n, max_candidates):
                break
            for_cells = for_cells[fallback]
            k = min(4 * k, n, max(max_candidates, k))
            nn, keep = self._candidates(pts, centres[for_cells], k, cell)
            fallback = keep[:, -1] & (k < n)
        code[for_cells[fallback]] = _FALLBACK
        # several candidates: ((node, x, y, ...), ...), one shared tuple per node and per distinct
        # candidate set (neighbouring cells mostly share theirs), so the table stays small
        self.points_list = pts.tolist()
        node = [(j, *p) for j, p in enumerate(self.points_list)]
        self._multi: list[tuple[tuple, ...]] = []
        for cells_r, rows in zip(cand_cells, cand_rows):
            if not cells_r.size:
                continue
            sets, slot = np.unique(rows, axis=0, return_inverse=True)
            code[cells_r] = -2 - len(self._multi) - np.asarray(slot).reshape(-1)
            self._multi += [tuple(node[j] for j in row if j >= 0) for row in sets.tolist()]
        self._code = array("i", code.astype(np.int32).tobytes())
        self._p3 = (*self._lo, self._inv, *self.shape, *self._strides[:2]) if d == 3 else None
        self.n_fallback = int(np.count_nonzero(code == _FALLBACK))
        self.n_multi = int(np.count_nonzero(code <= -2))

    def _candidates(self, pts: FloatArray, centres: FloatArray, k: int,
                    cell: float) -> tuple[NDArray[np.int64], BoolArray]:
        """The `k` nodes nearest to each cell centre (C, k) and which of them the cell keeps (C, k)."""
        _, nn = self._tree.query(centres, k=k)
        nn = np.asarray(nn, dtype=np.int64).reshape(centres.shape[0], k)
        m = pts[nn[:, 0]]  # nearest node to each centre
        other = pts[nn]  # (C, k, d)
        diff = other - m[:, None, :]  # n - m
        mid = 0.5 * (other + m[:, None, :])
        # exact maximum over the cell of (p - (m + n)/2) . (n - m) (module docstring)
        highest = np.einsum("ckd,ckd->ck", centres[:, None, :] - mid, diff) + 0.5 * cell * np.abs(diff).sum(axis=2)
        keep = highest > 0.0
        keep[:, 0] = True
        return nn, keep

    @property
    def n_cells(self) -> int:
        return len(self._code)

    def nearest(self, c: FloatArray) -> int:
        """Index of the node nearest to one point `c` (d,) (float64 array, no validation)."""
        return self.nearest_list(c.tolist())

    def nearest_list(self, x: list[float]) -> int:
        """Index of the node nearest to one point given as a list of d floats (no validation)."""
        p3 = self._p3
        if p3 is not None:  # d = 3, unrolled
            lo0, lo1, lo2, inv, s0, s1, s2, st0, st1 = p3
            x0, x1, x2 = x
            t0, t1, t2 = (x0 - lo0) * inv, (x1 - lo1) * inv, (x2 - lo2) * inv
            if 0.0 <= t0 < s0 and 0.0 <= t1 < s1 and 0.0 <= t2 < s2:
                code = self._code[int(t0) * st0 + int(t1) * st1 + int(t2)]
                if code >= 0:
                    return code
                if code != _FALLBACK:
                    best, best_d2 = -1, math.inf
                    for i, a, b, c in self._multi[-2 - code]:
                        e0, e1, e2 = x0 - a, x1 - b, x2 - c
                        d2 = e0 * e0 + e1 * e1 + e2 * e2
                        if d2 < best_d2:
                            best, best_d2 = i, d2
                    return best
            return int(self._tree.query(x)[1])
        lo, inv, shape, strides = self._lo, self._inv, self.shape, self._strides
        key = 0
        for a in range(len(x)):
            t = (x[a] - lo[a]) * inv
            if not 0.0 <= t < shape[a]:
                return int(self._tree.query(x)[1])
            key += int(t) * strides[a]
        code = self._code[key]
        if code >= 0:
            return code
        if code == _FALLBACK:
            return int(self._tree.query(x)[1])
        best, best_d2 = -1, math.inf
        for cand in self._multi[-2 - code]:
            d2 = 0.0
            for a in range(len(x)):
                e = x[a] - cand[a + 1]
                d2 += e * e
            if d2 < best_d2:
                best, best_d2 = cand[0], d2
        return best
