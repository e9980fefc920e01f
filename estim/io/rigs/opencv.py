"""Cameras in OpenCV's calibration files: one file per camera, or the stereo pair.

One file per camera, as ``cv::FileStorage`` and OpenCV's calibration samples
write it (samples/cpp/calibration.cpp): ``camera_matrix`` (3x3),
``distortion_coefficients`` (4, 5, 8, 12 or 14; terms beyond k3 must be zero),
``image_width``, ``image_height`` (or ``imageSize: [w, h]``), and the camera's
pose as OpenCV's extrinsics, world -> camera: ``rvec``/``tvec`` (Rodrigues
vector [rad], translation [m]: ``p_cam = R(rvec) p_world + tvec``) or ``R``/``T``
(3x3, 3x1) — without either, the camera's frame is the world's (the samples'
``extrinsic_parameters`` are the board's pose in each calibration view, not the
camera's, and are not read). The tutorial's ``fisheye_model: 1`` (OpenCV's fisheye
coefficients) is refused. The camera's name is the file's stem.

The stereo pair, as samples/cpp/stereo_calib.cpp writes it: ``M1``, ``D1``,
``M2``, ``D2`` (intrinsics.yml) and ``R``, ``T`` (extrinsics.yml, with R1, R2,
P1, P2, Q, which estim does not need), one file or split over two. ``R``, ``T``
map camera 1 coordinates to camera 2's (``p_2 = R p_1 + T``), so the world frame
is camera 1's; the cameras are named ``cam1`` and ``cam2``. The sample writes no
image size: ``image_width``/``image_height`` or ``imageSize`` are read when there,
else `load_rig`'s ``size_px``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, InvalidInputError
from estim.geometry.camera import Camera, Rig, rotation_from_rvec
from estim.io.rigs import common, filestorage

_K_KEYS = ("camera_matrix", "cameraMatrix")
_DIST_KEYS = ("distortion_coefficients", "distCoeffs", "dist_coeffs")
_STEREO_KEYS = ("M1", "D1", "M2", "D2", "R", "T")


def kind(path: Path, text: str) -> str:
    """``"opencv-stereo"`` for a file of the stereo sample's keys, else ``"opencv"``."""
    doc = filestorage.read(path, text)
    if "M1" in doc or "M2" in doc or ("R" in doc and "T" in doc and not any(k in doc for k in _K_KEYS)):
        return "opencv-stereo"
    return "opencv"


def _first(doc: dict, keys: tuple[str, ...]) -> tuple[str, Any] | None:
    for k in keys:
        if k in doc:
            return k, doc[k]
    return None


def _array(value: Any, where: str, shape: tuple[int, int] | None = None, count: tuple[int, ...] | None = None):
    if isinstance(value, (np.ndarray, list)):
        items = value.reshape(-1).tolist() if isinstance(value, np.ndarray) else value
        flat = common.numbers(items, where, count if shape is None else shape[0] * shape[1])
        return flat.reshape(shape) if shape is not None else flat
    raise DatasetError(f"{where} must be a matrix, got {type(value).__name__} {value!r}")


def _size(doc: dict, path: Path, size_px: tuple[int, int] | None, suffix: str = "") -> tuple[int, int]:
    w_key, h_key = f"image_width{suffix}", f"image_height{suffix}"
    if w_key in doc or h_key in doc:
        return (common.integer(common.require(doc, w_key, str(path)), f"{path}: {w_key}"),
                common.integer(common.require(doc, h_key, str(path)), f"{path}: {h_key}"))
    for key in ("imageSize", "image_size"):
        if key in doc:
            wh = common.numbers(doc[key], f"{path}: {key}", 2)
            return common.integer(wh[0], f"{path}: {key}[0]"), common.integer(wh[1], f"{path}: {key}[1]")
    if size_px is not None:
        return size_px
    raise DatasetError(f"{path}: no image size (image_width and image_height, or imageSize): "
                       "give it to load_rig(..., size_px=(width, height)) or estim's --size-px")


def _pose(doc: dict, path: Path) -> np.ndarray:
    """T_world_cam from rvec/tvec or R/T (world -> camera); identity without either."""
    poses = []
    if "rvec" in doc or "tvec" in doc:
        rvec = _array(common.require(doc, "rvec", str(path)), f"{path}: rvec", count=(3,))
        tvec = _array(common.require(doc, "tvec", str(path)), f"{path}: tvec", count=(3,))
        poses.append(("rvec/tvec", common.pose_from_world_to_camera(rotation_from_rvec(rvec), tvec)))
    if "R" in doc or "T" in doc:
        R = common.rotation(_array(common.require(doc, "R", str(path)), f"{path}: R", (3, 3)), f"{path}: R")
        T = _array(common.require(doc, "T", str(path)), f"{path}: T", count=(3,))
        poses.append(("R/T", common.pose_from_world_to_camera(R, T)))
    if len(poses) == 2 and not np.allclose(poses[0][1], poses[1][1], rtol=0, atol=1e-9):
        raise DatasetError(f"{path}: rvec/tvec and R/T give different poses")
    return poses[0][1] if poses else np.eye(4)


