"""Measured grid samples: the raw material of a network of Jacobians.

Valencia 1996 (docs/sources.md) measures, at each node i of a grid, the
visual coordinates c_i [px] and motor coordinates q_i [motor units] of the arm's
end point, then K small probe moves around it (they used +15 mm along x, y, z;
central +-h probes give O(h^2) Jacobians). `GridSamples` holds exactly that, with
no Cartesian information: the network never needs it.

Dimensions: dv visual coordinates (the paper used 3, ``(x_left, x_right, mean y)``,
or 4, both pixels of both cameras) and dm motor coordinates (3 for their SCARA
arm). The visuo-motor map c -> q is only defined when dv >= dm (eq. 8 uses the
left pseudoinverse J_c^+), and each node needs at least dm linearly independent
probe displacements in both spaces so that ``J = dQ dC^+`` has full rank dm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array, readonly_copy, to_float

__all__ = ["GridSamples", "load_samples", "save_samples"]

IntArray = NDArray[np.int64]

# Relative singular-value threshold below which probe displacements count as
# linearly dependent (the smallest of the dm leading singular values of dC or dQ
# against the largest).
_RANK_RTOL = 1e-6


@dataclass(frozen=True, eq=False)
class GridSamples:
    """Node and probe measurements of a grid (validated, read-only, float64).

    Parameters
    ----------
    node_c_px : array, shape (N, dv)
        Visual coordinates of the N nodes [px].
    node_q : array, shape (N, dm)
        Motor coordinates of the nodes [motor units].
    probe_c_px : array, shape (N, K, dv)
        Visual coordinates of the K probes around each node [px].
    probe_q : array, shape (N, K, dm)
        Motor coordinates of the probes [motor units].
    grid_index : int array, shape (N, G), optional
        Integer grid coordinates of the nodes (G = 3 for a 3-D grid); nodes whose
        indices differ by 1 in one coordinate are neighbours (6-connected for
        G = 3). Rows must be unique. None: neighbours are found in visual space.

    Raises
    ------
    InvalidInputError
        On inconsistent shapes, NaN/inf (naming the array and the first bad index),
        dv < dm, fewer than dm probes, or probes that do not span dm directions.
    """

    node_c_px: FloatArray
    node_q: FloatArray
    probe_c_px: FloatArray
    probe_q: FloatArray
    grid_index: IntArray | None = None

    def __post_init__(self) -> None:
        c = as_float_array(self.node_c_px, "node_c_px", (None, None))
        n, dv = c.shape
        q = as_float_array(self.node_q, "node_q", (n, None))
        dm = q.shape[1]
        if n < 1 or dm < 1 or dv < 1:
            raise InvalidInputError(
                f"need at least one node with dv, dm >= 1; got node_c_px {c.shape}, node_q {q.shape}")
        if dv < dm:
            raise InvalidInputError(
                f"node_c_px has dv = {dv} visual coordinates but node_q has dm = {dm} motor coordinates; "
                "the network needs dv >= dm (eq. 8 of Valencia 1996 uses the left pseudoinverse of J_c)")
        pc = as_float_array(self.probe_c_px, "probe_c_px", (n, None, dv))
        k = pc.shape[1]
        pq = as_float_array(self.probe_q, "probe_q", (n, k, dm))
        if k < dm:
            raise InvalidInputError(f"probe_c_px has K = {k} probes per node; need at least dm = {dm}")
        for name, delta in (("probe_c_px", pc - c[:, None, :]), ("probe_q", pq - q[:, None, :])):
            s = np.linalg.svd(delta, compute_uv=False)  # (N, min(K, d)), descending
            weak = s[:, dm - 1] <= _RANK_RTOL * s[:, 0]
            if weak.any():
                i = int(np.argmax(weak))
                raise InvalidInputError(
                    f"{name}: the probes of node {i} do not span {dm} independent directions around the node "
                    f"(singular values {np.round(s[i], 9).tolist()}); need >= dm = {dm} linearly independent probes")
        gi = None
        if self.grid_index is not None:
            raw = to_float(self.grid_index, "grid_index")
            if raw.ndim != 2 or raw.shape[0] != n or raw.shape[1] < 1:
                raise InvalidInputError(f"grid_index must have shape ({n}, G), got {raw.shape}")
            if not np.all(np.isfinite(raw)) or not np.array_equal(raw, np.round(raw)):
                bad = np.argwhere(~np.isfinite(raw) | (raw != np.round(raw)))[0]
                raise InvalidInputError(
                    f"grid_index must hold integers (first bad at index {tuple(int(i) for i in bad)})")
            gi = raw.astype(np.int64)
            if np.unique(gi, axis=0).shape[0] != n:
                raise InvalidInputError("grid_index rows must be unique (two nodes share grid coordinates)")
            gi = readonly_copy(gi, dtype=None)
        object.__setattr__(self, "node_c_px", readonly_copy(c, dtype=None))
        object.__setattr__(self, "node_q", readonly_copy(q, dtype=None))
        object.__setattr__(self, "probe_c_px", readonly_copy(pc, dtype=None))
        object.__setattr__(self, "probe_q", readonly_copy(pq, dtype=None))
        object.__setattr__(self, "grid_index", gi)

    @property
    def n_nodes(self) -> int:
        """N, the number of nodes."""
        return self.node_c_px.shape[0]

    @property
    def n_probes(self) -> int:
        """K, the number of probes per node."""
        return self.probe_c_px.shape[1]

    @property
    def dim_visual(self) -> int:
        """dv, the number of visual coordinates."""
        return self.node_c_px.shape[1]

    @property
    def dim_motor(self) -> int:
        """dm, the number of motor coordinates."""
        return self.node_q.shape[1]

    @property
    def delta_c_px(self) -> FloatArray:
        """Probe displacements in visual space ``c_k - c_i``, shape (N, K, dv) [px]."""
        return self.probe_c_px - self.node_c_px[:, None, :]

    @property
    def delta_q(self) -> FloatArray:
        """Probe displacements in motor space ``q_k - q_i``, shape (N, K, dm) [motor units]."""
        return self.probe_q - self.node_q[:, None, :]

    def subset(self, nodes: ArrayLike) -> GridSamples:
        """The samples of some nodes (index array or boolean mask), grid_index kept."""
        idx = np.arange(self.n_nodes)[np.asarray(nodes)]
        gi = None if self.grid_index is None else self.grid_index[idx]
        return GridSamples(self.node_c_px[idx], self.node_q[idx], self.probe_c_px[idx], self.probe_q[idx], gi)

    def __repr__(self) -> str:
        grid = "none" if self.grid_index is None else "set"
        return (f"GridSamples(n_nodes={self.n_nodes}, n_probes={self.n_probes}, dim_visual={self.dim_visual}, "
                f"dim_motor={self.dim_motor}, grid_index={grid})")


# ---------------------------------------------------------------------- files
SAMPLES_FORMAT = "estim.jacnet.grid_samples"
SAMPLES_SCHEMA_VERSION = 1


def save_samples(samples: GridSamples, path: str | Path, *, truth: dict[str, np.ndarray] | None = None,
                 metadata: dict | None = None, overwrite: bool = False) -> Path:
    """Write measured grid samples to one deterministic ``.npz`` (`estim.io.npz`).

    `truth` may hold evaluation-only arrays (e.g. the true node positions
    ``node_p_world``); they are stored as ``truth_<name>`` and `load_samples`
    never puts them into the `GridSamples` (the network never sees truth).
    Refuses to replace an existing file unless `overwrite`.
    """
    from estim.io.npz import write_npz

    arrays = {"node_c_px": samples.node_c_px, "node_q": samples.node_q, "probe_c_px": samples.probe_c_px,
              "probe_q": samples.probe_q}
    if samples.grid_index is not None:
        arrays["grid_index"] = samples.grid_index
    for name, value in (truth or {}).items():
        arrays[f"truth_{name}"] = np.asarray(value)
    meta = dict(metadata or {})
    meta.update({"format": SAMPLES_FORMAT, "schema_version": SAMPLES_SCHEMA_VERSION,
                 "n_nodes": samples.n_nodes, "n_probes": samples.n_probes,
                 "dim_visual": samples.dim_visual, "dim_motor": samples.dim_motor})
    return write_npz(path, arrays, meta, overwrite=overwrite, what="grid-samples file")


def load_samples(path: str | Path) -> tuple[GridSamples, dict[str, np.ndarray], dict]:
    """(samples, truth arrays, metadata) of a file written by `save_samples`.

    Raises `DatasetError` for a missing, truncated, foreign or inconsistent file.
    """
    from estim.errors import DatasetError, EstimError
    from estim.io.npz import read_npz

    members, meta = read_npz(path, format_name=SAMPLES_FORMAT, what="grid-samples file")
    if meta.get("schema_version") != SAMPLES_SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {meta.get('schema_version')!r}; this estim reads "
                           f"version {SAMPLES_SCHEMA_VERSION}")
    missing = [k for k in ("node_c_px", "node_q", "probe_c_px", "probe_q") if k not in members]
    if missing:
        raise DatasetError(f"{path}: array(s) {', '.join(missing)} missing")
    try:
        samples = GridSamples(members["node_c_px"], members["node_q"], members["probe_c_px"], members["probe_q"],
                              members.get("grid_index"))
    except EstimError as exc:
        raise DatasetError(f"{path}: invalid samples: {exc}") from None
    truth = {k[len("truth_"):]: v for k, v in members.items() if k.startswith("truth_")}
    return samples, truth, meta
