"""Detections without rendering, and detections from rendered images.

`analytic_track` is the fast mode: the ball's centre is projected with the
camera model and corrupted by seeded noise, dropouts and outliers. Its output
has the same form as `track_from_images` (render + detect): a `PixelTrack`
(a `StereoTrack` for two cameras) with NaN where a camera did not see the ball. `corrupt_track` applies the
same corruption (steps 2-4 below) to any track, e.g. rendered centroids.

Order of operations per camera and frame (every random draw is made for
every cell, visible or not, so the stream of random numbers, and hence the
result, depends only on the seed and the array shapes):

1. project; NaN when the centre is behind the camera, outside the image, or
   (distorted cameras) on the far, folded-back branch of the lens model;
2. add N(0, sigma_px^2) to u and v;
3. with probability `outlier_probability` replace the detection by a pixel
   drawn uniformly over the image (a false detection instead of the ball);
4. with probability `dropout_probability` drop it (NaN).

Steps 2-4 act only where the ball is visible. A noisy detection may land a
fraction of a pixel outside the image; it is kept.
"""

from __future__ import annotations

import numpy as np

from estim import Camera, PixelTrack, Rig, StereoTrack
from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray, NDArray
from estim.validation import as_float_array
from sim.detect import DetectionMode, check_image, detect_ball

# A distorted projection counts as seen only if undistorting it gives back the
# pinhole projection to within this [px]: beyond the lens model's fold the
# polynomial maps far-off points back into the image.
_FOLD_TOLERANCE_PX = 1e-3


def _probability(value: float, name: str) -> float:
    p = float(value)
    if not 0.0 <= p <= 1.0:
        raise InvalidInputError(f"{name} must be a probability in [0, 1], got {value!r}")
    return p


def visible_projection(camera: Camera, p_world: FloatArray) -> FloatArray:
    """Projections (N, 2) [px] of points (N, 3) [m], NaN where the camera cannot see them.

    Not seen: behind the camera, outside the image, NaN input rows, or beyond
    the fold of the distortion polynomial (where `Camera.project` would put a
    point far outside the field of view back inside the image).
    """
    uv = camera.project(p_world)
    inside = camera.in_image(uv)
    if camera.dist is not None and inside.any():
        uv_pinhole = camera.with_dist(None).project(p_world[inside])
        uv_back = camera.undistort_px(uv[inside])
        unfolded = np.linalg.norm(uv_back - uv_pinhole, axis=1) < _FOLD_TOLERANCE_PX
        inside[np.flatnonzero(inside)[~unfolded]] = False
    uv[~inside] = np.nan
    return uv


def pixel_track(t_s: ArrayLike, uv_px: ArrayLike) -> PixelTrack:
    """The track of detections uv_px (N, n, 2): a `StereoTrack` for n = 2, a `PixelTrack` otherwise."""
    uv = np.asarray(uv_px)
    if uv.ndim == 3 and uv.shape[1] == 2:
        return StereoTrack(t_s, uv_px)
    return PixelTrack(t_s, uv_px)


def _check_rig(rig: object) -> Rig:
    if not isinstance(rig, Rig):
        raise InvalidInputError(f"rig must be an estim.Rig (or StereoRig), got {type(rig).__name__}")
    return rig