def _camera_of(path: Path, doc: dict, size_px: tuple[int, int] | None) -> Camera:
    fisheye = doc.get("fisheye_model", 0)
    if fisheye not in (0, False, "0", "false"):
        raise DatasetError(f"{path}: fisheye_model = {fisheye!r}: the coefficients are OpenCV's fisheye "
                           "(equidistant) model, which estim's lens model (k1, k2, p1, p2, k3) cannot represent")
    found = _first(doc, _K_KEYS)
    if found is None:
        raise DatasetError(f"{path}: missing key 'camera_matrix' (keys: {', '.join(sorted(doc)) or 'none'})")
    K = _array(found[1], f"{path}: {found[0]}", (3, 3))
    found_d = _first(doc, _DIST_KEYS)
    dist = common.distortion(_array(found_d[1], f"{path}: {found_d[0]}"), f"{path}: {found_d[0]}") \
        if found_d else None
    return common.camera(path, K, _pose(doc, path), _size(doc, path, size_px), dist, path.stem)


def _stereo(paths: tuple[Path, ...], docs: list[dict], size_px: tuple[int, int] | None) -> list[Camera]:
    merged: dict[str, Any] = {}
    source: dict[str, Path] = {}
    for path, doc in zip(paths, docs):
        for key, value in doc.items():
            if key in merged and not _same(merged[key], value):
                raise DatasetError(f"{path}: {key} differs from {key} in {source[key]}")
            merged.setdefault(key, value)
            source.setdefault(key, path)
    where = " + ".join(str(p) for p in paths)
    for key in ("M1", "M2", "R", "T"):
        if key not in merged:
            raise DatasetError(f"{where}: OpenCV's stereo calibration needs M1, D1, M2, D2 (intrinsics) and R, T "
                               f"(extrinsics); missing {key}")
    size = _size(merged, source.get("image_width", source.get("imageSize", paths[0])), size_px)
    R = common.rotation(_array(merged["R"], f"{source['R']}: R", (3, 3)), f"{source['R']}: R")
    T = _array(merged["T"], f"{source['T']}: T", count=(3,))
    cams = []
    for i, T_world_cam in ((1, np.eye(4)), (2, common.pose_from_world_to_camera(R, T))):
        K = _array(merged[f"M{i}"], f"{source[f'M{i}']}: M{i}", (3, 3))
        dkey = f"D{i}"
        dist = common.distortion(_array(merged[dkey], f"{source[dkey]}: {dkey}"), f"{source[dkey]}: {dkey}") \
            if dkey in merged else None
        cams.append(common.camera(source[f"M{i}"], K, T_world_cam, size, dist, f"cam{i}"))
    return cams


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.all(np.asarray(a) == np.asarray(b)))
    return a == b


def read(paths: tuple[Path, ...], texts: list[str], formats: list[str],
         size_px: tuple[int, int] | None) -> tuple[list[Camera], str]:
    """The cameras of OpenCV files, and the format (``"opencv"`` or ``"opencv-stereo"``)."""
    docs = [filestorage.read(p, t) for p, t in zip(paths, texts)]
    if any(f == "opencv-stereo" for f in formats):
        other = [str(p) for p, f in zip(paths, formats) if f != "opencv-stereo"]
        if other:
            raise DatasetError(f"OpenCV stereo files (M1, D1, M2, D2, R, T) cannot be mixed with per-camera files: "
                               f"{', '.join(other)}")
        return _stereo(paths, docs, size_px), "opencv-stereo"
    return [_camera_of(p, d, size_px) for p, d in zip(paths, docs)], "opencv"


def _dumps(entries: list[tuple[str, Any]], xml: bool) -> str:
    return filestorage.dumps_xml(entries) if xml else filestorage.dumps_yaml(entries)


def dumps_camera(cam: Camera, *, xml: bool = False) -> str:
    """One camera's OpenCV file: image size, camera_matrix, distortion_coefficients, rvec, tvec."""
    K, rvec, tvec, (w, h), dist = cam.to_opencv()
    return _dumps([("image_width", w), ("image_height", h), ("camera_matrix", K),
                   ("distortion_coefficients", dist.reshape(5, 1)), ("rvec", rvec.reshape(3, 1)),
                   ("tvec", tvec.reshape(3, 1))], xml)


def dumps_stereo(rig: Rig, *, xml: bool = False) -> str:
    """A two-camera rig as OpenCV's stereo calibration keys in one file (M1 D1 M2 D2 R T + image size).

    The stereo file puts the world at camera 1: a rig whose first camera is not at
    the world origin, or whose cameras differ in image size, is refused.
    """
    if rig.n_cameras != 2:
        raise InvalidInputError(f"OpenCV's stereo file holds two cameras, the rig has {rig.n_cameras}")
    a, b = rig.cameras
    if not np.allclose(a.T_world_cam, np.eye(4), rtol=0, atol=1e-12):
        raise InvalidInputError("OpenCV's stereo file puts the world frame at camera 1, but the rig's first camera "
                                "is not at the world origin: save it as format='opencv' (one file per camera)")
    if a.size_px != b.size_px:
        raise InvalidInputError(f"OpenCV's stereo file has one image size; the cameras have {a.size_px} and "
                                f"{b.size_px}")
    T_b = common.inverse_rigid(b.T_world_cam)
    return _dumps([("image_width", a.width), ("image_height", a.height), ("M1", a.K),
                   ("D1", a.to_opencv()[4].reshape(1, 5)), ("M2", b.K), ("D2", b.to_opencv()[4].reshape(1, 5)),
                   ("R", T_b[:3, :3]), ("T", T_b[:3, 3].reshape(3, 1))], xml)
