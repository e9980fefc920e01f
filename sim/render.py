"""Render `estim.Camera` views with pybullet's TinyRenderer, pixel-matched to `Camera.project`.

Pinhole
-------
The OpenGL view matrix is the world-to-camera transform in OpenGL axes,
``V = diag(1, -1, -1, 1) T_cam_world`` (R_gl = R_cv diag(1, -1, -1),
docs/conventions.md). The projection matrix maps camera points to normalised device
coordinates so that, with pixel centres at integers (the image spans
u in [-0.5, W - 0.5]),

    x_ndc = 2 (u + 0.5) / W - 1,    y_ndc = 1 - 2 (v + 0.5) / H.

Measured (40 spheres across a 320x240 image, and at 321x241 and 640x480):
TinyRenderer's rasteriser samples each pixel half a pixel off that ideal, by
(+0.5, -0.5) px in (u, v). Shifting the principal point by
`TINY_RENDERER_PP_SHIFT_PX` = (-0.5, +0.5) px cancels it (mean residual
<= 0.03 px, max 0.2 px from pixel quantisation). Against the common
"naive" formula ``x_ndc = 2 u / W - 1`` this is the (0, +1) px shift of docs/libraries.md.

Lens distortion
---------------
A camera with `dist` is rendered as an ideal pinhole on a canvas that covers
the distorted image's field of view, `supersample` times finer than the
image, then remapped: each output pixel centre (u_d, v_d) takes the canvas
colour at ``Camera.undistort_px((u_d, v_d))``, sampled with
scipy.ndimage.map_coordinates. Measured on the thesis camera with
dist = (-0.25, 0.08, 0, 0, 0), 30 balls across the image, blob centroid of
the exact threshold against the true centroid of the distorted sphere image:

    supersample 1, nearest: max 0.53 px    supersample 1, bilinear: max 0.48 px
    supersample 2, nearest: max 0.32 px    supersample 2, bilinear: max 0.24 px
    supersample 3, nearest: max 0.20 px (but 85 ms a frame)

so the default is bilinear on a 2x canvas (about 40 ms a frame). Bilinear
sampling makes the ball's edge pixels colour mixtures; the exact threshold
rejects them, which erodes the blob by a quarter pixel all round, evenly, so
its centroid stays unbiased (the mean residual is below 0.02 px), and it
gives the tolerant detector realistic anti-aliased edges. Nearest keeps exact
colours and the full area but quantises the edge twice (canvas and image).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient
from scipy import ndimage

from estim import Camera
from estim.errors import ConvergenceError, GeometryError, InvalidInputError
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array, as_positive

# Principal-point shift [px] (u, v) that makes TinyRenderer match K [R | t]
# with pixel centres at integers (measured, see the module docstring).
TINY_RENDERER_PP_SHIFT_PX: tuple[float, float] = (-0.5, 0.5)

# OpenCV camera axes to OpenGL camera axes, homogeneous.
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])

Interpolation = Literal["linear", "nearest"]

# Largest canvas (in pixels, width * height) accepted for a distorted camera:
# a wider field of view means the distortion model is being used far outside
# the region where it is meaningful.
_MAX_CANVAS_AREA_FACTOR = 16.0


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer lighting.

    Parameters
    ----------
    ambient, diffuse, specular : float
        Light coefficients [-] (TinyRenderer's lightAmbientCoeff etc.).
    shadow : bool
        Cast shadows (from `direction_world`).
    direction_world : (float, float, float)
        Direction towards the light in world [-] (any length).

    ``Lighting.flat()`` (ambient 1, nothing else) renders every surface as
    exactly its colour: the thesis ball's pixels are exactly (0, 127, 0), the
    premise of the exact threshold of eq. 6.1 (Lund 2002). ``Lighting.lit()``
    shades and shadows, for the tolerant detector.
    """

    ambient: float = 1.0
    diffuse: float = 0.0
    specular: float = 0.0
    shadow: bool = False
    direction_world: tuple[float, float, float] = (1.0, -0.5, 3.0)

    @classmethod
    def flat(cls) -> Lighting:
        return cls(ambient=1.0, diffuse=0.0, specular=0.0, shadow=False)

    @classmethod
    def lit(cls) -> Lighting:
        return cls(ambient=0.5, diffuse=0.5, specular=0.3, shadow=True)

    @classmethod
    def named(cls, name: str) -> Lighting:
        """"flat" or "lit" (the scenario files' spelling)."""
        if name == "flat":
            return cls.flat()
        if name == "lit":
            return cls.lit()
        raise InvalidInputError(f"lighting must be 'flat' or 'lit', got {name!r}")

    def camera_image_kwargs(self) -> dict[str, object]:
        return {
            "lightAmbientCoeff": float(self.ambient),
            "lightDiffuseCoeff": float(self.diffuse),
            "lightSpecularCoeff": float(self.specular),
            "shadow": int(bool(self.shadow)),
            "lightDirection": [float(x) for x in self.direction_world],
        }


