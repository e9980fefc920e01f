"""What the tower task measures once, before any block: the arm's network and the image maps.

`measure_network` measures the gripper arm's grid in a block-free cell (the paper's 5 x 17 x 8
grid, analytic LED detection, fitted by the factor graph). The same measurement, kept per
camera, gives the image maps the task uses in place of any camera calibration:

- `TableMap`: a point's left-image position -> its right-image position near the table (a
  cubic fit through the end point's image pairs 3 cm below the grid's lowest layer, 2 cm over
  the table, where the blocks' centres are); it pairs each block's blobs.
- `VerticalField`: where each camera images a vertical line (a cubic fit of du/dv).
- `HeadingField`: the image angle of a horizontal line of each heading of the wrist, anywhere in
  each image (the LED line seen at every node at several headings of the wrist); read backwards,
  the wrist heading at which the LED line would lie along a block's edge seen there.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from estim.errors import GeometryError
from estim.jacnet import GridSamples, JacobianNetwork
from estim.typing import FloatArray
from sim.workcell.block_vision import wrap_line_angle
from sim.workcell.blocks import GRIPPER_URDF
from sim.workcell.cell import Workcell
from sim.workcell.measure import GridSpec, measure_grid

__all__ = ["HeadingField", "TableMap", "TowerNetwork", "VerticalField", "measure_network"]

#: Wrist headings at which the LED line is seen at every node to fit the `HeadingField` [rad].
_FIELD_HEADINGS_RAD = np.radians(np.arange(0.0, 180.0, 30.0))
#: Column offsets [m] of extra heading poses below the grid's lowest layer (the blocks' edges lie lower).
_FIELD_BELOW_M = (0.015, 0.03)

_S3 = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]])  # (u_l, v_l, u_r, v_r) -> (u_l, u_r, mean v)


def _cubic(uv: FloatArray) -> FloatArray:
    u, v = (uv[:, 0] - 320.0) / 320.0, (uv[:, 1] - 240.0) / 240.0
    return np.column_stack([u**i * v**j for i in range(4) for j in range(4 - i)])


@dataclass(frozen=True, eq=False)
class TableMap:
    """Left-image point -> right-image point near the table (a cubic in (u, v), module docstring; rms 0.4 px
    over the image pairs, where a quadratic leaves 2.6). (Fitted on the grid's lowest layer, 5 cm over the
    table, it put the blocks' right blobs 15-19 px off, and paired two blocks' blobs crosswise.)"""

    coef: FloatArray  # (10, 2)
    rms_px: float

    @classmethod
    def fit(cls, uv_left: FloatArray, uv_right: FloatArray) -> TableMap:
        A = _cubic(uv_left)
        coef, *_ = np.linalg.lstsq(A, uv_right, rcond=None)
        rms = float(np.sqrt(np.mean((A @ coef - uv_right) ** 2)))
        return cls(coef, rms)

    def __call__(self, uv_left: FloatArray) -> FloatArray:
        return _cubic(np.atleast_2d(uv_left)) @ self.coef


@dataclass(frozen=True, eq=False)
class VerticalField:
    """Where one camera images a vertical line: its slope du/dv [-] over the image, a cubic in (u, v).

    Fitted (`fit`) to the measured grid: nodes whose motor counts differ only in the column lie on one
    vertical line (the column is the arm's vertical axis), so each such stack of nodes is the image of a
    vertical, and its consecutive nodes give the slope between them. The cameras look down and their lenses
    bend lines: a vertical's image is tilted, and curved, and a local measurement of its slope higher up
    (at the held block) does not carry down to the tower (measured: 0.02-0.07 too small); the fit over all
    stacks does (against the simulated cameras, rms 0.004 over the tower region).
    """

    coef: FloatArray  # (10,)
    rms: float

    @classmethod
    def fit(cls, node_uv_px: FloatArray, node_q: FloatArray) -> VerticalField:
        """From node image points (N, 2) [px] and their motor counts (N, 3) (column first)."""
        keys = np.round(node_q[:, 1:], 9)
        mids, slopes = [], []
        for key in np.unique(keys, axis=0):
            idx = np.where((keys == key).all(axis=1))[0]
            idx = idx[np.argsort(node_q[idx, 0])]
            for a, b in itertools.pairwise(idx):
                d = node_uv_px[b] - node_uv_px[a]
                if abs(d[1]) > 1.0:
                    mids.append(0.5 * (node_uv_px[a] + node_uv_px[b]))
                    slopes.append(d[0] / d[1])
        if len(slopes) < 20:
            raise GeometryError(f"{len(slopes)} vertical node pairs measured: too few to fit the verticals' images")
        A = _cubic(np.array(mids))
        coef, *_ = np.linalg.lstsq(A, np.array(slopes), rcond=None)
        return cls(coef, float(np.sqrt(np.mean((A @ coef - np.array(slopes)) ** 2))))

    def slope(self, uv_px: FloatArray) -> float:
        return float((_cubic(np.atleast_2d(uv_px)) @ self.coef)[0])

    def u_at(self, uv_px: FloatArray, v_px: float, steps: int = 4) -> float:
        """u [px] at row `v_px` of the vertical's image through `uv_px` (midpoint-rule integration)."""
        u, v = float(uv_px[0]), float(uv_px[1])
        dv = (float(v_px) - v) / steps
        for _ in range(steps):
            um = u + 0.5 * dv * self.slope(np.array([u, v]))
            u += dv * self.slope(np.array([um, v + 0.5 * dv]))
            v += dv
        return u


@dataclass(frozen=True, eq=False)
class HeadingField:
    """Where one camera images horizontal lines of each wrist heading: the image direction, at image point p,
    of a horizontal line of heading psi (the wrist's, in its motor terms) is ``M(p) (cos psi, sin psi)``.

    For a pinhole camera M(p) is exact and affine in p (the image of a direction runs from p to its vanishing
    point, whatever the depth); the lens' distortion multiplies it by its own Jacobian. Fitted (`fit`) to the
    LED line seen at every node of the measured grid at several wrist headings (`measure_network`): at each
    node, where the end point stays put while the wrist turns, the sightings give M there up to its scale,
    ``n(theta) . M h(psi) = 0`` (SVD, each row weighted by the LED spots' separation, the angle's precision),
    taken of unit norm and one sign; each of its four entries is then a cubic in (u, v) over the nodes (a
    single fit of M's polynomials to all sightings at once is not posed: M times any polynomial fits as
    well, and the noise picks one that passes through zero). `rms_rad`: the sightings' residual angle.
    Measured against the projected truth: within 0.1 deg (median), 0.3 deg (90 %), 0.6 deg (99 %), from
    sightings of 0.3 px analytic noise.
    """

    coef: FloatArray  # (10, 2, 2)
    rms_rad: float

    @classmethod
    def fit(cls, uv_px: FloatArray, angle_rad: FloatArray, heading_rad: FloatArray, sep_px: FloatArray,
            node: FloatArray) -> HeadingField:
        """From sightings: the LED line's middle (N, 2) [px], its image angle (N,) [rad], the wrist heading
        (N,) [rad], the spots' separation (N,) [px] and the node (pose) each was seen at (N,) (at least 3
        headings a node)."""
        n = np.column_stack([-np.sin(angle_rad), np.cos(angle_rad)])
        h = np.column_stack([np.cos(heading_rad), np.sin(heading_rad)])
        rows = (n[:, :, None] * h[:, None, :]).reshape(len(n), 4) * np.asarray(sep_px)[:, None]
        ms, ps = [], []
        for k in np.unique(node):
            idx = np.nonzero(node == k)[0]
            if len(idx) >= 3:
                ms.append(np.linalg.svd(rows[idx])[2][-1])
                ps.append(uv_px[idx].mean(axis=0))
        if len(ms) < 20:
            raise GeometryError(f"the LED line seen at {len(ms)} nodes at 3 headings or more: too few for a heading field")
        m = np.array(ms)
        m *= np.where(m @ m[len(m) // 2] < 0.0, -1.0, 1.0)[:, None]  # one sign (M and -M are the same directions)
        coef, *_ = np.linalg.lstsq(_cubic(np.array(ps)), m, rcond=None)
        coef = coef.reshape(10, 2, 2)
        d = np.einsum("nk,kab,nb->na", _cubic(uv_px), coef, h)
        res = wrap_line_angle(np.arctan2(d[:, 1], d[:, 0]) - angle_rad)
        return cls(coef, float(np.sqrt(np.mean(np.square(res)))))

    def _m(self, uv_px: FloatArray) -> FloatArray:
        return np.einsum("k,kab->ab", _cubic(np.atleast_2d(np.asarray(uv_px, dtype=np.float64)))[0], self.coef)

    def angle_at(self, uv_px: FloatArray, heading_rad: float) -> float:
        """Image angle [rad] at `uv_px` of a horizontal line of wrist heading `heading_rad`."""
        d = self._m(uv_px) @ np.array([math.cos(heading_rad), math.sin(heading_rad)])
        return float(wrap_line_angle(math.atan2(d[1], d[0])))

    def heading(self, uv_px: FloatArray, angle_rad: float) -> float:
        """The wrist heading [rad] (modulo pi) whose horizontal lines run at image angle `angle_rad` at `uv_px`."""
        w = self._m(uv_px).T @ np.array([-math.sin(angle_rad), math.cos(angle_rad)])
        return float(wrap_line_angle(math.atan2(w[0], -w[1])))

    def gain(self, uv_px: FloatArray, heading_rad: float, step_rad: float = 1e-3) -> float:
        """How fast the image angle at `uv_px` turns with the heading there [-]."""
        return float(wrap_line_angle(self.angle_at(uv_px, heading_rad + step_rad)
                                     - self.angle_at(uv_px, heading_rad - step_rad))) / (2 * step_rad)


@dataclass(frozen=True, eq=False)
class TowerNetwork:
    """The gripper arm's network (3 visual coordinates), its `TableMap`, each camera's `VerticalField` and
    `HeadingField`."""

    network: JacobianNetwork
    table_map: TableMap
    measure_s: float
    vertical: tuple[VerticalField, VerticalField]
    heading: tuple[HeadingField, HeadingField]


def measure_network(seed: int = 0, grid: GridSpec | None = None) -> TowerNetwork:
    """Measure the gripper arm's grid once (block-free cell, analytic mode, 4 visual coordinates kept)."""
    t0 = time.perf_counter()
    grid = GridSpec() if grid is None else grid
    with Workcell(urdf_path=str(GRIPPER_URDF), n_visual=4) as cell:
        m = measure_grid(cell, grid, "analytic", rng=np.random.default_rng([seed, 40]), on_missing="drop",
                         progress=False)
        s4 = m.samples
        heading, table_pairs = _measure_headings(cell, s4, np.random.default_rng([seed, 43]))
    s3 = GridSamples(s4.node_c_px @ _S3.T, s4.node_q, s4.probe_c_px @ _S3.T, s4.probe_q, grid_index=s4.grid_index)
    net = JacobianNetwork.fit(s3, method="factor_graph")
    if len(table_pairs) < 12:
        raise GeometryError(f"the end point seen by both cameras at {len(table_pairs)} of the lowest poses: too few "
                            "to map the table from one image to the other")
    tmap = TableMap.fit(table_pairs[:, :2], table_pairs[:, 2:])
    vertical = (VerticalField.fit(s4.node_c_px[:, :2], s4.node_q), VerticalField.fit(s4.node_c_px[:, 2:], s4.node_q))
    return TowerNetwork(net, tmap, time.perf_counter() - t0, vertical, heading)


def _measure_headings(cell: Workcell, s4: GridSamples, rng: np.random.Generator
                      ) -> tuple[tuple[HeadingField, HeadingField], FloatArray]:
    """The LED line seen (analytic mode) at every node, and below the lowest layer (`_FIELD_BELOW_M`, where
    the blocks' edges lie), at each of `_FIELD_HEADINGS_RAD`: each camera's `HeadingField`; and the end point's
    image pairs (M, 4) (u_l, v_l, u_r, v_r) [px] at the lowest of those poses, seen by both cameras (the
    heading's mean: the end point stays while the wrist turns), nearest the blocks' centres' height."""
    low = s4.grid_index[:, 2] == s4.grid_index[:, 2].min()
    qs = [s4.node_q] + [s4.node_q[low] - np.array([dz, 0.0, 0.0]) for dz in _FIELD_BELOW_M]
    lowest = len(qs[0]) + (len(qs) - 2) * int(low.sum())  # the first pose of the lowest layer
    sights: list[list[tuple]] = [[], []]
    pairs = []
    yaw = cell.gripper_yaw_rad
    for k, q in enumerate(np.concatenate(qs)):
        both = []
        for psi in _FIELD_HEADINGS_RAD:
            cell.gripper_yaw_rad = float(psi)
            try:
                cell.move(q, rng)
            except GeometryError:
                continue
            dets = cell.observe("analytic", rng).detections
            for i, d in enumerate(dets):
                if d.visible:
                    sep = float(np.linalg.norm(np.diff(d.spots_uv_px, axis=0)))
                    sights[i].append((*d.uv_px, d.angle_rad, psi, sep, k))
            if k >= lowest and all(d.visible for d in dets):
                both.append(np.concatenate([dets[0].uv_px, dets[1].uv_px]))
        if both:
            pairs.append(np.mean(both, axis=0))
    cell.gripper_yaw_rad = yaw
    fields = []
    for i in (0, 1):
        a = np.array(sights[i]).reshape(-1, 6)
        fields.append(HeadingField.fit(a[:, :2], a[:, 2], a[:, 3], a[:, 4], a[:, 5]))
    return (fields[0], fields[1]), np.array(pairs).reshape(-1, 4)
