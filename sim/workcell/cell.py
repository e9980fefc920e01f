"""The workcell: a pybullet world with the arm, a table, two distorted cameras and the LEDs.

Valencia 1996, section 4 (docs/sources.md). One `Workcell` owns one
pybullet client (DIRECT, its start-up chatter silenced).
It moves the arm (`move`: the commanded joints plus a fresh repeatability draw)
and observes the end point (`observe`) in one of two modes:

``"rendered"``
    The paper's procedure: for each camera render the scene with the LEDs on
    and off (`sim.render`, distortion by remapping), difference, threshold and
    average the two spots (`sim.workcell.leds.detect_leds`). Four renders per
    observation. Full 640 x 480 frames of these 105 deg cameras need a
    ~1000 x 760 pinhole canvas (2000 x 1500 at the default 2x supersampling),
    slow to render. So by default each render
    covers only a region of interest, `roi_half_px` around where the end point
    is (the simulator knows it): the canvas crop that the window's pixels
    remap from is rendered with the principal point shifted, which gives the
    same pixels as the full frame (tested) for a small part of the cost. If a spot
    touches the window's edge the observation falls back to full frames, so
    the detection never sees less than the full image would show; pass
    ``roi_half_px=None`` for full frames always.
``"analytic"``
    The same outputs without rendering: each LED centre is projected with
    `estim.Camera.project` (distortion included), each spot coordinate gets
    seeded Gaussian pixel noise (`sigma_px`), and the two spots are averaged.
    An LED counts as not visible when it projects closer than `margin_px` to
    the image edge, when ray tests (pybullet ``rayTestBatch`` to its centre and
    four rim points) find something in front of it, or when the two spots
    would touch in the image (they would merge into one blob).

Visual coordinates (`n_visual`): 3 gives the paper's ``(x_left, x_right, mean
y) = (u_l, u_r, (v_l + v_r) / 2)``; 4 gives ``(u_l, v_l, u_r, v_r)`` [px].
A camera that does not see both LEDs makes the whole c NaN (and the
`Observation` says which camera and why).

One idea, so one module despite its length: the workcell world (arm, table, cameras, LEDs, observation).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal, Self

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient

from estim import Camera
from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array
from sim.render import CameraView, Lighting, opengl_projection_matrix, remap, render
from sim.workcell.arm import RT100_URDF, ArmBody, ArmGeometry, Repeatability
from sim.workcell.cameras import default_cameras
from sim.workcell.leds import LedColours, LedDetection, detect_leds, detection_from_spots

__all__ = ["Mode", "Observation", "Workcell"]

Mode = Literal["analytic", "rendered"]
MODES = ("analytic", "rendered")

_TABLE_HALF_EXTENTS_M = (0.65, 0.85, 0.01)
_TABLE_CENTRE_M = (0.35, 0.0, -0.01)
_TABLE_RGBA = (0.75, 0.72, 0.65, 1.0)
_NEAR_M, _FAR_M = 0.02, 5.0
# Rim points for the occlusion rays, as fractions of the LED radius.
_RIM_FRACTION = 0.9


def check_mode(mode: object) -> str:
    if mode not in MODES:
        raise InvalidInputError(f"mode must be 'analytic' or 'rendered', got {mode!r}")
    return str(mode)


@dataclass(frozen=True, eq=False)
class Observation:
    """What the cameras saw at one pose.

    Attributes
    ----------
    c_px : array, shape (dv,)
        Visual coordinates [px] (see the module docstring); all NaN unless both
        cameras saw both LEDs.
    detections : (LedDetection, LedDetection)
        Left and right camera (end point, spots, LED-line angle, reason).
    q_achieved : array, shape (4,)
        The joints the arm actually reached (column [m], shoulder, elbow, wrist [rad]):
        ground truth, never given to the network.
    """

    c_px: FloatArray
    detections: tuple[LedDetection, LedDetection]
    q_achieved: FloatArray

    def __post_init__(self) -> None:
        self.c_px.setflags(write=False)
        self.q_achieved.setflags(write=False)

    @property
    def visible(self) -> bool:
        """Both cameras saw both LEDs."""
        return all(d.visible for d in self.detections)

    @property
    def uv_px(self) -> FloatArray:
        """End point in (left, right) images [px], shape (2, 2)."""
        return np.stack([d.uv_px for d in self.detections])

    @property
    def angle_rad(self) -> FloatArray:
        """Image angle of the LED line in (left, right) [rad], shape (2,)."""
        return np.array([d.angle_rad for d in self.detections])

    @property
    def reason(self) -> str:
        """"" when visible, else e.g. "right: 1 spot (occluded or merged)"."""
        return "; ".join(f"{cam}: {d.reason}" for cam, d in zip(("left", "right"), self.detections) if d.reason)


class Workcell:
    """The arm, the table, two cameras and the LEDs in one pybullet client.

    Parameters
    ----------
    cameras : (Camera, Camera), optional
        (left, right); default `sim.workcell.cameras.default_cameras()`.
    urdf_path : path
        The arm (default `sim/assets/rt100/rt100.urdf`); its true geometry is
        `geometry`.
    n_visual : {3, 4}
        Visual coordinates (module docstring).
    gripper_yaw_rad : float
        Heading of the LED line in world that the wrist holds [rad] (default
        pi/2: the LEDs lie along world y, across both cameras' lines of sight).
    repeatability : Repeatability
        Joint errors drawn at every move (default about 1 mm at the gripper).
    sigma_px : float
        Pixel noise of each spot coordinate in analytic mode [px].
    lighting : Lighting or "flat" | "lit"
        How the rendered mode renders ("flat": the LEDs look emissive).
    supersample, interpolation
        Distortion remap settings of `sim.render.CameraView.for_camera`.
    led_colours : LedColours
        LED on/off colours.
    threshold : float, optional
        Red-channel rise that marks a spot pixel [0..255]; default half the
        on/off contrast.
    margin_px : float
        Analytic mode: an LED projected closer than this to an image edge is not visible [px].
    roi_half_px : int or None
        Rendered mode: half size of the rendered window around the end point
        [px] (module docstring); None renders full frames.
    """

    def __init__(
        self,
        cameras: tuple[Camera, Camera] | None = None,
        *,
        urdf_path: str = str(RT100_URDF),
        n_visual: int = 3,
        gripper_yaw_rad: float = math.pi / 2,
        repeatability: Repeatability | None = None,
        sigma_px: float = 0.3,
        lighting: Lighting | str = "flat",
        supersample: int = 2,
        interpolation: Literal["linear", "nearest"] = "linear",
        led_colours: LedColours | None = None,
        threshold: float | None = None,
        margin_px: float = 2.0,
        roi_half_px: int | None = 40,
    ) -> None:
        cams = default_cameras() if cameras is None else tuple(cameras)
        if len(cams) != 2 or not all(isinstance(c, Camera) for c in cams):
            raise InvalidInputError(f"cameras must be two estim.Camera (left, right), got {cameras!r}")
        if n_visual not in (3, 4):
            raise InvalidInputError(f"n_visual must be 3 or 4, got {n_visual!r}")
        if not (isinstance(sigma_px, (int, float)) and math.isfinite(sigma_px) and sigma_px >= 0):
            raise InvalidInputError(f"sigma_px must be finite and >= 0, got {sigma_px!r}")
        if not (isinstance(margin_px, (int, float)) and math.isfinite(margin_px) and margin_px >= 0):
            raise InvalidInputError(f"margin_px must be finite and >= 0, got {margin_px!r}")
        yaw = float(gripper_yaw_rad)
        if not math.isfinite(yaw):
            raise InvalidInputError(f"gripper_yaw_rad must be finite, got {gripper_yaw_rad!r}")
        self._views: tuple[CameraView, CameraView] | None = None
        self._cameras: tuple[Camera, Camera] = (cams[0], cams[1])
        self.n_visual = int(n_visual)
        self.gripper_yaw_rad = yaw
        self.repeatability = Repeatability() if repeatability is None else repeatability
        if not isinstance(self.repeatability, Repeatability):
            raise InvalidInputError(f"repeatability must be a Repeatability, got {type(repeatability).__name__}")
        self.sigma_px = float(sigma_px)
        self.lighting = Lighting.named(lighting) if isinstance(lighting, str) else lighting
        self.led_colours = LedColours() if led_colours is None else led_colours
        self.threshold = 0.5 * self.led_colours.contrast if threshold is None else float(threshold)
        self.margin_px = float(margin_px)
        if roi_half_px is not None and (isinstance(roi_half_px, bool) or not isinstance(roi_half_px, (int, np.integer))
                                        or roi_half_px < 4):
            raise InvalidInputError(f"roi_half_px must be an integer >= 4 or None, got {roi_half_px!r}")
        self.roi_half_px = None if roi_half_px is None else int(roi_half_px)
        self._view_settings = {"supersample": supersample, "interpolation": interpolation}
        self.geometry = ArmGeometry.from_urdf(urdf_path)
        with c_output_silenced():
            self._bullet: BulletClient | None = BulletClient(connection_mode=pybullet.DIRECT)
        self.table_id = self._add_table()
        self.arm = ArmBody(self.client, urdf_path, led_on_rgba=self.led_colours.rgba(True),
                           led_off_rgba=self.led_colours.rgba(False))
        # c = S (u_l, v_l, u_r, v_r): the visual coordinates as a linear selection
        self._S = (np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]]) if self.n_visual == 3 else np.eye(4))
        self.q_achieved = self.geometry.with_wrist(self.geometry.inverse_kinematics(
            np.array([0.35, 0.0, 0.2]), yaw), yaw)
        self.arm.set_joints(self.q_achieved)

    # ------------------------------------------------------------------ set-up
    def _add_table(self) -> int:
        c = self.client
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=_TABLE_HALF_EXTENTS_M)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=_TABLE_HALF_EXTENTS_M, rgbaColor=_TABLE_RGBA)
        return c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=_TABLE_CENTRE_M)

    @property
    def client(self) -> BulletClient:
        """The pybullet client that holds the arm, the table and the blocks.

        Raises `InvalidInputError` once the cell is closed (see `closed`).
        """
        if self._bullet is None:
            raise InvalidInputError("this Workcell is closed")
        return self._bullet

    @property
    def closed(self) -> bool:
        """True after `close`: the physics client is gone."""
        return self._bullet is None

    @property
    def cameras(self) -> tuple[Camera, Camera]:
        """(left, right) cameras; assigning new ones (turned platforms) rebuilds `views` on next use."""
        return self._cameras

    @cameras.setter
    def cameras(self, cameras: tuple[Camera, Camera]) -> None:
        cams = tuple(cameras)
        if len(cams) != 2 or not all(isinstance(c, Camera) for c in cams):
            raise InvalidInputError(f"cameras must be two estim.Camera (left, right), got {cameras!r}")
        self._cameras = (cams[0], cams[1])
        self._views = None  # the rendering set-ups follow the cameras

    @property
    def views(self) -> tuple[CameraView, CameraView]:
        """The cameras' rendering set-ups (built on first use: the remap grids take a moment)."""
        if self._views is None:
            self._views = tuple(CameraView.for_camera(cam, near_m=_NEAR_M, far_m=_FAR_M, **self._view_settings)
                                for cam in self.cameras)
        return self._views

    @property
    def dim_visual(self) -> int:
        return self.n_visual

    @property
    def dim_motor(self) -> int:
        """dm = 3: (column [m], shoulder [rad], elbow [rad])."""
        return 3

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self._bullet is not None:
            self._bullet.disconnect()
            self._bullet = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ motion
    def command(self, q: ArrayLike) -> FloatArray:
        """The joint command (4,) for motor coordinates `q` (3,), the wrist holding the gripper yaw.

        Raises
        ------
        InvalidInputError
            On a wrong shape or NaN/inf.
        GeometryError
            Outside the column or joint limits.
        """
        qq = as_float_array(q, "q", (3,))
        self.geometry.check_limits(qq)
        return self.geometry.with_wrist(qq, self.gripper_yaw_rad)

    def move(self, q: ArrayLike, rng: np.random.Generator | None = None) -> FloatArray:
        """Command motor coordinates `q` (3,) and put the arm where it actually lands.

        The achieved joints are the command plus one fresh repeatability draw
        (`rng` required unless the arm is perfectly repeatable). Returns them (4,).
        """
        q4 = self.repeatability.sample(self.command(q), rng)
        self.arm.set_joints(q4)
        self.q_achieved = q4
        return q4.copy()

    def set_joints(self, q4: ArrayLike) -> None:
        """Put the joints exactly at `q4` (4,) (no noise), e.g. to compare modes at one pose."""
        q = as_float_array(q4, "q4", (4,))
        self.arm.set_joints(q)
        self.q_achieved = q.copy()

    def tool_position(self) -> FloatArray:
        """True world position of the end point (LED midpoint) at the achieved joints [m], shape (3,)."""
        return self.geometry.end_point(self.q_achieved)

    # ------------------------------------------------------------------ vision
    def observe(
        self, mode: Mode = "analytic", rng: np.random.Generator | None = None, *, pixel_noise: bool = True
    ) -> Observation:
        """Measure the end point at the current pose (see the module docstring for the modes).

        `rng` is needed in analytic mode when `sigma_px` > 0 and `pixel_noise`;
        ``pixel_noise=False`` gives the analytic mode's noise-free spots (for
        comparisons with the rendered mode).
        """
        mode = check_mode(mode)
        if mode == "rendered":
            detections = self._detect_rendered()
        else:
            detections = self._detect_analytic(rng, self.sigma_px if pixel_noise else 0.0)
        uv = np.concatenate([d.uv_px for d in detections])
        c = self._S @ uv
        if not all(d.visible for d in detections):
            c = np.full(self.n_visual, np.nan)
        return Observation(c, detections, self.q_achieved.copy())

    def visual_from_uv(self, uv_px: ArrayLike) -> FloatArray:
        """Visual coordinates (dv,) from the end point in (left, right) images (2, 2) [px]."""
        uv = as_float_array(uv_px, "uv_px", (2, 2), allow_nan=True)
        return self._S @ uv.ravel()

    def render_leds(self) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """Images with the LEDs on and off, each (2, H, W, 3) uint8 (left, right)."""
        c = self.client
        out = []
        for on in (True, False):
            self.arm.set_leds(on)
            out.append(np.stack([render(c, view, self.lighting) for view in self.views]))
        self.arm.set_leds(True)
        return out[0], out[1]

    def _detect_rendered(self) -> tuple[LedDetection, LedDetection]:
        if self.roi_half_px is not None:
            windowed = self._detect_rendered_roi()
            if windowed is not None:
                return windowed
        on, off = self.render_leds()
        return tuple(detect_leds(on[i], off[i], threshold=self.threshold) for i in range(2))  # type: ignore[return-value]

    def _roi_windows(self) -> list[tuple[int, int, int, int]]:
        """Per camera (u0, v0, u1, v1) (exclusive ends) around the end point's projection."""
        half = int(self.roi_half_px)
        p = self.geometry.end_point(self.q_achieved)
        out = []
        for cam in self.cameras:
            uv = cam.project(p)
            w, h = cam.size_px
            if not np.isfinite(uv).all():
                uv = np.array([(w - 1) / 2, (h - 1) / 2])
            uc, vc = (round(float(np.clip(x, 0, lim - 1))) for x, lim in zip(uv, (w, h)))
            out.append((max(0, uc - half), max(0, vc - half), min(w, uc + half + 1), min(h, vc + half + 1)))
        return out

    def render_window(self, view: CameraView, window: tuple[int, int, int, int]) -> NDArray[np.uint8]:
        """Render only the output pixels ``[u0, u1) x [v0, v1)`` of `view`: (v1-v0, u1-u0, 3) uint8.

        The pinhole canvas is cropped to the rows and columns that those pixels
        remap from (plus a 2 px border), by shifting the principal point; the
        crop is remapped as the full frame would be.
        """
        u0, v0, u1, v1 = window
        if view.remap_rc is None:
            vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
            rc = np.stack([vv, uu])
        else:
            rc = view.remap_rc[:, v0:v1, u0:u1]
        wc, hc = view.pinhole.size_px
        r_lo, c_lo = max(0, math.floor(rc[0].min()) - 2), max(0, math.floor(rc[1].min()) - 2)
        r_hi, c_hi = min(hc, math.ceil(rc[0].max()) + 3), min(wc, math.ceil(rc[1].max()) + 3)
        K = view.pinhole.K.copy()
        K[0, 2] -= c_lo
        K[1, 2] -= r_lo
        size = (c_hi - c_lo, r_hi - r_lo)
        proj = opengl_projection_matrix(K, size, _NEAR_M, _FAR_M)
        _, _, rgba, _, _ = self.client.getCameraImage(
            size[0], size[1], view.view_gl, proj.T.ravel().tolist(),
            renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK,
            **self.lighting.camera_image_kwargs())
        crop = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(size[1], size[0], 4)[:, :, :3])
        shifted = rc - np.array([r_lo, c_lo], dtype=np.float64)[:, None, None]
        order = "nearest" if view.remap_rc is None else view.interpolation
        return remap(crop, shifted, order)

    def _detect_rendered_roi(self) -> tuple[LedDetection, LedDetection] | None:
        """Windowed rendered detection, or None when a spot touches a window edge inside the image."""
        windows = self._roi_windows()
        images = {}
        for on in (True, False):
            self.arm.set_leds(on)
            images[on] = [self.render_window(view, win) for view, win in zip(self.views, windows)]
        self.arm.set_leds(True)
        out = []
        for cam, win, on, off in zip(self.cameras, windows, images[True], images[False]):
            mask = (on[:, :, 0].astype(np.int16) - off[:, :, 0].astype(np.int16)) >= self.threshold
            u0, v0, u1, v1 = win
            w, h = cam.size_px
            edges = [(mask[:, 0], u0 > 0), (mask[:, -1], u1 < w), (mask[0], v0 > 0), (mask[-1], v1 < h)]
            if any(e.any() and inner for e, inner in edges):
                return None  # a spot may continue outside the window: use the full frames
            d = detect_leds(on, off, threshold=self.threshold)
            if d.visible:
                shift = np.array([u0, v0], dtype=np.float64)
                d = LedDetection(d.uv_px + shift, d.spots_uv_px + shift, d.angle_rad, d.n_spots, "")
            out.append(d)
        return out[0], out[1]

    def project_leds(self, q4: ArrayLike | None = None) -> FloatArray:
        """Noise-free projections of the LED centres [px], shape (2 cameras, 2 LEDs, 2).

        At joints `q4` (4,) (default: the achieved ones); NaN where a camera cannot image one.
        """
        q = self.q_achieved if q4 is None else as_float_array(q4, "q4", (4,))
        leds = self.geometry.led_positions(q)
        return np.stack([cam.project(leds) for cam in self.cameras])

    def occluded(self) -> NDArray[np.bool_]:
        """(2 cameras, 2 LEDs) True where something hides (part of) an LED at the current pose.

        Ray tests from each camera centre to the LED centre and four rim points
        of its silhouette (`_RIM_FRACTION` of the radius); an LED is occluded if
        any ray first hits another body or link.
        """
        c = self.client
        leds = self.geometry.led_positions(self.q_achieved)
        r = _RIM_FRACTION * self.geometry.led_radius_m
        starts, ends, owners = [], [], []
        for ci, cam in enumerate(self.cameras):
            for li in range(2):
                d = leds[li] - cam.c_world
                d /= np.linalg.norm(d)
                a = np.cross(d, [0.0, 0.0, 1.0])
                a /= np.linalg.norm(a)
                b = np.cross(d, a)
                for off in (np.zeros(3), r * a, -r * a, r * b, -r * b):
                    starts.append(cam.c_world.tolist())
                    # aim just past the rim point's depth so that the LED itself is hit
                    ends.append((leds[li] + off + 0.5 * self.geometry.led_radius_m * d).tolist())
                    owners.append((ci, li))
        hits = c.rayTestBatch(starts, ends)
        occluded = np.zeros((2, 2), dtype=bool)
        for (ci, li), hit in zip(owners, hits):
            body, link = hit[0], hit[1]
            if body != self.arm.body_id or link != self.arm.led_link_index[li]:
                occluded[ci, li] = True
        return occluded

    def _detect_analytic(self, rng: np.random.Generator | None, sigma_px: float) -> tuple[LedDetection, LedDetection]:
        spots = self.project_leds()
        if sigma_px > 0:
            if not isinstance(rng, np.random.Generator):
                raise InvalidInputError("rng must be a numpy.random.Generator for analytic observations "
                                        "with sigma_px > 0")
            spots = spots + sigma_px * rng.standard_normal(spots.shape)
        occluded = self.occluded()
        leds = self.geometry.led_positions(self.q_achieved)
        out = []
        for ci, cam in enumerate(self.cameras):
            inside = cam.in_image(spots[ci], self.margin_px)
            if not inside.all():
                out.append(LedDetection.missing("LED outside the image", int(inside.sum())))
                continue
            if occluded[ci].any():
                out.append(LedDetection.missing("1 spot (occluded or merged)", 1))
                continue
            # spot radius ~ f r / depth: two spots closer than their radii merge into one blob
            rad = cam.K[0, 0] * self.geometry.led_radius_m / cam.depth(leds)
            if np.linalg.norm(spots[ci, 0] - spots[ci, 1]) < rad.sum() + 1.0:
                out.append(LedDetection.missing("1 spot (occluded or merged)", 1))
                continue
            out.append(detection_from_spots(spots[ci]))
        return out[0], out[1]

    # ------------------------------------------------------------------ diagnostics
    def render_cost_s(self, repeats: int = 3) -> float:
        """Mean wall time [s] of one rendered observation (4 renders + detection) at the current pose."""
        self.observe("rendered")  # builds the views
        t0 = time.perf_counter()
        for _ in range(int(repeats)):
            self.observe("rendered")
        return (time.perf_counter() - t0) / int(repeats)

    def __repr__(self) -> str:
        state = "closed" if self._bullet is None else "open"
        return (f"Workcell({state}, {self.geometry!r}, cameras {[c.name for c in self.cameras]}, n_visual={self.n_visual}, "
                f"sigma_px={self.sigma_px}, {self.repeatability})")
