"""Where the experiments put the arm and the cameras: box centres, zones, bumped cameras, bump points.

Everything here is set-up geometry in the world frame [m]; the network never sees it.
`seen_at` is the operator showing a target: what the cameras see with the end point exactly
at a point (the true inverse kinematics places the simulated arm, never the network).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estim import Camera
from estim.errors import InvalidInputError
from estim.typing import FloatArray, NDArray
from sim.workcell import GridSpec, Workcell

__all__ = ["box_centres", "bump_points", "bumped_cameras", "central_half", "renamed", "seen_at"]


def box_centres(grid: GridSpec) -> FloatArray:
    """Centres (M, 3) [m] of the cells between 8 neighbouring nodes: (nx-1)(ny-1)(nz-1) points, C order."""
    shape = np.array(grid.shape) - 1
    if (shape < 1).any():
        raise InvalidInputError(f"the grid {grid.shape} has no box (need >= 2 nodes per axis)")
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(-1, 3)
    return np.asarray(grid.origin_world) + grid.spacing_m * (idx + 0.5)


def central_half(points_world: FloatArray, grid: GridSpec) -> NDArray[np.bool_]:
    """Zone 1 of Table II: the half of the points nearest the grid's centre in normalised Chebyshev distance.

    ``d = max_a |p_a - centre_a| / half_extent_a`` (a parallelepiped of the grid's
    proportions), ties broken by the normalised Euclidean distance; the first
    ``M // 2`` points are zone 1.
    """
    lo = np.asarray(grid.origin_world)
    half = 0.5 * grid.spacing_m * (np.array(grid.shape) - 1)
    rel = (points_world - (lo + half)) / half
    order = np.lexsort((np.linalg.norm(rel, axis=1), np.abs(rel).max(axis=1)))
    central = np.zeros(points_world.shape[0], dtype=bool)
    central[order[: points_world.shape[0] // 2]] = True
    return central


def bumped_cameras(cameras: tuple[Camera, Camera], yaw_deg: float, pitch_deg: float) -> tuple[Camera, Camera]:
    """The (left, right) cameras turned in place: yaw about the world z axis through the camera
    centre (left +yaw, right -yaw), then pitch about the camera's own x axis.

    ``R_world_cam' = Rz(+-yaw) R_world_cam Rx(pitch)``; position, K and distortion unchanged.
    """
    out = []
    for sign, cam in zip((1.0, -1.0), cameras):
        T = cam.T_world_cam.copy()
        T[:3, :3] = (Rotation.from_euler("z", sign * yaw_deg, degrees=True).as_matrix() @ T[:3, :3]
                     @ Rotation.from_euler("x", pitch_deg, degrees=True).as_matrix())
        out.append(Camera(cam.K, T, cam.size_px, cam.dist, cam.name))
    return out[0], out[1]


def seen_at(cell: Workcell, p_world: FloatArray) -> FloatArray:
    """What the cameras of `cell` see (noise-free) with the end point exactly at each point: (M, dv), NaN = not seen.

    The true inverse kinematics is used only to place the simulated arm (this is the
    operator showing the target), never by the network.
    """
    q = cell.geometry.inverse_kinematics(p_world, cell.gripper_yaw_rad)
    out = np.full((p_world.shape[0], cell.dim_visual), np.nan)
    for i, qi in enumerate(q):
        cell.set_joints(cell.command(qi))
        obs = cell.observe("analytic", pixel_noise=False)
        out[i] = obs.c_px
    return out


def bump_points(cell: Workcell, bumped: Workcell, grid: GridSpec, n: int, rng: np.random.Generator
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`n` random points inside the grid that both the original and the bumped cameras see;
    their bumped targets and how far the bump moved them [px]."""
    lo = np.asarray(grid.origin_world)
    hi = lo + grid.spacing_m * (np.array(grid.shape) - 1)
    pts, tgt, shift = [], [], []
    for _ in range(50):
        p = lo + (hi - lo) * rng.random((2 * n, 3))
        c_bumped = seen_at(bumped, p)
        c_orig = seen_at(cell, p)
        ok = np.isfinite(c_bumped).all(axis=1) & np.isfinite(c_orig).all(axis=1)
        pts.append(p[ok])
        tgt.append(c_bumped[ok])
        shift.append(np.linalg.norm(c_bumped[ok] - c_orig[ok], axis=1))
        if sum(len(a) for a in pts) >= n:
            break
    p, c, s = (np.concatenate(a)[:n] for a in (pts, tgt, shift))
    if p.shape[0] < n:
        raise InvalidInputError(f"only {p.shape[0]} of {n} bump points are visible in the bumped cameras")
    return p, c, s


def renamed(cameras: tuple[Camera, ...], suffix: str) -> tuple[Camera, ...]:
    """The same cameras with `suffix` added to each name (the bumped cameras' entities in a recording)."""
    return tuple(Camera(c.K, c.T_world_cam, c.size_px, c.dist, c.name + suffix) for c in cameras)