# ---------------------------------------------------------------------- matrices
def opengl_view_matrix(T_world_cam: ArrayLike) -> FloatArray:
    """OpenGL view matrix (4, 4) (world to OpenGL camera) from an OpenCV `T_world_cam` (4, 4).

    V = diag(1, -1, -1, 1) T_cam_world. pybullet wants it column-major:
    pass ``V.T.ravel()``.
    """
    T = as_float_array(T_world_cam, "T_world_cam", (4, 4))
    R = T[:3, :3]
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3] = R.T
    T_cam_world[:3, 3] = -R.T @ T[:3, 3]
    return _CV_TO_GL @ T_cam_world


def opengl_projection_matrix(
    K: ArrayLike,
    size_px: tuple[int, int],
    near_m: float,
    far_m: float,
    pp_shift_px: tuple[float, float] = TINY_RENDERER_PP_SHIFT_PX,
) -> FloatArray:
    """OpenGL projection matrix (4, 4) equivalent to intrinsics `K` (3, 3) [px].

    Maps OpenGL camera points (x right, y up, -z forward) to clip space so that
    the pixel centre (u, v) = K (X/Z, Y/Z, 1) lands on x_ndc = 2 (u + 0.5)/W - 1,
    y_ndc = 1 - 2 (v + 0.5)/H, with the principal point moved by `pp_shift_px`
    (u, v) [px] to undo the renderer's sampling offset. Column-major for
    pybullet: ``P.T.ravel()``.
    """
    K = as_float_array(K, "K", (3, 3))
    w, h = size_px
    near = as_positive(near_m, "near_m")
    far = as_positive(far_m, "far_m")
    if far <= near:
        raise InvalidInputError(f"far_m must exceed near_m, got near_m={near_m}, far_m={far_m}")
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    cx += pp_shift_px[0]
    cy += pp_shift_px[1]
    P = np.zeros((4, 4))
    # x_ndc = (fx X + s Y + (cx + 0.5) Z) / Z * 2/W - 1 with (X, Y, Z) = (x_gl, -y_gl, -z_gl)
    P[0] = [2.0 * fx / w, -2.0 * s / w, 1.0 - 2.0 * (cx + 0.5) / w, 0.0]
    # y_ndc = 1 - (fy Y + (cy + 0.5) Z) / Z * 2/H
    P[1] = [0.0, 2.0 * fy / h, 2.0 * (cy + 0.5) / h - 1.0, 0.0]
    P[2] = [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)]
    P[3] = [0.0, 0.0, -1.0, 0.0]
    return P


