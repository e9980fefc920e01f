"""A smooth analytic plant for tests and benchmarks of the Jacobian network.

A SCARA-like arm in the spirit of the UMI RT100 of Valencia 1996 (docs/sources.md):
a prismatic vertical axis and two revolute joints (shoulder, elbow) in the
horizontal plane. Its end point is seen by two non-aligned pinhole cameras
(`estim.Camera`, optionally distorted). Motor coordinates are

    q = (z [m], theta_shoulder [rad], theta_elbow [rad])      (dm = 3)

and the visual coordinates are either the paper's three, ``(u_left, u_right,
(v_left + v_right) / 2)`` [px] (dv = 3), or all four, ``(u_left, v_left, u_right,
v_right)`` [px] (dv = 4).

Everything here is exact and differentiable, so the true visuo-motor Jacobian
``J = dq/dc`` (motor per pixel) is known: ``J = (dc/dq)^+`` (for dv = 3 the plain
inverse). That is what the network's fitted Jacobians are compared with.

`measure_grid` reproduces the paper's measuring procedure: move (with the arm's
inverse kinematics) to the nodes of a Cartesian grid, record (c_i, q_i), then move
+-h along x, y and z and record the probes (central differences; the paper moved
15 mm one way, eq. 12). Noise: ``sigma_px`` on every pixel coordinate, and
``sigma_q`` on every recorded motor coordinate (the arm's repeatability: the
recorded joint values are not exactly the ones that put the end point where the
cameras saw it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estim.errors import GeometryError, InvalidInputError
from estim.geometry.camera import Camera
from estim.jacnet.samples import GridSamples
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array, as_points, as_positive

__all__ = ["ScaraPlant", "grid_points", "measure_grid"]

#: default grid of the paper: 5 x 17 x 8 nodes, 5 cm apart, 250 x 800 mm footprint.
PAPER_GRID_SHAPE = (5, 17, 8)
PAPER_SPACING_M = 0.05
PAPER_PROBE_M = 0.015


@dataclass(frozen=True, eq=False)
class ScaraPlant:
    """SCARA-like arm seen by two cameras; callable as the plant ``q -> c``.

    Parameters
    ----------
    cam_left, cam_right : Camera
        The two cameras (world frame, z up).
    l1_m, l2_m : float
        Upper-arm and forearm lengths [m].
    base_world : array, shape (3,)
        Shoulder axis position in world [m]; the prismatic axis adds ``q[0]`` to z.
    n_visual : {3, 4}
        3: ``(u_left, u_right, mean v)``; 4: ``(u_left, v_left, u_right, v_right)``.
    elbow_sign : {+1, -1}
        Which inverse-kinematics branch `inverse_kinematics` returns.
    margin_px : float
        A point closer than this to an image edge counts as not visible (NaN).
    """

    cam_left: Camera
    cam_right: Camera
    l1_m: float = 0.35
    l2_m: float = 0.35
    base_world: FloatArray = field(default_factory=lambda: np.zeros(3))
    n_visual: int = 3
    elbow_sign: int = 1
    margin_px: float = 0.0
    _S: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("cam_left", "cam_right"):
            if not isinstance(getattr(self, name), Camera):
                raise InvalidInputError(f"{name} must be an estim.Camera, got {type(getattr(self, name)).__name__}")
        object.__setattr__(self, "l1_m", as_positive(self.l1_m, "l1_m"))
        object.__setattr__(self, "l2_m", as_positive(self.l2_m, "l2_m"))
        base = as_float_array(self.base_world, "base_world", (3,)).copy()
        base.setflags(write=False)
        object.__setattr__(self, "base_world", base)
        if self.n_visual not in (3, 4):
            raise InvalidInputError(f"n_visual must be 3 or 4, got {self.n_visual!r}")
        if self.elbow_sign not in (1, -1):
            raise InvalidInputError(f"elbow_sign must be +1 or -1, got {self.elbow_sign!r}")
        # c = S @ (u_l, v_l, u_r, v_r): the visual coordinates as a linear selection.
        if self.n_visual == 3:
            S = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]])
        else:
            S = np.eye(4)
        S.setflags(write=False)
        object.__setattr__(self, "_S", S)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def default(
        cls,
        n_visual: int = 3,
        scale: float = 1.0,
        dist_left: ArrayLike | None = None,
        dist_right: ArrayLike | None = None,
    ) -> ScaraPlant:
        """The reference set-up used by the tests and the benchmark.

        Arm of 2 x 0.35 m; the paper's workspace (`default_grid_origin`, 5 x 17 x 8
        nodes at 5 cm) lies at x in [0.25, 0.45] m, y in [-0.4, 0.4] m, z in
        [0, 0.35] m. Two 640 x 480 cameras (f = 500 px) about 1.4 m away, at
        different heights and azimuths (non-aligned). About 3 mm per pixel.
        `scale` multiplies every length (arm, cameras, workspace): the images do
        not change, so a grid of twice the size is seen exactly like the original.
        """
        s = as_positive(scale, "scale")
        K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
        target = s * np.array([0.35, 0.0, 0.175])
        left = Camera.look_at(K, s * np.array([1.55, -0.75, 0.95]), target, (640, 480), dist=dist_left, name="left")
        right = Camera.look_at(K, s * np.array([1.45, 0.8, 1.1]), target, (640, 480), dist=dist_right, name="right")
        return cls(left, right, l1_m=0.35 * s, l2_m=0.35 * s, n_visual=n_visual)

    # ------------------------------------------------------------------ dimensions
    @property
    def dim_visual(self) -> int:
        """dv, the number of visual coordinates."""
        return self.n_visual

    @property
    def dim_motor(self) -> int:
        """dm = 3 (z, shoulder, elbow)."""
        return 3

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, q: ArrayLike) -> FloatArray:
        """End point in world [m] for motor coordinates ``q = (z [m], th1 [rad], th2 [rad])``.

        Parameters
        ----------
        q : array, shape (N, 3) or (3,)

        Returns
        -------
        array, shape (N, 3) or (3,)
        """
        qq, single = as_points(q, "q", 3)
        z, t1, t2 = qq[:, 0], qq[:, 1], qq[:, 2]
        p = np.column_stack([
            self.l1_m * np.cos(t1) + self.l2_m * np.cos(t1 + t2),
            self.l1_m * np.sin(t1) + self.l2_m * np.sin(t1 + t2),
            z,
        ]) + self.base_world
        return p[0] if single else p

    def kinematic_jacobian(self, q: ArrayLike) -> FloatArray:
        """dp_world/dq, shape (N, 3, 3) (or (3, 3)) [m per motor unit]."""
        qq, single = as_points(q, "q", 3)
        t1, t12 = qq[:, 1], qq[:, 1] + qq[:, 2]
        n = qq.shape[0]
        Jk = np.zeros((n, 3, 3))
        Jk[:, 0, 1] = -self.l1_m * np.sin(t1) - self.l2_m * np.sin(t12)
        Jk[:, 0, 2] = -self.l2_m * np.sin(t12)
        Jk[:, 1, 1] = self.l1_m * np.cos(t1) + self.l2_m * np.cos(t12)
        Jk[:, 1, 2] = self.l2_m * np.cos(t12)
        Jk[:, 2, 0] = 1.0
        return Jk[0] if single else Jk

    def inverse_kinematics(self, p_world: ArrayLike) -> FloatArray:
        """Motor coordinates (N, 3) reaching world points (N, 3) [m] (analytic, branch `elbow_sign`).

        Raises
        ------
        GeometryError
            If a point is out of the arm's reach.
        """
        pts, single = as_points(p_world, "p_world", 3)
        d = pts - self.base_world
        r2 = d[:, 0] ** 2 + d[:, 1] ** 2
        cos2 = (r2 - self.l1_m**2 - self.l2_m**2) / (2.0 * self.l1_m * self.l2_m)
        if np.any(np.abs(cos2) > 1.0):
            bad = int(np.argmax(np.abs(cos2) > 1.0))
            raise GeometryError(f"p_world[{bad}] = {pts[bad].tolist()} is out of the arm's reach")
        t2 = self.elbow_sign * np.arccos(cos2)
        t1 = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(self.l2_m * np.sin(t2), self.l1_m + self.l2_m * np.cos(t2))
        q = np.column_stack([d[:, 2], t1, t2])
        return q[0] if single else q

    # ------------------------------------------------------------------ vision
    def visual_from_world(self, p_world: ArrayLike) -> FloatArray:
        """Visual coordinates (N, dv) [px] of world points (N, 3) [m]; NaN rows where not visible."""
        pts, single = as_points(p_world, "p_world", 3)
        uv_l = self.cam_left.project(pts)
        uv_r = self.cam_right.project(pts)
        seen = self.cam_left.in_image(uv_l, self.margin_px) & self.cam_right.in_image(uv_r, self.margin_px)
        c = np.concatenate([uv_l, uv_r], axis=1) @ self._S.T
        c[~seen] = np.nan
        return c[0] if single else c

    def visual(self, q: ArrayLike) -> FloatArray:
        """The plant's map ``q -> c``: visual coordinates (N, dv) [px] for motor (N, 3); NaN = not visible."""
        qq, single = as_points(q, "q", 3)
        c = self.visual_from_world(self.forward_kinematics(qq))
        return c[0] if single else c

    def __call__(self, q: ArrayLike) -> FloatArray:
        """The plant as `position` calls it: one motor vector (3,) -> visual (dv,) [px]."""
        return self.visual(q)

    def visual_jacobian(self, q: ArrayLike) -> FloatArray:
        """dc/dq, shape (N, dv, 3) (or (dv, 3)) [px per motor unit], analytic."""
        qq, single = as_points(q, "q", 3)
        p = self.forward_kinematics(qq)
        duv = np.concatenate([self.cam_left.project_jacobian(p), self.cam_right.project_jacobian(p)], axis=1)
        Jv = self._S @ duv @ self.kinematic_jacobian(qq)
        return Jv[0] if single else Jv

    def true_jacobian(self, q: ArrayLike) -> FloatArray:
        """The exact network Jacobian ``J = dq/dc = (dc/dq)^+`` (N, 3, dv) [motor unit per px].

        Equals the paper's ``J = J_q^-1 J_c^+`` (docs/sources.md).
        """
        qq, single = as_points(q, "q", 3)
        J = np.linalg.pinv(self.visual_jacobian(qq))
        return J[0] if single else J

    def motor_from_visual(self, c_px: ArrayLike, q_guess: ArrayLike, iterations: int = 20) -> FloatArray:
        """The plant's inverse map ``c -> q`` by Gauss-Newton from `q_guess` (N, 3).

        For dv = 4 this is the least-squares motor point. Used by tests to
        differentiate the inverse map numerically.
        """
        c, single = as_points(c_px, "c_px", self.n_visual)
        q, _ = as_points(q_guess, "q_guess", 3)
        q = np.broadcast_to(q, (c.shape[0], 3)).copy()
        for _ in range(iterations):
            r = c - self.visual(q)
            if np.isnan(r).any():
                raise GeometryError("motor_from_visual: an iterate left the cameras' images")
            q = q + np.einsum("nij,nj->ni", self.true_jacobian(q), r)
        return q[0] if single else q