def _check_positions(p_world: ArrayLike, t_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = as_float_array(t_s, "t_s", (None,))
    p = as_float_array(p_world, "p_world", (t.shape[0], 3), allow_nan=True)
    partial = np.isnan(p).any(axis=1) & ~np.isnan(p).all(axis=1)
    if partial.any():
        raise InvalidInputError(f"p_world[{int(np.flatnonzero(partial)[0])}] is partly NaN: "
                                "a missing position must be NaN in all three coordinates")
    return p, t


def analytic_track(
    rig: Rig,
    p_world: ArrayLike,
    t_s: ArrayLike,
    rng: np.random.Generator,
    *,
    sigma_px: float = 0.0,
    dropout_probability: float = 0.0,
    outlier_probability: float = 0.0,
) -> PixelTrack:
    """Synthetic detections of the ball centre in every camera of a rig, with seeded corruption.

    Parameters
    ----------
    rig : Rig
        The n cameras (a `StereoRig` for two).
    p_world : array, shape (N, 3)
        True ball centres in world [m]; a row of NaN is a frame without the
        ball (e.g. after it reached the ground), detected nowhere.
    t_s : array, shape (N,)
        Frame times [s].
    rng : numpy.random.Generator
        The only source of randomness.
    sigma_px : float
        Standard deviation of the Gaussian pixel noise per coordinate [px], >= 0.
    dropout_probability, outlier_probability : float
        Per camera and frame, in [0, 1] (see the module docstring).

    Returns
    -------
    PixelTrack
        uv_px (N, n, 2), NaN where a camera has no detection (a `StereoTrack` for n = 2).
    """
    rig = _check_rig(rig)
    p, t = _check_positions(p_world, t_s)
    uv = np.stack([visible_projection(cam, p) for cam in rig.cameras], axis=1)  # (N, n, 2)
    return corrupt_track(pixel_track(t, uv), rig, rng, sigma_px=sigma_px, dropout_probability=dropout_probability,
                         outlier_probability=outlier_probability)


def corrupt_track(
    track: PixelTrack,
    rig: Rig,
    rng: np.random.Generator,
    *,
    sigma_px: float = 0.0,
    dropout_probability: float = 0.0,
    outlier_probability: float = 0.0,
) -> PixelTrack:
    """Steps 2-4 of the module docstring applied to an existing track (a new track is returned).

    Parameters
    ----------
    track : PixelTrack
        Clean detections (analytic projections or rendered centroids) in the n cameras of `rig`.
    rig : Rig
        The cameras (their image sizes bound the outliers).
    rng : numpy.random.Generator
        The only source of randomness; draws (N, n, 2) normals, then (N, n),
        (N, n, 2) and (N, n) uniforms, whatever is visible.
    sigma_px, dropout_probability, outlier_probability : float
        As in `analytic_track`.
    """
    if not isinstance(track, PixelTrack):
        raise InvalidInputError(f"track must be an estim.PixelTrack, got {type(track).__name__}")
    rig = _check_rig(rig)
    if track.n_cameras != rig.n_cameras:
        raise InvalidInputError(f"track has {track.n_cameras} cameras but rig has {rig.n_cameras}")
    if not isinstance(rng, np.random.Generator):
        raise InvalidInputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    sigma = float(sigma_px)
    if not np.isfinite(sigma) or sigma < 0.0:
        raise InvalidInputError(f"sigma_px must be finite and >= 0, got {sigma_px!r}")
    p_drop = _probability(dropout_probability, "dropout_probability")
    p_out = _probability(outlier_probability, "outlier_probability")

    n, n_cams = track.n_frames, rig.n_cameras
    noise = rng.standard_normal((n, n_cams, 2))
    outlier_draw = rng.random((n, n_cams))
    outlier_unit = rng.random((n, n_cams, 2))
    dropout_draw = rng.random((n, n_cams))

    uv = track.uv_px + sigma * noise  # NaN (not visible) stays NaN
    size = np.array([cam.size_px for cam in rig.cameras], dtype=np.float64)  # (n, 2): camera, (W, H)
    outlier_uv = -0.5 + outlier_unit * size[None, :, :]  # uniform over [-0.5, W - 0.5] x [-0.5, H - 0.5]
    is_outlier = track.detected & (outlier_draw < p_out)
    uv = np.where(is_outlier[..., None], outlier_uv, uv)
    uv[dropout_draw < p_drop] = np.nan
    return pixel_track(track.t_s, uv)


def check_images(images: object, n_frames: int | None = None) -> NDArray[np.uint8]:
    """Return `images` if it is an (N, n, H, W, 3) uint8 array of n >= 1 cameras (N = `n_frames` if given)."""
    if not isinstance(images, np.ndarray):
        raise InvalidInputError(f"images must be a numpy array (N, n, H, W, 3) of uint8, got {type(images).__name__}")
    if images.dtype != np.uint8:
        raise InvalidInputError(f"images must have dtype uint8, got {images.dtype}")
    if images.ndim != 5 or images.shape[1] < 1 or images.shape[4] != 3:
        raise InvalidInputError(f"images must have shape (N, n, H, W, 3), got {images.shape}")
    if n_frames is not None and images.shape[0] != n_frames:
        raise InvalidInputError(f"images has {images.shape[0]} frames but t_s has {n_frames}")
    return images


def track_from_images(
    images: NDArray[np.uint8],
    t_s: ArrayLike,
    ball_rgb: ArrayLike,
    *,
    mode: DetectionMode = "exact",
    min_area_px: int = 1,
    predicted_uv_px: ArrayLike | None = None,
) -> PixelTrack:
    """Detect the ball in the rendered images of n cameras.

    Parameters
    ----------
    images : array of uint8, shape (N, n, H, W, 3)
        RGB frames of the n cameras, in the rig's order (e.g. `Flight.images`).
    t_s : array, shape (N,)
        Frame times [s].
    ball_rgb : (int, int, int)
        The ball's colour.
    mode : "exact" | "tolerant"
        Colour test (`sim.detect`): eq. 6.1 (Lund 2002) or hue-based.
    min_area_px : int
        Smallest blob accepted [px].
    predicted_uv_px : array, shape (N, n, 2), optional
        Where the ball is expected; the blob nearest to it is taken (NaN rows:
        the largest). Without it the largest blob is taken.

    Returns
    -------
    PixelTrack
        Blob centroids [px] (N, n, 2); NaN where nothing was found (a `StereoTrack` for n = 2).
    """
    t = as_float_array(t_s, "t_s", (None,))
    imgs = check_images(images, t.shape[0])
    n_cams = imgs.shape[1]
    pred = None
    if predicted_uv_px is not None:
        pred = as_float_array(predicted_uv_px, "predicted_uv_px", (t.shape[0], n_cams, 2), allow_nan=True)
    uv = np.full((t.shape[0], n_cams, 2), np.nan)
    for k in range(t.shape[0]):  # one detection per frame and camera
        for cam in range(n_cams):
            image = check_image(imgs[k, cam], f"images[{k}, {cam}]")
            uv[k, cam] = detect_ball(image, ball_rgb, mode, min_area_px=min_area_px,
                                     predicted_uv_px=None if pred is None else pred[k, cam])
    return pixel_track(t, uv)