# ---------------------------------------------------------------------- views
@dataclass(frozen=True, eq=False)
class CameraView:
    """Everything needed to render one camera, precomputed once.

    Attributes
    ----------
    camera : Camera
        The camera whose image is produced (possibly distorted).
    pinhole : Camera
        The ideal pinhole actually rendered: `camera` itself without `dist`, or
        a larger canvas covering its distorted field of view.
    view_gl, projection_gl : list of 16 floats
        Column-major OpenGL matrices for ``getCameraImage``.
    remap_rc : array, shape (2, H, W), or None
        Canvas (row, column) sampled by each output pixel; None without distortion.
    interpolation : "linear" | "nearest"
        How the canvas is sampled when remapping (see the module docstring).
    """

    camera: Camera
    pinhole: Camera
    view_gl: list[float]
    projection_gl: list[float]
    remap_rc: FloatArray | None
    interpolation: Interpolation

    @classmethod
    def for_camera(
        cls,
        camera: Camera,
        *,
        near_m: float = 0.01,
        far_m: float = 100.0,
        interpolation: Interpolation = "linear",
        supersample: int = 2,
    ) -> CameraView:
        """Precompute matrices (and, with distortion, the canvas and remap grid) for `camera`.

        `near_m`, `far_m` are the clipping planes [m]; `interpolation` and
        `supersample` (canvas pixels per image pixel along each axis) only
        matter for a distorted camera (see the module docstring).
        """
        if not isinstance(camera, Camera):
            raise InvalidInputError(f"camera must be an estim.Camera, got {type(camera).__name__}")
        if interpolation not in ("linear", "nearest"):
            raise InvalidInputError(f"interpolation must be 'linear' or 'nearest', got {interpolation!r}")
        if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
            raise InvalidInputError(f"supersample must be a positive integer, got {supersample!r}")
        pinhole, remap_rc = (camera, None) if camera.dist is None else _distortion_canvas(camera, int(supersample))
        view = opengl_view_matrix(camera.T_world_cam)
        proj = opengl_projection_matrix(pinhole.K, pinhole.size_px, near_m, far_m)
        return cls(camera, pinhole, view.T.ravel().tolist(), proj.T.ravel().tolist(), remap_rc, interpolation)


def _distortion_canvas(camera: Camera, supersample: int) -> tuple[Camera, FloatArray]:
    """An ideal pinhole canvas covering `camera`'s distorted view, and the remap grid.

    For every output pixel centre (u_d, v_d) the ideal pinhole pixel is
    (u_i, v_i) = undistort_px(u_d, v_d); the canvas is that pinhole cropped to
    the bounding box of all (u_i, v_i) plus a 2 px border (top-left ideal
    pixel (u0, v0)), sampled `supersample` times finer.
    """
    w, h = camera.size_px
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    uv_d = np.column_stack([uu.ravel(), vv.ravel()])
    try:
        uv_i = camera.undistort_px(uv_d)
    except ConvergenceError as exc:
        raise GeometryError(f"camera {camera.name!r}: its distortion cannot be inverted over the whole image: "
                            f"{exc}") from None
    u0 = math.floor(uv_i[:, 0].min()) - 2
    v0 = math.floor(uv_i[:, 1].min()) - 2
    wc = math.ceil(uv_i[:, 0].max()) + 3 - u0
    hc = math.ceil(uv_i[:, 1].max()) + 3 - v0
    if wc * hc > _MAX_CANVAS_AREA_FACTOR * w * h:
        raise GeometryError(f"camera {camera.name!r}: the distorted field of view needs a {wc}x{hc} px pinhole canvas "
                            f"(> {_MAX_CANVAS_AREA_FACTOR:g}x the image): dist {camera.dist.tolist()} is too strong")
    # Canvas pixel (i, j) of an s-times finer canvas sees the ideal pixel
    # (u0 + (j + 0.5)/s - 0.5, v0 + (i + 0.5)/s - 0.5): same field, s^2 more pixels.
    s = supersample
    K = camera.K.copy()
    K[:2] *= s
    K[0, 2] = s * (camera.K[0, 2] - u0 + 0.5) - 0.5
    K[1, 2] = s * (camera.K[1, 2] - v0 + 0.5) - 0.5
    pinhole = Camera(K, camera.T_world_cam, (s * wc, s * hc), None, f"{camera.name}_canvas")
    remap_rc = np.stack([s * (uv_i[:, 1] - v0 + 0.5) - 0.5, s * (uv_i[:, 0] - u0 + 0.5) - 0.5]).reshape(2, h, w)
    remap_rc.setflags(write=False)
    return pinhole, remap_rc


