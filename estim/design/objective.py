"""The design objective: the Cramér-Rao bound of the crossing for many candidate rigs at once.

For a rig, the Fisher information of throw i's initial state is (as in
`estim.ballistic.crlb`, for a `PixelModel` with noise sigma)

    I_i = sum_k sum_c  (dp_k/dx0)^T  J_ck^T J_ck  (dp_k/dx0) / sigma^2

over the frames k the estimate uses and the cameras c that see the ball there,
with J_ck = K_2x2 d(x/z, y/z)/dp the pinhole's projection Jacobian (no
distortion: a designed camera is an ideal one). The in-plane crossing covariance
bound is ``C_i = J_pi I_i^-1 J_pi^T`` (2, 2), J_pi the in-plane crossing Jacobian
of `DesignProblem`. A camera "sees" the ball in a frame when the ball is in front
of it and its centre inside the image; a rig that sees too few frames gets a
huge, finite bound (a vanishing prior of 1 km and 1 km/s standard deviation keeps
I_i invertible), so that an optimiser can still rank it.

The objectives, each a mean over the sampled throws:

- ``decision``: sqrt(trace C_i) [m] from the frames up to the decision time;
- ``final``: the same from every frame;
- ``margin``: the catch margin r_catch - 2.448 sqrt(lambda_max(C_i)) [m] at the
  decision (the cup radius left over by the 95 % ellipse's semi-major axis),
  maximised (`design_rig` minimises its negative).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.design.problem import DesignProblem
from estim.errors import InvalidInputError
from estim.geometry.camera import Camera
from estim.typing import FloatArray

__all__ = ["CHI2_2D_95", "OBJECTIVES", "RigGeometry", "bound_covariances", "cameras_arrays", "look_at_rotations", "objective_values",
           "rig_geometry"]

OBJECTIVES = ("decision", "final", "margin")
CHI2_2D_95 = 5.991464547107979  # chi^2 quantile, 2 degrees of freedom, 95 %
_PRIOR_INFO = np.diag([1e-6] * 3 + [1e-6] * 3)  # 1 km, 1 km/s: keeps a blind rig's information invertible


def look_at_rotations(centres_m: FloatArray, targets_m: FloatArray) -> FloatArray:
    """R_cam_world (..., 3, 3) of cameras at `centres_m` (..., 3) looking at `targets_m` (..., 3) with
    image up towards world +z (`estim.Camera.look_at`'s convention, OpenCV axes: x right, y down, z forward).
    A view straight up or down takes world +y as its image down direction, a target on the centre +x."""
    z = targets_m - centres_m
    norm = np.linalg.norm(z, axis=-1, keepdims=True)
    z = np.where(norm > 1e-9, z / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0]))
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    nx = np.linalg.norm(x, axis=-1, keepdims=True)
    x = np.where(nx > 1e-9, x / np.maximum(nx, 1e-12), np.array([1.0, 0.0, 0.0]))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-2)


@dataclass(frozen=True)
class RigGeometry:
    """Where the ball appears for P candidate rigs of N cameras, T throws and F frames.

    Attributes
    ----------
    uv_px : array, shape (P, T, F, N, 2)
        Projected ball centre [px] (meaningless where not `in_front`).
    depth_m : array, shape (P, T, F, N)
        The ball's depth along each optical axis [m].
    info_px : array, shape (P, T, F, N, 3, 3), or None
        J^T J of the projection at the ball [px^2/m^2] (zero where not in front).
    in_front : array of bool, shape (P, T, F, N)
    seen : array of bool, shape (P, T, F, N)
        In front and the centre inside the image.
    """

    uv_px: FloatArray
    depth_m: FloatArray
    info_px: FloatArray | None
    in_front: np.ndarray
    seen: np.ndarray


def rig_geometry(problem: DesignProblem, R_cam_world: FloatArray, centres_m: FloatArray, *,
                 with_info: bool = True) -> RigGeometry:
    """The ball's image in each candidate rig: R_cam_world (P, N, 3, 3), centres_m (P, N, 3); without
    `with_info` only where it appears (``info_px`` is then None: enough for the margins)."""
    d = problem.p_world[None, :, :, None, :] - centres_m[:, None, None, :, :]          # (P, T, F, N, 3)
    pc = np.einsum("pnij,ptfnj->ptfni", R_cam_world, d)
    z = pc[..., 2]
    in_front = z > 1e-6
    zs = np.where(in_front, z, 1.0)
    xn, yn = pc[..., 0] / zs, pc[..., 1] / zs
    K = np.array([c.K for c in problem.intrinsics])                                     # (N, 3, 3)
    u = K[:, 0, 0] * xn + K[:, 0, 1] * yn + K[:, 0, 2]
    v = K[:, 1, 1] * yn + K[:, 1, 2]
    size = np.array([c.size_px for c in problem.intrinsics], dtype=float)              # (N, 2)
    seen = in_front & (u >= -0.5) & (u <= size[:, 0] - 0.5) & (v >= -0.5) & (v <= size[:, 1] - 0.5)
    if not with_info:
        return RigGeometry(np.stack([u, v], axis=-1), z, None, in_front, seen)
    R = R_cam_world[:, None, None]                                                       # (P, 1, 1, N, 3, 3)
    # d(x/z, y/z)/dp = [R_0 - (x/z) R_2, R_1 - (y/z) R_2] / z ; J = K_2x2 that
    b0 = (R[..., 0, :] - xn[..., None] * R[..., 2, :]) / zs[..., None]
    b1 = (R[..., 1, :] - yn[..., None] * R[..., 2, :]) / zs[..., None]
    j0 = K[:, 0, 0, None] * b0 + K[:, 0, 1, None] * b1
    j1 = K[:, 1, 1, None] * b1
    info = j0[..., :, None] * j0[..., None, :] + j1[..., :, None] * j1[..., None, :]
    info = np.where(in_front[..., None, None], info, 0.0)
    return RigGeometry(np.stack([u, v], axis=-1), z, info, in_front, seen)


def bound_covariances(problem: DesignProblem, geometry: RigGeometry, frames: np.ndarray) -> FloatArray:
    """In-plane crossing bounds C (P, T, 2, 2) [m^2] from the frames `frames` (T, F) of bool."""
    A = (geometry.info_px * geometry.seen[..., None, None]).sum(axis=3)               # (P, T, F, 3, 3)
    A = A * frames[None, :, :, None, None] / problem.sigma_px ** 2
    info = np.einsum("tfai,ptfab,tfbj->ptij", problem.dp_dx0, A, problem.dp_dx0, optimize=True) + _PRIOR_INFO
    Jp = problem.crossing_jacobian_in_plane                                              # (T, 2, 6)
    X = np.linalg.solve(info, np.broadcast_to(np.swapaxes(Jp, -1, -2), info.shape[:2] + (6, 2)))
    C = Jp[None] @ X
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def objective_values(problem: DesignProblem, geometry: RigGeometry, objective: str,
                     catch_radius_m: float | None = None) -> FloatArray:
    """The objective (P,) of each candidate rig: a mean over the throws (module docstring); for
    ``margin`` its negative, so that smaller is better for every objective."""
    if objective not in OBJECTIVES:
        raise InvalidInputError(f"objective must be one of {', '.join(OBJECTIVES)}; got {objective!r}")
    if objective == "final":
        frames = np.ones_like(problem.decision_frames)
    else:
        frames = problem.decision_frames
    C = bound_covariances(problem, geometry, frames)
    if objective == "margin":
        if catch_radius_m is None:
            raise InvalidInputError("the margin objective needs catch_radius_m (the cup's radius less the ball's)")
        lam = np.linalg.eigvalsh(C)[..., -1]
        margin = catch_radius_m - np.sqrt(CHI2_2D_95 * np.clip(lam, 0.0, None))
        return -margin.mean(axis=1)
    return np.sqrt(np.clip(np.trace(C, axis1=-2, axis2=-1), 0.0, None)).mean(axis=1)


def cameras_arrays(cameras: Sequence[Camera]) -> tuple[FloatArray, FloatArray]:
    """R_cam_world (1, N, 3, 3) and centres (1, N, 3) [m] of a rig's cameras (one candidate)."""
    R = np.array([c.T_world_cam[:3, :3].T for c in cameras])
    centres = np.array([c.T_world_cam[:3, 3] for c in cameras])
    return R[None], centres[None]
