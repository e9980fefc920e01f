"""What the tower task measures once, before any block: the arm's network and the image maps.

`measure_network` measures the gripper arm's grid in a block-free cell (the paper's 5 x 17 x 8
grid, analytic LED detection, fitted by the factor graph). The same measurement, kept per
camera, gives the image maps the task uses in place of any camera calibration:

- `TableMap`: a point's left-image position -> its right-image position on the grid's lowest
  layer (a quadratic fit through the lowest nodes' image pairs); it pairs each block's blobs.
- `VerticalField`: where each camera images a vertical line (a cubic fit of du/dv).
- `VanishingPoint`: where the images of one horizontal direction meet (the LED line seen at
  several column heights), and `line_turn`, how such a line's image turns between two points.
"""

from __future__ import annotations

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

__all__ = ["TableMap", "TowerNetwork", "VanishingPoint", "VerticalField", "line_turn", "measure_network"]

_S3 = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]])  # (u_l, v_l, u_r, v_r) -> (u_l, u_r, mean v)


@dataclass(frozen=True, eq=False)
class VanishingPoint:
    """Where the images of one horizontal direction meet (homogeneous, in coordinates centred at `origin`
    and divided by `scale`): the LED line seen at several column heights, a fixed wrist."""

    h: FloatArray
    origin: FloatArray
    scale: float

    @classmethod
    def fit(cls, uv_px: FloatArray, angle_rad: FloatArray) -> VanishingPoint:
        m = uv_px.mean(axis=0)
        x = (uv_px - m) / 100.0
        s, c = np.sin(angle_rad), np.cos(angle_rad)
        lines = np.column_stack([s, -c, c * x[:, 1] - s * x[:, 0]])  # n . (p - x) = 0, n = (sin, -cos)
        return cls(np.linalg.svd(lines)[2][-1], m, 100.0)

    def angle_at(self, uv_px: FloatArray) -> float:
        """Image angle [rad] of the direction's line through `uv_px`."""
        x = (np.asarray(uv_px) - self.origin) / self.scale
        d = self.h[:2] - self.h[2] * x
        return float(wrap_line_angle(math.atan2(d[1], d[0])))


def line_turn(vp: VanishingPoint, from_uv: FloatArray, to_uv: FloatArray) -> float:
    """How much the image of a line of the vanishing point's direction turns from one point to another [rad]."""
    return float(wrap_line_angle(vp.angle_at(to_uv) - vp.angle_at(from_uv)))


def _quad(uv: FloatArray) -> FloatArray:
    u, v = uv[:, 0] / 640.0, uv[:, 1] / 480.0
    return np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])


@dataclass(frozen=True, eq=False)
class TableMap:
    """Left-image point -> right-image point on the grid's lowest layer (quadratic fit, module docstring)."""

    coef: FloatArray  # (6, 2)
    rms_px: float

    @classmethod
    def fit(cls, uv_left: FloatArray, uv_right: FloatArray) -> TableMap:
        A = _quad(uv_left)
        coef, *_ = np.linalg.lstsq(A, uv_right, rcond=None)
        rms = float(np.sqrt(np.mean((A @ coef - uv_right) ** 2)))
        return cls(coef, rms)

    def __call__(self, uv_left: FloatArray) -> FloatArray:
        return _quad(np.atleast_2d(uv_left)) @ self.coef


def _cubic(uv: FloatArray) -> FloatArray:
    u, v = (uv[:, 0] - 320.0) / 320.0, (uv[:, 1] - 240.0) / 240.0
    return np.column_stack([u**i * v**j for i in range(4) for j in range(4 - i)])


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
            for a, b in zip(idx[:-1], idx[1:]):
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
class TowerNetwork:
    """The gripper arm's network (3 visual coordinates), its `TableMap` and each camera's `VerticalField`."""

    network: JacobianNetwork
    table_map: TableMap
    measure_s: float
    vertical: tuple[VerticalField, VerticalField]


def measure_network(seed: int = 0, grid: GridSpec | None = None) -> TowerNetwork:
    """Measure the gripper arm's grid once (block-free cell, analytic mode, 4 visual coordinates kept)."""
    t0 = time.perf_counter()
    grid = GridSpec() if grid is None else grid
    with Workcell(urdf_path=str(GRIPPER_URDF), n_visual=4) as cell:
        m = measure_grid(cell, grid, "analytic", rng=np.random.default_rng([seed, 40]), on_missing="drop",
                         progress=False)
    s4 = m.samples
    s3 = GridSamples(s4.node_c_px @ _S3.T, s4.node_q, s4.probe_c_px @ _S3.T, s4.probe_q, grid_index=s4.grid_index)
    net = JacobianNetwork.fit(s3, method="factor_graph")
    low = s4.grid_index[:, 2] == s4.grid_index[:, 2].min()
    tmap = TableMap.fit(s4.node_c_px[low, :2], s4.node_c_px[low, 2:])
    vertical = (VerticalField.fit(s4.node_c_px[:, :2], s4.node_q), VerticalField.fit(s4.node_c_px[:, 2:], s4.node_q))
    return TowerNetwork(net, tmap, time.perf_counter() - t0, vertical)