# ---------------------------------------------------------------------- rendering
def render_pinhole(client: BulletClient, view: CameraView, lighting: Lighting) -> NDArray[np.uint8]:
    """The ideal pinhole image of `view.pinhole`: (H, W, 3) uint8 RGB."""
    w, h = view.pinhole.size_px
    _, _, rgba, _, _ = client.getCameraImage(
        w, h, view.view_gl, view.projection_gl,
        renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK,
        **lighting.camera_image_kwargs(),
    )
    return np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3])


def remap(canvas: NDArray[np.uint8], remap_rc: FloatArray, interpolation: Interpolation) -> NDArray[np.uint8]:
    """Sample a canvas (Hc, Wc, 3) uint8 at (row, column) `remap_rc` (2, H, W): (H, W, 3) uint8."""
    order = 1 if interpolation == "linear" else 0
    out = np.empty(remap_rc.shape[1:] + (3,), dtype=np.uint8)
    for ch in range(3):  # three channel planes, not a pixel loop
        sampled = ndimage.map_coordinates(canvas[:, :, ch].astype(np.float64), remap_rc, order=order, mode="nearest")
        out[:, :, ch] = np.clip(np.rint(sampled), 0, 255).astype(np.uint8)
    return out


def render(client: BulletClient, view: CameraView | Camera, lighting: Lighting | str = "flat") -> NDArray[np.uint8]:
    """Render what `view`'s camera sees in the world of `client`.

    Parameters
    ----------
    client : BulletClient
        The pybullet client holding the scene (e.g. ``ThrowWorld.client``).
    view : CameraView or Camera
        The camera (a `Camera` is converted with default clipping planes; build
        a `CameraView` once to reuse its precomputation).
    lighting : Lighting or "flat" | "lit"

    Returns
    -------
    array of uint8, shape (H, W, 3)
        RGB image, row v, column u, pixel centres at integer (u, v) as in
        `Camera.project`; distorted when the camera has `dist`.
    """
    if isinstance(view, Camera):
        view = CameraView.for_camera(view)
    light = Lighting.named(lighting) if isinstance(lighting, str) else lighting
    canvas = render_pinhole(client, view, light)
    if view.remap_rc is None:
        return canvas
    return remap(canvas, view.remap_rc, view.interpolation)


# ---------------------------------------------------------------------- reference geometry
def sphere_image_centre_px(camera: Camera, centre_world: ArrayLike, radius_m: float) -> FloatArray:
    """Centre [px] (2,) of the ellipse that a sphere's outline makes in an ideal pinhole.

    A sphere of radius r at camera-frame centre C is seen along the cone of rays
    d with (d . C)^2 = |d|^2 (|C|^2 - r^2), i.e. d^T M d = 0 with
    M = C C^T - (|C|^2 - r^2) I. In pixels, with d = K^-1 (u, v, 1), the conic is
    Q = K^-T M K^-1 and its centre solves Q[:2, :2] x = -Q[:2, 2]. The centre
    lies off `Camera.project(C)` by about f (r/d)^2 tan(angle off axis): the
    image of a sphere is stretched away from the principal point. Distortion is
    ignored (it is the centre in the undistorted pinhole image).
    """
    c_cam = camera.to_camera(as_float_array(centre_world, "centre_world", (3,)))
    r = as_positive(radius_m, "radius_m")
    if c_cam[2] <= r:
        raise GeometryError(f"the sphere at camera depth {c_cam[2]:.3f} m is not wholly in front of the camera")
    M = np.outer(c_cam, c_cam) - (c_cam @ c_cam - r * r) * np.eye(3)
    K_inv = np.linalg.inv(camera.K)
    Q = K_inv.T @ M @ K_inv
    return -np.linalg.solve(Q[:2, :2], Q[:2, 2])
