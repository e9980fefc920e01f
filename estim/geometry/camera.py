"""Pinhole cameras in OpenCV conventions, with optional Brown-Conrady distortion.

Frames (docs/conventions.md): world is right-handed with z up; the camera frame
has x right, y down, z forward. ``T_world_cam`` maps camera points to world:
``p_world = T_world_cam @ p_cam``. Pixels have their origin at the top-left
pixel's centre, u right, v down.

The projection of a world point (thesis eq. 3.6, H = K [R | t])::

    p_cam = R_cam_world (p_world - c_world)
    (x, y) = (X/Z, Y/Z)              normalised
    (x_d, y_d) = distort(x, y)       Brown-Conrady, skipped when dist is None
    (u, v) = (fx x_d + s y_d + cx, fy y_d + cy)

One idea in one module: the calibrated pinhole camera, its conversions to and
from OpenCV's conventions (`Camera.from_opencv`, `rotation_from_rvec`,
`opencv_dist5`), and rigs of such cameras.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from estim.errors import ConvergenceError, GeometryError, InvalidInputError
from estim.geometry import distortion
from estim.typing import ArrayLike, BoolArray, FloatArray
from estim.validation import as_float, as_float_array, as_int, as_points, readonly_copy, to_float

# OpenGL camera axes (x right, y up, looking along -z) to OpenCV axes
# (x right, y down, looking along +z): R_cv = R_gl @ diag(1, -1, -1).
_GL_TO_CV = np.diag([1.0, -1.0, -1.0])

# The name of a camera made without one: a `Rig` renames such cameras ``cam0``,
# ``cam1``, ... by their index, so unnamed cameras can form a rig.
DEFAULT_CAMERA_NAME = "cam"


def _named(cams: tuple[Camera, ...]) -> tuple[Camera, ...]:
    """The cameras with every unnamed one called ``cam<i>`` by its index, or, when a named camera
    of the rig already has that name, the next ``cam<j>`` no camera has."""
    taken = {cam.name for cam in cams if cam.name != DEFAULT_CAMERA_NAME}
    out = []
    for i, cam in enumerate(cams):
        if cam.name == DEFAULT_CAMERA_NAME:
            j = i
            while f"cam{j}" in taken:
                j += 1
            taken.add(f"cam{j}")
            cam = Camera(cam.K, cam.T_world_cam, cam.size_px, cam.dist, f"cam{j}")
        out.append(cam)
    return tuple(out)

# How far from orthonormal a printed rotation may be for `Camera.from_opengl_pose`
# to replace it by the nearest rotation: max |R^T R - I| (the thesis's eq. 4.10,
# printed to 4 decimals, is orthonormal to ~1e-4).
OPENGL_POSE_ORTHONORMAL_TOL = 1e-3


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera.

    Parameters
    ----------
    K : array, shape (3, 3)
        Intrinsic matrix [px]: ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
    T_world_cam : array, shape (4, 4)
        Pose of the camera in world (camera-to-world rigid transform) [m].
    size_px : (int, int)
        Image (width, height) [px].
    dist : array, shape (5,), optional
        OpenCV distortion coefficients (k1, k2, p1, p2, k3); None for none.
    name : str
        A label used in logs, recordings and files (e.g. ``"cam2"``): non-empty text
        without control characters (else `InvalidInputError`). Left at
        `DEFAULT_CAMERA_NAME` (``"cam"``), the camera is unnamed: a `Rig` names it
        ``cam<i>`` by its index.
    """

    K: FloatArray
    T_world_cam: FloatArray
    size_px: tuple[int, int]
    dist: FloatArray | None = None
    name: str = DEFAULT_CAMERA_NAME
    _R_cam_world: FloatArray = field(init=False, repr=False)
    _c_world: FloatArray = field(init=False, repr=False)
    _r2_max: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        K = as_float_array(self.K, "K", (3, 3))
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[1, 0], 0) and np.allclose(K[2], [0, 0, 1])
                and np.allclose(K[2, :2], 0)):
            raise InvalidInputError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                                    f"got {K.tolist()}")
        T = as_float_array(self.T_world_cam, "T_world_cam", (4, 4))
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1]):
            raise InvalidInputError(f"T_world_cam's last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InvalidInputError("T_world_cam's rotation block is not a proper rotation (R^T R != I or det R < 0)")
        size = self.size_px
        if isinstance(size, (str, bytes)) or not hasattr(size, "__len__") or len(size) != 2:
            raise InvalidInputError(f"size_px must be (width, height), got {size!r}")
        w, h = (as_int(v, f"size_px[{i}]", min=1) for i, v in enumerate(size))
        if not isinstance(self.name, str):
            raise InvalidInputError(f"name must be a string, got {type(self.name).__name__} {self.name!r}")
        if not self.name.strip():
            raise InvalidInputError(f"name must be non-empty text, got {self.name!r}")
        if not self.name.isprintable():
            bad = next(c for c in self.name if not c.isprintable())
            raise InvalidInputError(f"name must not hold control characters, got {self.name!r} (holds {bad!r})")
        dist = None
        if self.dist is not None:
            dist = as_float_array(self.dist, "dist", (5,))
            dist = None if not dist.any() else readonly_copy(dist)
        object.__setattr__(self, "K", readonly_copy(K))
        object.__setattr__(self, "T_world_cam", readonly_copy(T))
        object.__setattr__(self, "size_px", (w, h))
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "_R_cam_world", readonly_copy(R.T))
        object.__setattr__(self, "_c_world", readonly_copy(T[:3, 3]))
        object.__setattr__(self, "_r2_max", float("inf") if dist is None else distortion.max_radius_sq(dist))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_opengl_pose(
        cls, K: ArrayLike, Rt: ArrayLike, size_px: tuple[int, int], dist: ArrayLike | None = None,
        name: str = DEFAULT_CAMERA_NAME,
    ) -> Camera:
        """Build from an OpenGL-style pose as printed in the thesis (eq. 4.10-4.11).

        ``Rt`` is 3x4 or 4x4; its rotation columns are the camera's axes in world
        with the camera looking along -z and y up; its last column is the camera
        position. Converted once: R_cv = R_gl diag(1, -1, -1).

        Printed poses are rounded (eq. 4.10 has 4 decimals, so its R is
        orthonormal only to ~1e-4): a rotation block with max |R^T R - I| up to
        `OPENGL_POSE_ORTHONORMAL_TOL` (1e-3) is replaced by the nearest rotation
        (the orthogonal polar factor U V^T of its SVD, which is the closest in the
        Frobenius norm); beyond that, or with det R < 0, it is refused.
        """
        Rt = to_float(Rt, "Rt")
        if Rt.shape not in ((3, 4), (4, 4)):
            raise InvalidInputError(f"Rt must have shape (3, 4) or (4, 4), got {Rt.shape}")
        if not np.isfinite(Rt).all():
            raise InvalidInputError("Rt holds NaN or inf")
        if Rt.shape == (4, 4) and not np.allclose(Rt[3], [0, 0, 0, 1]):
            raise InvalidInputError(f"Rt's last row must be [0, 0, 0, 1], got {Rt[3].tolist()}")
        R = Rt[:3, :3]
        off = float(np.abs(R.T @ R - np.eye(3)).max())
        if off > OPENGL_POSE_ORTHONORMAL_TOL or np.linalg.det(R) <= 0:
            raise InvalidInputError(
                f"Rt's rotation block is not a rotation: max |R^T R - I| = {off:.2g} (at most "
                f"{OPENGL_POSE_ORTHONORMAL_TOL:g} is rounded to the nearest rotation), det R = {np.linalg.det(R):.4g}"
            )
        U, _, Vt = np.linalg.svd(R)
        T = np.eye(4)
        T[:3, :3] = (U @ Vt) @ _GL_TO_CV
        T[:3, 3] = Rt[:3, 3]
        return cls(K, T, size_px, dist, name)

    @classmethod
    def from_opencv(
        cls,
        K: ArrayLike,
        rvec: ArrayLike,
        tvec: ArrayLike,
        size_px: tuple[int, int],
        dist: ArrayLike | None = None,
        name: str = DEFAULT_CAMERA_NAME,
    ) -> Camera:
        """Build from OpenCV's extrinsics: the world -> camera rotation vector and translation.

        ``p_cam = R(rvec) p_world + tvec`` as in ``cv2.projectPoints`` and
        ``cv2.solvePnP``; R(rvec) is Rodrigues' formula (the rotation by
        |rvec| [rad] about rvec / |rvec|), computed with scipy, not cv2. Then
        ``T_world_cam = [[R^T, -R^T tvec], [0, 1]]``.

        Parameters
        ----------
        K : array, shape (3, 3)
            Intrinsic matrix [px].
        rvec, tvec : array, shape (3,) (or (3, 1), (1, 3))
            World -> camera rotation vector [rad] and translation [m].
        size_px : (int, int)
            Image (width, height) [px].
        dist : array, optional
            OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6, ...]]): 4 or 5,
            or more when every one beyond k3 is zero (estim's model is k1..k3, p1, p2).
        name : str
            The camera's name.
        """
        R_cam_world = rotation_from_rvec(rvec, "rvec")
        t = as_float_array(np.reshape(to_float(tvec, "tvec"), -1), "tvec", (3,))
        T = np.eye(4)
        T[:3, :3] = R_cam_world.T
        T[:3, 3] = -R_cam_world.T @ t
        return cls(K, T, size_px, opencv_dist5(dist, "dist"), name)

    def to_opencv(self) -> tuple[FloatArray, FloatArray, FloatArray, tuple[int, int], FloatArray]:
        """The camera as OpenCV takes it: ``K, rvec, tvec, size_px, dist``.

        `rvec` (3,) [rad] and `tvec` (3,) [m] map world to camera
        (``p_cam = R(rvec) p_world + tvec``), `dist` is (k1, k2, p1, p2, k3)
        (zeros without distortion), so ``cv2.projectPoints(p_world, rvec, tvec, K,
        dist)`` gives `project`'s pixels. The inverse of `from_opencv`.
        """
        rvec = Rotation.from_matrix(self._R_cam_world).as_rotvec()
        tvec = -self._R_cam_world @ self._c_world
        dist = np.zeros(5) if self.dist is None else self.dist.copy()
        return self.K.copy(), rvec, tvec, self.size_px, dist

    @classmethod
    def look_at(
        cls,
        K: ArrayLike,
        position: ArrayLike,
        target: ArrayLike,
        size_px: tuple[int, int],
        up: ArrayLike = (0.0, 0.0, 1.0),
        dist: ArrayLike | None = None,
        name: str = DEFAULT_CAMERA_NAME,
    ) -> Camera:
        """A camera at `position` [m] whose optical axis points at `target` [m],
        with image "up" as close to the world direction `up` as possible."""
        c = as_float_array(position, "position", (3,))
        t = as_float_array(target, "target", (3,))
        u = as_float_array(up, "up", (3,))
        z = t - c
        if np.linalg.norm(z) < 1e-12:
            raise GeometryError("look_at: target coincides with the camera position")
        z /= np.linalg.norm(z)
        x = np.cross(z, u)
        if np.linalg.norm(x) < 1e-9:
            raise GeometryError("look_at: the viewing direction is parallel to `up`; pick another up vector")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, y, z])
        T[:3, 3] = c
        return cls(K, T, size_px, dist, name)

    # ------------------------------------------------------------------ properties
    @property
    def width(self) -> int:
        return self.size_px[0]

    @property
    def height(self) -> int:
        return self.size_px[1]

    @property
    def R_cam_world(self) -> FloatArray:
        """Rotation taking world vectors into the camera frame, shape (3, 3)."""
        return self._R_cam_world

    @property
    def c_world(self) -> FloatArray:
        """Camera centre in world [m], shape (3,)."""
        return self._c_world

    @property
    def T_cam_world(self) -> FloatArray:
        """World-to-camera transform, shape (4, 4) (thesis eq. 4.4)."""
        T = np.eye(4)
        T[:3, :3] = self._R_cam_world
        T[:3, 3] = -self._R_cam_world @ self._c_world
        return T

    @property
    def P(self) -> FloatArray:
        """The 3x4 projection matrix K [R | t] of the undistorted pinhole (thesis eq. 3.6)."""
        return self.K @ self.T_cam_world[:3, :]

    # ------------------------------------------------------------------ projection
    def to_camera(self, p_world: ArrayLike) -> FloatArray:
        """World points (N, 3) [m] to camera-frame points (N, 3) [m]."""
        pts, single = as_points(p_world, "p_world", 3)
        p_cam = (pts - self._c_world) @ self._R_cam_world.T
        return p_cam[0] if single else p_cam

    def project(self, p_world: ArrayLike) -> FloatArray:
        """Project world points to pixels.

        Parameters
        ----------
        p_world : array, shape (N, 3) or (3,)
            Points in world [m]. NaN rows (missing points) project to NaN.

        Returns
        -------
        array, shape (N, 2) or (2,)
            Pixel coordinates (u, v) [px], distorted if the camera has `dist`;
            NaN for points on or behind the camera's image plane (Z <= 0) and,
            with distortion, beyond the radius where the lens model folds back
            (`distortion.max_radius_sq`).
        """
        pts, single = as_points(p_world, "p_world", 3, allow_nan=True)
        uv = self._project_cam((pts - self._c_world) @ self._R_cam_world.T)
        return uv[0] if single else uv

    def _project_cam(self, p_cam: FloatArray) -> FloatArray:
        z = p_cam[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            xy = p_cam[:, :2] / np.where(z > 0, z, np.nan)[:, None]
        if self.dist is not None:
            # beyond the monotonic range the lens model folds back: not visible
            with np.errstate(invalid="ignore"):
                folded = (xy**2).sum(axis=1) >= self._r2_max
            xy = distortion.distort(xy, self.dist)
            xy[folded] = np.nan
        return self._pixels_from_normalised(xy)

    def _pixels_from_normalised(self, xy: FloatArray) -> FloatArray:
        K = self.K
        u = K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2]
        v = K[1, 1] * xy[:, 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def _normalised_from_pixels(self, uv: FloatArray) -> FloatArray:
        K = self.K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def project_jacobian(self, p_world: ArrayLike) -> FloatArray:
        """d(u, v)/d(p_world) [px/m], shape (N, 2, 3) (or (2, 3) for one point).

        Analytic, through the distortion when present; NaN behind the camera.
        """
        pts, single = as_points(p_world, "p_world", 3, allow_nan=True)
        p_cam = (pts - self._c_world) @ self._R_cam_world.T
        X, Y, Z = p_cam[:, 0], p_cam[:, 1], p_cam[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            inv_z = 1.0 / np.where(Z > 0, Z, np.nan)
        # d(x, y)/d(p_cam) for x = X/Z, y = Y/Z
        dxy_dpc = np.zeros((pts.shape[0], 2, 3))
        dxy_dpc[:, 0, 0] = inv_z
        dxy_dpc[:, 1, 1] = inv_z
        dxy_dpc[:, 0, 2] = -X * inv_z**2
        dxy_dpc[:, 1, 2] = -Y * inv_z**2
        if self.dist is not None:
            xy = np.stack([X * inv_z, Y * inv_z], axis=-1)
            dxy_dpc = distortion.distort_jacobian(xy, self.dist) @ dxy_dpc
        duv_dxy = self.K[:2, :2]
        jac = duv_dxy @ dxy_dpc @ self._R_cam_world
        return jac[0] if single else jac

    # ------------------------------------------------------------------ back-projection
    def undistort_px(self, uv_px: ArrayLike) -> FloatArray:
        """Distorted pixels (N, 2) to the pixels an ideal pinhole would see (N, 2).

        Identity without `dist`. NaN rows stay NaN.
        """
        uv, single = as_points(uv_px, "uv_px", 2, allow_nan=True)
        if self.dist is not None:
            x, y, failed = self.normalised_undistorted(uv)
            if failed.any():
                bad = int(np.flatnonzero(failed)[0])
                raise ConvergenceError(f"undistortion failed for uv_px[{bad}] = {uv[bad].tolist()}: it lies outside "
                                       "the region where the distortion model is invertible")
            K = self.K
            uv = np.empty_like(uv)
            uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
            uv[:, 1] = K[1, 1] * y + K[1, 2]
        return uv[0] if single else uv

    def normalised_undistorted(self, uv_px: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Measured pixels (N, 2) to undistorted normalised coordinates, without raising.

        Returns
        -------
        x, y : arrays, shape (N,)
            (X/Z, Y/Z) of the ray [-]; NaN where missing or where the pixel has no
            preimage inside the unfolded lens region.
        failed : bool array, shape (N,)
            True for finite pixels whose undistortion failed that way.
        """
        K = self.K
        y = (uv_px[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv_px[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        if self.dist is None:
            return x, y, np.zeros(x.shape, dtype=bool)
        return distortion.undistort_xy(x, y, self.dist, self._r2_max)

    def distort_px(self, uv_undistorted_px: ArrayLike) -> FloatArray:
        """Ideal pinhole pixels (N, 2) to distorted pixels (N, 2); identity without `dist`."""
        uv, single = as_points(uv_undistorted_px, "uv_undistorted_px", 2, allow_nan=True)
        if self.dist is not None:
            uv = self._pixels_from_normalised(distortion.distort(self._normalised_from_pixels(uv), self.dist))
        return uv[0] if single else uv

    def ray_world(self, uv_px: ArrayLike) -> FloatArray:
        """Unit viewing directions in world (N, 3) through pixels (N, 2) [px]."""
        uv, single = as_points(uv_px, "uv_px", 2, allow_nan=True)
        xy = self._normalised_from_pixels(self.undistort_px(uv))
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        d_world = d_cam @ self._R_cam_world  # R_world_cam @ d for each row
        d_world /= np.linalg.norm(d_world, axis=1, keepdims=True)
        return d_world[0] if single else d_world

    def back_project(self, uv_px: ArrayLike, depth_m: ArrayLike) -> FloatArray:
        """World points at camera-frame depth Z = `depth_m` [m] seen at pixels `uv_px`.

        `depth_m` is one depth or one per pixel, finite and > 0 (in front of the camera);
        anything else raises `InvalidInputError`."""
        uv, single = as_points(uv_px, "uv_px", 2, allow_nan=True)
        depth = to_float(depth_m, "depth_m")
        try:
            depth = np.broadcast_to(depth, (uv.shape[0],))
        except ValueError:
            raise InvalidInputError(f"depth_m must be a scalar or hold one depth per pixel ({uv.shape[0]}), "
                                    f"got shape {depth.shape}") from None
        if not np.isfinite(depth).all():
            raise InvalidInputError("depth_m holds NaN or inf")
        if not (depth > 0).all():
            i = int(np.argmax(~(depth > 0)))
            raise InvalidInputError(f"depth_m must be > 0 (in front of the camera), got {depth[i]:g}"
                                    + (f" at index {i}" if depth.shape[0] > 1 and np.ndim(depth_m) > 0 else ""))
        xy = self._normalised_from_pixels(self.undistort_px(uv))
        p_cam = np.column_stack([xy, np.ones(len(xy))]) * depth[:, None]
        p_world = p_cam @ self._R_cam_world + self._c_world
        return p_world[0] if single else p_world

    def in_image(self, uv_px: ArrayLike, margin_px: float = 0.0) -> BoolArray:
        """True where a pixel lies inside the image with at least `margin_px` to every edge.

        The image covers [-0.5, width - 0.5] x [-0.5, height - 0.5] (pixel centres at
        integers). NaN pixels are outside.
        """
        uv, single = as_points(uv_px, "uv_px", 2, allow_nan=True)
        margin_px = as_float(margin_px, "margin_px")
        lo = -0.5 + margin_px
        with np.errstate(invalid="ignore"):
            inside = (
                (uv[:, 0] >= lo) & (uv[:, 0] <= self.width - 0.5 - margin_px)
                & (uv[:, 1] >= lo) & (uv[:, 1] <= self.height - 0.5 - margin_px)
            )
        return inside[0] if single else inside

    def depth(self, p_world: ArrayLike) -> FloatArray:
        """Camera-frame depth Z [m] of world points; negative behind the camera."""
        pts, single = as_points(p_world, "p_world", 3, allow_nan=True)
        z = (pts - self._c_world) @ self._R_cam_world[2]
        return z[0] if single else z

    def with_dist(self, dist: ArrayLike | None) -> Camera:
        """The same camera with other distortion coefficients."""
        return Camera(self.K, self.T_world_cam, self.size_px, dist, self.name)

    def __repr__(self) -> str:
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        c = self._c_world
        d = "none" if self.dist is None else np.array2string(self.dist, precision=3)
        return (f"Camera({self.name!r}, {self.width}x{self.height} px, f=({fx:.1f}, {fy:.1f}), "
                f"c=({cx:.1f}, {cy:.1f}), centre_world=({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m, dist={d})")


@dataclass(frozen=True, eq=False)
class Rig:
    """N >= 1 synchronised, calibrated cameras.

    Pixel arrays of a rig have shape (N, n, 2): frame, camera (the order of
    `cameras`), (u, v); a camera that did not see the ball in a frame holds NaN.
    Stacked Jacobians have rows (u_0, v_0, u_1, v_1, ...).

    Parameters
    ----------
    cameras : sequence of Camera, length n >= 1
        The cameras, each an `estim.Camera` with its own name (names identify
        the cameras in recordings and files, so they must be distinct). An
        unnamed camera (name `DEFAULT_CAMERA_NAME`) at index i is held as a copy
        named ``cam<i>``. With two or more cameras their centres must not all
        coincide: depth would be unobservable.
    """

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        cams = self.cameras
        if isinstance(cams, (Camera, str, bytes)) or not hasattr(cams, "__iter__"):
            raise InvalidInputError(f"cameras must be a sequence of estim.Camera, got {type(cams).__name__}")
        cams = tuple(cams)
        if not cams:
            raise InvalidInputError("cameras must hold at least one estim.Camera, got none")
        for i, cam in enumerate(cams):
            if not isinstance(cam, Camera):
                raise InvalidInputError(f"cameras[{i}] must be an estim.Camera, got {type(cam).__name__}")
        centres = np.array([cam.c_world for cam in cams])
        if len(cams) >= 2 and np.linalg.norm(centres - centres[0], axis=1).max() < 1e-9:
            raise GeometryError(f"{type(self).__name__}: all cameras have the same centre (zero baseline): "
                                "depth is unobservable")
        cams = _named(cams)
        names = [cam.name for cam in cams]
        if len(set(names)) != len(names):
            raise InvalidInputError(f"camera names must be distinct (they identify the cameras), got {names}")
        object.__setattr__(self, "cameras", cams)

    @property
    def n_cameras(self) -> int:
        """The number of cameras n."""
        return len(self.cameras)

    @property
    def names(self) -> tuple[str, ...]:
        """The cameras' names, in order."""
        return tuple(cam.name for cam in self.cameras)

    def project(self, p_world: ArrayLike) -> FloatArray:
        """Project world points into every camera.

        Parameters
        ----------
        p_world : array, shape (N, 3) or (3,)
            Points in world [m]; NaN rows project to NaN.

        Returns
        -------
        array, shape (N, n, 2) or (n, 2)
            Pixels (u, v) [px] per camera (distorted where a camera has `dist`);
            NaN where the point is behind a camera (see `Camera.project`).
        """
        pts, single = as_points(p_world, "p_world", 3, allow_nan=True)
        uv = np.stack([cam.project(pts) for cam in self.cameras], axis=1)
        return uv[0] if single else uv

    def project_jacobian(self, p_world: ArrayLike) -> FloatArray:
        """d(uv)/d(p_world) stacked over the cameras [px/m].

        Returns
        -------
        array, shape (N, 2n, 3) or (2n, 3)
            Rows (u_0, v_0, u_1, v_1, ...); NaN rows for a camera the point is behind.
        """
        pts, single = as_points(p_world, "p_world", 3, allow_nan=True)
        jac = np.concatenate([cam.project_jacobian(pts) for cam in self.cameras], axis=1)
        return jac[0] if single else jac

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(repr(cam) for cam in self.cameras)})"


class StereoRig(Rig):
    """Two synchronised cameras: the n = 2 `Rig`. Pixel arrays of a rig have shape
    (N, 2, 2): frame, camera (0 = `cam_a`, 1 = `cam_b`), (u, v).

    Parameters
    ----------
    cam_a, cam_b : Camera
        The two cameras; their centres must differ (a non-zero baseline).
    """

    def __init__(self, cam_a: Camera, cam_b: Camera) -> None:
        for name, cam in (("cam_a", cam_a), ("cam_b", cam_b)):
            if not isinstance(cam, Camera):
                raise InvalidInputError(f"StereoRig.{name} must be an estim.Camera, got {type(cam).__name__}")
        if np.linalg.norm(cam_a.c_world - cam_b.c_world) < 1e-9:
            raise GeometryError("StereoRig: both cameras have the same centre (zero baseline): depth is unobservable")
        super().__init__((cam_a, cam_b))

    @property
    def cam_a(self) -> Camera:
        """Camera 0."""
        return self.cameras[0]

    @property
    def cam_b(self) -> Camera:
        """Camera 1."""
        return self.cameras[1]

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres [m]."""
        return float(np.linalg.norm(self.cam_a.c_world - self.cam_b.c_world))


def rotation_from_rvec(rvec: ArrayLike, name: str = "rvec") -> FloatArray:
    """Rodrigues' formula: the rotation matrix (3, 3) of a rotation vector [rad].

    `rvec` may be (3,), (3, 1) or (1, 3), as OpenCV stores it. Computed with
    scipy's `Rotation.from_rotvec` (no cv2 in the library).
    """
    r = to_float(rvec, name)
    if r.size != 3:
        raise InvalidInputError(f"{name} must hold 3 numbers (a rotation vector [rad]), got shape {r.shape}")
    r = as_float_array(r.reshape(3), name, (3,))
    return Rotation.from_rotvec(r).as_matrix()


def opencv_dist5(dist: ArrayLike | None, name: str = "dist") -> FloatArray | None:
    """OpenCV distortion coefficients as estim's five (k1, k2, p1, p2, k3), or None.

    OpenCV's vector is (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]):
    4 coefficients mean k3 = 0; beyond five, the rational (k4..k6), thin-prism
    (s1..s4) and tilt (tau) terms must be zero, since estim's lens model has
    none of them; otherwise `InvalidInputError` names them.
    """
    if dist is None:
        return None
    d = to_float(dist, name).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14):
        raise InvalidInputError(f"{name} must hold 4, 5, 8, 12 or 14 OpenCV distortion coefficients, got {d.size}")
    d = as_float_array(d, name, (d.size,))
    if d.size > 5 and np.any(d[5:] != 0):
        extra = ("k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y")[: d.size - 5]
        nonzero = [f"{n}={v:g}" for n, v in zip(extra, d[5:]) if v != 0]
        raise InvalidInputError(f"{name}: estim's lens model is (k1, k2, p1, p2, k3); the rational, thin-prism "
                                f"or tilt terms must be zero, got {', '.join(nonzero)}")
    return np.concatenate([d[:5], np.zeros(5 - min(d.size, 5))])