def grid_points(
    shape: tuple[int, int, int] = PAPER_GRID_SHAPE,
    spacing_m: float = PAPER_SPACING_M,
    origin_world: ArrayLike = (0.25, -0.4, 0.0),
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Nodes of a Cartesian grid, in C order over (ix, iy, iz) (iz varies fastest).

    Parameters
    ----------
    shape : (nx, ny, nz)
        Nodes along x, y and z.
    spacing_m : float
        Distance between neighbouring nodes [m].
    origin_world : array, shape (3,)
        Position of node (0, 0, 0) [m].

    Returns
    -------
    p_world : array, shape (nx*ny*nz, 3)
        Node positions [m].
    grid_index : int array, shape (nx*ny*nz, 3)
        Their integer grid coordinates (ix, iy, iz).
    """
    try:
        nx, ny, nz = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise InvalidInputError(f"shape must be three integers, got {shape!r}") from None
    if min(nx, ny, nz) < 1:
        raise InvalidInputError(f"shape must be three positive integers, got {shape!r}")
    h = as_positive(spacing_m, "spacing_m")
    o = as_float_array(origin_world, "origin_world", (3,))
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), axis=-1).reshape(-1, 3)
    return o + h * idx, idx.astype(np.int64)


def measure_grid(
    plant: ScaraPlant,
    shape: tuple[int, int, int] = PAPER_GRID_SHAPE,
    spacing_m: float = PAPER_SPACING_M,
    origin_world: ArrayLike = (0.25, -0.4, 0.0),
    probe_m: float = PAPER_PROBE_M,
    *,
    central: bool = True,
    sigma_px: float = 0.0,
    sigma_q: float | ArrayLike = 0.0,
    rng: np.random.Generator | None = None,
) -> GridSamples:
    """Measure a grid of nodes and probes on the analytic plant, as the paper did.

    Parameters
    ----------
    plant : ScaraPlant
    shape, spacing_m, origin_world
        The Cartesian grid (see `grid_points`); defaults are the paper's 680 nodes.
    probe_m : float
        Probe displacement h [m] along x, y and z (paper: 15 mm).
    central : bool
        True: 6 probes at +-h (central differences, O(h^2)); False: 3 probes at +h
        (the paper's forward differences, O(h)).
    sigma_px : float
        Standard deviation of the pixel noise on every visual coordinate [px].
    sigma_q : float or array, shape (3,)
        Standard deviation of the recorded motor coordinates [motor units]
        (repeatability).
    rng : numpy.random.Generator
        Required when any noise is nonzero.

    Returns
    -------
    GridSamples
        With ``grid_index`` set. Noise-free node motor values are
        ``plant.inverse_kinematics(grid_points(...)[0])``.
    """
    h = as_positive(probe_m, "probe_m")
    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise InvalidInputError(f"sigma_px must be finite and >= 0, got {sigma_px!r}")
    sq = np.broadcast_to(np.asarray(sigma_q, dtype=np.float64), (3,))
    if not (np.all(np.isfinite(sq)) and np.all(sq >= 0)):
        raise InvalidInputError(f"sigma_q must be finite and >= 0, got {sigma_q!r}")
    noisy = sigma_px > 0 or np.any(sq > 0)
    if noisy and not isinstance(rng, np.random.Generator):
        raise InvalidInputError("rng must be a numpy.random.Generator when sigma_px or sigma_q is nonzero")
    p_nodes, grid_index = grid_points(shape, spacing_m, origin_world)
    steps = np.vstack([h * np.eye(3), -h * np.eye(3)]) if central else h * np.eye(3)
    n, k = p_nodes.shape[0], steps.shape[0]
    p_all = np.concatenate([p_nodes[:, None, :], p_nodes[:, None, :] + steps[None]], axis=1).reshape(-1, 3)
    q_all = plant.inverse_kinematics(p_all)
    c_all = plant.visual_from_world(p_all)
    if np.isnan(c_all).any():
        bad = int(np.argmax(np.isnan(c_all).any(axis=1)))
        raise GeometryError(f"grid point {p_all[bad].tolist()} [m] is not visible in both cameras")
    if noisy:
        c_all = c_all + sigma_px * rng.standard_normal(c_all.shape)
        q_all = q_all + sq * rng.standard_normal(q_all.shape)
    c_all = c_all.reshape(n, k + 1, plant.n_visual)
    q_all = q_all.reshape(n, k + 1, 3)
    return GridSamples(c_all[:, 0], q_all[:, 0], c_all[:, 1:], q_all[:, 1:], grid_index=grid_index)
