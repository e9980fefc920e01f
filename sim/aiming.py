"""Aim a camera so that a set of points stays inside its image with the widest margin.

The thesis placed its cameras by "orientating them and adjusting the focal
length" until both saw the whole trajectory (Lund 2002, section 2.2), but the
orientations it prints (eq. 4.10-4.11) do not keep the throw inside camera 3's
image under any axis convention we tried (docs/sources.md, Lund 2002). We keep the
printed positions and intrinsics and choose the orientation here instead: the
look-at target that maximises the smallest distance from the ball's image disc
to the image border over all samples. The result is written into the scenario
file once; tests/sim/test_scenarios.py proves the margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from estim import Camera
from estim.typing import ArrayLike, FloatArray


def disc_margin_px(cam: Camera, p_world: FloatArray, radius_m: float) -> FloatArray:
    """Distance [px] from each ball disc's edge to the nearest image border.

    The disc radius is approximated by f r / Z. Negative means the disc is cut
    by the border; -inf for points behind the camera.
    """
    uv = cam.project(p_world)
    z = cam.depth(p_world)
    radius_px = max(cam.K[0, 0], cam.K[1, 1]) * radius_m / np.where(z > 0, z, np.nan)
    w, h = cam.size_px
    to_border = np.minimum.reduce([uv[:, 0] + 0.5, w - 0.5 - uv[:, 0], uv[:, 1] + 0.5, h - 0.5 - uv[:, 1]])
    margin = to_border - radius_px
    return np.where(np.isfinite(margin), margin, -np.inf)


@dataclass(frozen=True)
class Aim:
    """The result of `aim_at_points`: where to look and the margin it leaves."""

    target_world: FloatArray
    min_margin_px: float
    camera: Camera


def aim_at_points(
    K: ArrayLike,
    position_world: ArrayLike,
    p_world: ArrayLike,
    size_px: tuple[int, int],
    radius_m: float = 0.0,
    name: str = "cam",
) -> Aim:
    """Choose the look-at target that maximises the worst disc margin of `p_world`.

    The target is parametrised by yaw and pitch of the viewing direction (roll
    stays level with world up); the objective is the smallest margin, maximised
    with Nelder-Mead from the direction to the points' centroid.
    """
    c = np.asarray(position_world, dtype=float)
    pts = np.asarray(p_world, dtype=float)

    def direction(angles: FloatArray) -> FloatArray:
        yaw, pitch = angles
        return np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])

    def camera(angles: FloatArray) -> Camera:
        return Camera.look_at(K, c, c + direction(angles), size_px, name=name)

    def cost(angles: FloatArray) -> float:
        return -float(disc_margin_px(camera(angles), pts, radius_m).min())

    d0 = pts.mean(axis=0) - c
    start = np.array([np.arctan2(d0[1], d0[0]), np.arcsin(d0[2] / np.linalg.norm(d0))])
    res = minimize(cost, start, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-9, "maxiter": 4000})
    cam = camera(res.x)
    # Express the target at the points' mean depth, so that it reads as a place in the scene.
    target = c + direction(res.x) * np.linalg.norm(d0)
    return Aim(target_world=target, min_margin_px=-float(res.fun), camera=cam)
