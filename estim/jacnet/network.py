"""The network of Jacobians: stored nodes (c_i, q_i, J_i) and the open-loop map c -> q.

Valencia 1996 (docs/sources.md) stores, per node i, the visual coordinates
c_i [px], the motor coordinates q_i [motor units] and the visuo-motor Jacobian
``J_i = J_q^-1 J_c^+`` (dm x dv, motor units per pixel; from data ``J = dQ dC^+``).
A visual target c is reached open-loop from the nearest node 0 by

    q = q0 + J0 (c - c0)                                eq. 13, sign corrected

(the paper prints ``(c0 - c)``; its own algorithm listing uses ``(c - c0)``).

Nearest node
    ``metric="euclidean"`` (the paper's choice, eq. 14): Euclidean in visual space
    [px], with a `scipy.spatial.cKDTree`. ``metric="motor"``: the paper's eq. 15
    measures distance with the metric tensor G = (J_c^+)^T J_c^+ (eq. 10), which
    needs the Cartesian Jacobians that the network discards. What the network does
    know is the motor-space pull-back ``M_i = J_i^T H J_i`` (dv x dv): the squared
    distance ``(c - c_i)^T M_i (c - c_i)`` is the motor displacement ``J_i (c - c_i)``
    measured with a motor metric H (identity by default; pass the paper's motor
    metric tensor H = J_q^T J_q of eq. 11 to get exactly G, since
    ``J^T H J = (J_q J)^T (J_q J) = (J_c^+)^T J_c^+``). It is implemented as a
    re-ranking: the `k_candidates` Euclidean nearest nodes (8 by default, the
    paper's "no more than eight points analysed") are re-ranked by M_i. That is
    exact whenever the metric-nearest node is among those candidates.

Storage
    Nodes are saved as float32 (dv + dm + dm*dv values: 15 floats = 60 bytes per
    node for dv = dm = 3, against the paper's 80 bytes) and computed with in
    float64 after loading. ``save(..., dtype="float64")`` keeps full precision.

One idea, so one module despite its length: the stored network and its open-loop map, with the lookup it needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import DatasetError, InvalidInputError
from estim.io.npz import read_npz, write_npz
from estim.io.text import input_path
from estim.jacnet.fit import FitReport, fit_factor_graph, fit_finite_difference
from estim.jacnet.lookup import CellIndex
from estim.jacnet.samples import GridSamples
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array, as_int, as_points, readonly_copy

__all__ = ["JacobianNetwork", "MotorVisualNetwork"]

FORMAT_NAME = "estim.jacnet"
SCHEMA_VERSION = 1
_STORE_DTYPES = {"float32": np.float32, "float64": np.float64}


def _local_radius(points: FloatArray, k: int) -> FloatArray:
    """Distance from each point to its k-th nearest other point (inf for a lone point)."""
    n = points.shape[0]
    if n < 2:
        return np.full(n, np.inf)
    k = min(k, n - 1)
    d, _ = cKDTree(points).query(points, k=k + 1)
    return np.asarray(d)[:, -1] if np.ndim(d) == 2 else np.full(n, float(d))


# Visual coordinates [px] whose squared norm is beyond this make the distances to the nodes overflow
# (the nearest-node search then finds no node): no camera sees that far.
MAX_VISUAL_SQ = 1e300


def check_visual_range(c: FloatArray, name: str) -> None:
    """Refuse visual targets (N, dv) or (dv,) so far out that no nearest node can be found."""
    with np.errstate(over="ignore", invalid="ignore"):
        inside = (np.square(c).sum(axis=-1) < MAX_VISUAL_SQ).all()
    if not inside:
        raise InvalidInputError(f"{name} is too far out (|c| beyond 1e150 px) to find a nearest node")


@dataclass(frozen=True, eq=False)
class JacobianNetwork:
    """A fitted network of visuo-motor Jacobians (read-only).

    Parameters
    ----------
    node_c_px : array, shape (N, dv)
        Visual coordinates of the nodes [px].
    node_q : array, shape (N, dm)
        Motor coordinates of the nodes [motor units].
    node_J : array, shape (N, dm, dv)
        Jacobians ``dq/dc`` [motor units / px] (``J = J_q^-1 J_c^+``).
    report : FitReport, optional
        How it was fitted (not saved with the network, except its method).

    Notes
    -----
    Build with `JacobianNetwork.fit` from `GridSamples`, or `load`.
    """

    node_c_px: FloatArray
    node_q: FloatArray
    node_J: FloatArray
    report: FitReport | None = None
    _tree: cKDTree = field(init=False, repr=False)
    _radius_px: FloatArray = field(init=False, repr=False)
    _cells: CellIndex | None = field(init=False, repr=False, default=None)
    _offset_q: FloatArray = field(init=False, repr=False)
    _rows3: list[tuple[float, ...]] | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        c = as_float_array(self.node_c_px, "node_c_px", (None, None))
        n, dv = c.shape
        q = as_float_array(self.node_q, "node_q", (n, None))
        dm = q.shape[1]
        if n < 1 or dm < 1 or dv < dm:
            raise InvalidInputError(f"need N >= 1 nodes and dv >= dm >= 1; got node_c_px {c.shape}, node_q {q.shape}")
        J = as_float_array(self.node_J, "node_J", (n, dm, dv))
        object.__setattr__(self, "node_c_px", readonly_copy(c))
        object.__setattr__(self, "node_q", readonly_copy(q))
        object.__setattr__(self, "node_J", readonly_copy(J))
        object.__setattr__(self, "_tree", cKDTree(self.node_c_px))
        object.__setattr__(self, "_radius_px", readonly_copy(_local_radius(self.node_c_px, 2 * dm)))
        # eq. 13 as an affine map per node: q = (q_i - J_i c_i) + J_i c
        object.__setattr__(self, "_offset_q", readonly_copy(self.node_q - np.einsum("nav,nv->na", self.node_J,
                                                                                    self.node_c_px)))

    # ------------------------------------------------------------------ construction
    @classmethod
    def fit(
        cls,
        samples: GridSamples,
        method: str = "finite_difference",
        *,
        sigma_px: float | None = None,
        sigma_q: float | ArrayLike | None = None,
        sigma_link: float | ArrayLike | None = None,
        sigma_smooth: float | ArrayLike | None = None,
        k_neighbours: int | None = None,
        n_refine: int | None = None,
        solver: str | None = None,
    ) -> JacobianNetwork:
        """Fit the nodes from measured samples.

        Parameters
        ----------
        samples : GridSamples
        method : {"finite_difference", "factor_graph"}
            ``"finite_difference"``: the paper, node by node ``J = dQ dC^+``.
            ``"factor_graph"``: one GTSAM batch solve over all samples with
            neighbour consistency and smoothness (`estim.jacnet.fit`).
        sigma_px : float, optional
            Pixel noise [px] (factor graph; default 0.5).
        sigma_q : float or array (dm,), optional
            Motor repeatability [motor units] (factor graph; default: estimated).
        sigma_link : float or array (dm,), optional
            Neighbour-link remainder [motor units] (factor graph; default: estimated).
        sigma_smooth : float or array (dm, dv), optional
            Neighbouring Jacobian difference [motor units / px] (default: estimated).
        k_neighbours : int, optional
            Visual-space neighbours when ``samples.grid_index`` is None (default 6).
        n_refine : int, optional
            Re-solves with re-estimated weights (default 1).
        solver : {"auto", "multifrontal", "subgraph", "tiled"}, optional
            GTSAM linear solver (default "auto": multifrontal up to 5000 nodes).

        Raises
        ------
        InvalidInputError
            For an unknown method, or factor-graph options given with
            ``method="finite_difference"``.
        """
        if not isinstance(samples, GridSamples):
            raise InvalidInputError(f"samples must be GridSamples, got {type(samples).__name__}")
        options = {"sigma_px": sigma_px, "sigma_q": sigma_q, "sigma_link": sigma_link, "sigma_smooth": sigma_smooth,
                   "k_neighbours": k_neighbours, "n_refine": n_refine, "solver": solver}
        if method == "finite_difference":
            given = sorted(k for k, v in options.items() if v is not None)
            if given:
                raise InvalidInputError(f"method='finite_difference' takes no weights; got {', '.join(given)} "
                                        "(they belong to method='factor_graph')")
            c, q, J, report = fit_finite_difference(samples)
        elif method == "factor_graph":
            c, q, J, report = fit_factor_graph(
                samples,
                sigma_px=0.5 if sigma_px is None else sigma_px,
                sigma_q=sigma_q,
                sigma_link=sigma_link,
                sigma_smooth=sigma_smooth,
                k_neighbours=6 if k_neighbours is None else k_neighbours,
                n_refine=1 if n_refine is None else n_refine,
                solver="auto" if solver is None else solver,
            )
        else:
            raise InvalidInputError(f"method must be 'finite_difference' or 'factor_graph', got {method!r}")
        return cls(c, q, J, report)

    # ------------------------------------------------------------------ sizes
    @property
    def n_nodes(self) -> int:
        """N, the number of nodes."""
        return self.node_c_px.shape[0]

    @property
    def dim_visual(self) -> int:
        """dv."""
        return self.node_c_px.shape[1]

    @property
    def dim_motor(self) -> int:
        """dm."""
        return self.node_q.shape[1]

    @property
    def nbytes_per_node(self) -> int:
        """Storage per node as saved (float32): 4 (dv + dm + dm dv) bytes; 60 for dv = dm = 3."""
        dv, dm = self.dim_visual, self.dim_motor
        return 4 * (dv + dm + dm * dv)

    @property
    def local_radius_px(self) -> FloatArray:
        """Per node, the distance to its (2 dm)-th nearest other node [px], shape (N,).

        For an interior node of a 3-D grid that is its farthest grid neighbour, so
        every point inside the grid lies within this radius of its nearest node
        (a cell's half-diagonal is shorter than its longest edge). `position` uses
        it as the default limit beyond which a target counts as outside the region.
        """
        return self._radius_px

    # ------------------------------------------------------------------ lookup
    def nearest(
        self,
        c_px: ArrayLike,
        metric: str = "euclidean",
        *,
        motor_metric: ArrayLike | None = None,
        k_candidates: int = 8,
    ) -> tuple[NDArray[np.int64], FloatArray]:
        """Nearest node(s) to visual point(s) (eq. 14).

        Parameters
        ----------
        c_px : array, shape (M, dv) or (dv,)
            Visual targets [px].
        metric : {"euclidean", "motor"}
            Euclidean in visual space, or the pulled-back motor metric
            ``J_i^T H J_i`` re-ranking `k_candidates` Euclidean candidates (module
            docstring).
        motor_metric : array, shape (dm, dm) or (dm,), optional
            H for ``metric="motor"`` (symmetric positive definite, or its diagonal);
            identity by default.
        k_candidates : int
            Euclidean candidates re-ranked under ``metric="motor"``.

        Returns
        -------
        index : int array, shape (M,) (or an int for one target)
        distance : array, shape (M,) (or a float)
            [px] for "euclidean", [motor units] for "motor".
        """
        if metric == "euclidean" and self._is_plain_point(c_px):
            return self.nearest_point(c_px)  # type: ignore[arg-type,return-value]
        c, single = as_points(c_px, "c_px", self.dim_visual)
        check_visual_range(c, "c_px")
        if metric == "euclidean":
            d, idx = self._tree.query(c)
            idx, d = np.asarray(idx, dtype=np.int64), np.asarray(d, dtype=np.float64)
        elif metric == "motor":
            H = self._motor_metric(motor_metric)
            k = min(as_int(k_candidates, "k_candidates", min=1), self.n_nodes)
            _, cand = self._tree.query(c, k=k)
            cand = np.asarray(cand, dtype=np.int64).reshape(c.shape[0], k)
            dq = np.einsum("mkav,mkv->mka", self.node_J[cand], c[:, None, :] - self.node_c_px[cand])  # J_i (c - c_i)
            d2 = np.einsum("mka,ab,mkb->mk", dq, H, dq)  # eq. 15 with G -> J^T H J
            best = np.argmin(d2, axis=1)
            idx = cand[np.arange(c.shape[0]), best]
            d = np.sqrt(np.maximum(d2[np.arange(c.shape[0]), best], 0.0))
        else:
            raise InvalidInputError(f"metric must be 'euclidean' or 'motor', got {metric!r}")
        if single:
            return int(idx[0]), float(d[0])  # type: ignore[return-value]
        return idx, d

    def _motor_metric(self, motor_metric: ArrayLike | None) -> FloatArray:
        dm = self.dim_motor
        if motor_metric is None:
            return np.eye(dm)
        H = np.asarray(motor_metric, dtype=np.float64)
        if H.shape == (dm,):
            H = np.diag(H)
        H = as_float_array(H, "motor_metric", (dm, dm))
        if not np.allclose(H, H.T) or np.linalg.eigvalsh(H).min() <= 0:
            raise InvalidInputError("motor_metric must be symmetric positive definite")
        return H

    def motor_for(
        self,
        c_px: ArrayLike,
        metric: str = "euclidean",
        *,
        motor_metric: ArrayLike | None = None,
        k_candidates: int = 8,
    ) -> FloatArray:
        """Open-loop motor coordinates for visual target(s), eq. 13 (sign corrected).

        Parameters
        ----------
        c_px : array, shape (M, dv) or (dv,)
            Visual targets [px].
        metric, motor_metric, k_candidates
            Nearest-node choice, see `nearest`.

        Returns
        -------
        array, shape (M, dm) or (dm,)
            ``q = q0 + J0 (c - c0)`` [motor units] from each target's nearest node.
        """
        if metric == "euclidean" and self._is_plain_point(c_px):
            return self.motor_for_point(c_px)[0]  # type: ignore[arg-type]
        c, single = as_points(c_px, "c_px", self.dim_visual)
        check_visual_range(c, "c_px")
        idx, _ = self.nearest(c, metric, motor_metric=motor_metric, k_candidates=k_candidates)
        # eq. 13 (Valencia 1996), sign corrected: q = q0 + J0 (c - c0)
        q = self.node_q[idx] + np.einsum("mav,mv->ma", self.node_J[idx], c - self.node_c_px[idx])
        return q[0] if single else q

    def _is_plain_point(self, c_px: object) -> bool:
        """The already-valid common case of one target: a finite float64 array of shape (dv,).

        Checked in well under a microsecond (the sum of the coordinates is finite only if
        every one is; an overflowing sum just takes the full `as_points` check).
        Anything else goes through `as_points`, which names what is wrong.
        """
        return (type(c_px) is np.ndarray and c_px.dtype == np.float64  # type: ignore[union-attr]
                and c_px.shape == (self.node_c_px.shape[1],)  # type: ignore[union-attr]
                and sum(v * v for v in c_px.tolist()) < MAX_VISUAL_SQ)  # type: ignore[union-attr]

    def lookup_grid(self) -> CellIndex:
        """The single-point lookup grid (`estim.jacnet.lookup.CellIndex`), built on first use.

        `motor_for_point`, `newton_step` and `nearest_point` build it themselves when needed;
        call this beforehand to keep its one-off build out of a timed loop.
        """
        if self._cells is None:
            cells = CellIndex(self.node_c_px, self._tree)
            if self.dim_visual == 3 and self.dim_motor == 3:
                # per node (q0 - J0 c0, J0 row-major) as Python floats, for the unrolled 3 x 3 kernels
                rows = np.concatenate([self._offset_q, self.node_J.reshape(self.n_nodes, 9)], axis=1)
                object.__setattr__(self, "_rows3", [tuple(r) for r in rows.tolist()])
            object.__setattr__(self, "_cells", cells)
        return self._cells  # type: ignore[return-value]

    def nearest_point(self, c: FloatArray) -> tuple[int, float]:
        """Nearest node of one target, fast path without validation.

        Parameters
        ----------
        c : float64 array, shape (dv,)
            One finite visual target [px]; not checked (`nearest` checks).

        Returns
        -------
        (int, float)
            Index of the Euclidean-nearest node and its distance [px].
        """
        x = c.tolist()
        grid = self.lookup_grid()
        i = grid.nearest_list(x)
        return i, math.dist(x, grid.points_list[i])

    # The single-target kernels below work on Python floats, not numpy: for dv = dm = 3 a
    # 3 x 3 product is nine float multiplications, each far cheaper in Python than the
    # dispatch of one numpy call on a 3-vector (indexing, subtraction, matmul, addition).
    # Other dimensions use numpy.
    def motor_for_point(self, c: FloatArray) -> tuple[FloatArray, int]:
        """Eq. 13 for one target, fast path without validation (the single-query kernel).

        ``q = (q0 - J0 c0) + J0 c``: eq. 13 (sign corrected) with the node's
        offset precomputed; the nearest node comes from `estim.jacnet.lookup`.
        Same result as ``motor_for(c)`` with the Euclidean metric.

        Parameters
        ----------
        c : float64 array, shape (dv,)
            One finite visual target [px]; not checked (`motor_for` checks).

        Returns
        -------
        q : array, shape (dm,)
            Open-loop motor coordinates [motor units] (a new array).
        node : int
            Index of the nearest node, whose Jacobian `newton_step` reuses.
        """
        x = c.tolist()
        i = (self._cells or self.lookup_grid()).nearest_list(x)
        rows = self._rows3
        if rows is None:
            return self._offset_q[i] + self.node_J[i] @ c, i
        o0, o1, o2, j0, j1, j2, j3, j4, j5, j6, j7, j8 = rows[i]
        x0, x1, x2 = x
        return np.array([o0 + j0 * x0 + j1 * x1 + j2 * x2, o1 + j3 * x0 + j4 * x1 + j5 * x2,
                         o2 + j6 * x0 + j7 * x1 + j8 * x2]), i

    def newton_step(self, q: FloatArray, i: int, target: FloatArray, measured: FloatArray) -> FloatArray:
        """One modified-Newton correction ``q + J_i (target - measured)``, fast path without validation.

        The Valencia 1996 (section 3) step with the fixed Jacobian of node `i`
        (the node `motor_for_point` returned).

        Parameters
        ----------
        q : float64 array, shape (dm,)
            Current motor coordinates [motor units].
        i : int
            Node index, ``0 <= i < n_nodes`` (not checked).
        target, measured : float64 arrays, shape (dv,)
            Visual target and the measured visual coordinates at `q` [px].

        Returns
        -------
        array, shape (dm,)
            The corrected motor coordinates (a new array).
        """
        if self._cells is None:
            self.lookup_grid()
        rows = self._rows3
        if rows is None:
            return q + self.node_J[i] @ (target - measured)
        _, _, _, j0, j1, j2, j3, j4, j5, j6, j7, j8 = rows[i]
        t0, t1, t2 = target.tolist()
        m0, m1, m2 = measured.tolist()
        e0, e1, e2 = t0 - m0, t1 - m1, t2 - m2
        q0, q1, q2 = q.tolist()
        return np.array([q0 + j0 * e0 + j1 * e1 + j2 * e2, q1 + j3 * e0 + j4 * e1 + j5 * e2,
                         q2 + j6 * e0 + j7 * e1 + j8 * e2])

    # ------------------------------------------------------------------ inversion
    def inverse(self) -> MotorVisualNetwork:
        """The motor -> visual network on the same nodes, with ``J_i^+`` (dv x dm).

        With dv >= dm (section 2 of the paper), ``J^+ = J^T (J J^T)^-1`` and
        ``J J^+ = I``; for dv = dm it is ``J^-1``.
        """
        return MotorVisualNetwork(self.node_q, self.node_c_px, np.linalg.pinv(self.node_J))

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path, *, overwrite: bool = False, dtype: str = "float32") -> Path:
        """Write the network to `path` (``.npz``, deterministic bytes).

        Parameters
        ----------
        path : str or Path
        overwrite : bool
            Replace an existing file; otherwise `DatasetError`.
        dtype : {"float32", "float64"}
            Stored precision (float32: `nbytes_per_node` bytes per node).
        """
        if dtype not in _STORE_DTYPES:
            raise InvalidInputError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
        t = _STORE_DTYPES[dtype]
        arrays = {"c_px": self.node_c_px.astype(t), "q": self.node_q.astype(t), "J": self.node_J.astype(t)}
        meta = {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            "n_nodes": self.n_nodes,
            "dim_visual": self.dim_visual,
            "dim_motor": self.dim_motor,
            "dtype": dtype,
            "method": None if self.report is None else self.report.method,
        }
        return write_npz(path, arrays, meta, overwrite=overwrite, what="network file")

    @classmethod
    def load(cls, path: str | Path) -> JacobianNetwork:
        """Read a network written by `save` (values become float64).

        Raises
        ------
        DatasetError
            Missing, truncated or foreign file, other schema version, or arrays
            whose shapes or values do not fit the metadata.
        """
        path = input_path(path, "Jacobian network file")
        members, meta = read_npz(path, format_name=FORMAT_NAME, what="Jacobian network file")
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise DatasetError(f"{path}: schema version {meta.get('schema_version')!r}; this estim reads "
                               f"version {SCHEMA_VERSION}")
        n, dv, dm = meta.get("n_nodes"), meta.get("dim_visual"), meta.get("dim_motor")
        if not all(isinstance(x, int) and x >= 1 for x in (n, dv, dm)):
            raise DatasetError(f"{path}: metadata n_nodes / dim_visual / dim_motor are not positive integers")
        want = {"c_px": (n, dv), "q": (n, dm), "J": (n, dm, dv)}
        for key, shape in want.items():
            if key not in members:
                raise DatasetError(f"{path}: array {key!r} is missing")
            a = members[key]
            if a.shape != shape or a.dtype not in (np.float32, np.float64):
                raise DatasetError(f"{path}: array {key!r} has shape {a.shape} and dtype {a.dtype}, "
                                   f"expected {shape} float32/float64")
            if not np.all(np.isfinite(a)):
                raise DatasetError(f"{path}: array {key!r} holds NaN or inf")
        method = meta.get("method")
        report = FitReport(method) if isinstance(method, str) else None
        try:
            return cls(members["c_px"], members["q"], members["J"], report)
        except InvalidInputError as exc:
            raise DatasetError(f"{path}: {exc}") from None

    def __repr__(self) -> str:
        method = None if self.report is None else self.report.method
        return (f"JacobianNetwork(n_nodes={self.n_nodes}, dim_visual={self.dim_visual}, "
                f"dim_motor={self.dim_motor}, method={method!r})")


@dataclass(frozen=True, eq=False)
class MotorVisualNetwork:
    """The inverse network: motor -> visual on the same nodes (from `JacobianNetwork.inverse`).

    Parameters
    ----------
    node_q : array, shape (N, dm)
        Motor coordinates of the nodes [motor units].
    node_c_px : array, shape (N, dv)
        Visual coordinates [px].
    node_J_inv : array, shape (N, dv, dm)
        ``dc/dq = J^+`` [px / motor unit].

    Notes
    -----
    The nearest node is Euclidean in motor space, in the motor units as given
    (rescale the motor coordinates first if they mix very different units).
    """

    node_q: FloatArray
    node_c_px: FloatArray
    node_J_inv: FloatArray
    _tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = as_float_array(self.node_q, "node_q", (None, None))
        n, dm = q.shape
        c = as_float_array(self.node_c_px, "node_c_px", (n, None))
        Ji = as_float_array(self.node_J_inv, "node_J_inv", (n, c.shape[1], dm))
        object.__setattr__(self, "node_q", readonly_copy(q))
        object.__setattr__(self, "node_c_px", readonly_copy(c))
        object.__setattr__(self, "node_J_inv", readonly_copy(Ji))
        object.__setattr__(self, "_tree", cKDTree(self.node_q))

    @property
    def n_nodes(self) -> int:
        """N."""
        return self.node_q.shape[0]

    def nearest(self, q: ArrayLike) -> tuple[NDArray[np.int64], FloatArray]:
        """Nearest node(s) in motor space: index (M,) and distance (M,) [motor units]."""
        qq, single = as_points(q, "q", self.node_q.shape[1])
        d, idx = self._tree.query(qq)
        idx, d = np.asarray(idx, dtype=np.int64), np.asarray(d, dtype=np.float64)
        if single:
            return int(idx[0]), float(d[0])  # type: ignore[return-value]
        return idx, d

    def visual_for(self, q: ArrayLike) -> FloatArray:
        """Predicted visual coordinates ``c = c0 + J0^+ (q - q0)`` [px] for motor point(s).

        Parameters
        ----------
        q : array, shape (M, dm) or (dm,)

        Returns
        -------
        array, shape (M, dv) or (dv,)
        """
        qq, single = as_points(q, "q", self.node_q.shape[1])
        idx, _ = self.nearest(qq)
        c = self.node_c_px[idx] + np.einsum("mvd,md->mv", self.node_J_inv[idx], qq - self.node_q[idx])
        return c[0] if single else c
