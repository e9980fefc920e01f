"""ROS ``camera_info`` YAML, as camera_calibration_parsers reads and writes it, one file per camera.

Keys: ``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``
(``{rows: 3, cols: 3, data: [...]}``, row-major), ``distortion_model``
(``plumb_bob``, 5 coefficients, or ``rational_polynomial``, 8 with k4..k6 zero),
``distortion_coefficients`` (``{rows: 1, cols: n, data}``), ``rectification_matrix``
and ``projection_matrix`` (stereo rectification, which estim does not use: the
camera projects with ``camera_matrix`` and its distortion).

camera_info has no pose. estim reads it from an extra key ``T_world_cam`` in the
same layout (``{rows: 4, cols: 4, data: [...]}``, camera -> world [m], the
convention of docs/conventions.md), which ROS's own parser ignores. Without it, a
stereo pair from ROS's stereo calibration (two files, left then right) is posed
from its rectification and projection matrices (world = the left camera), and
any other camera's frame is the world's. The camera's name is ``camera_name``,
else the file's stem.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError
from estim.geometry.camera import Camera
from estim.io.rigs import common, filestorage

_MODELS = {"plumb_bob": (5, 4), "rational_polynomial": (8,), "": (0, 4, 5, 8)}


def looks_like(doc: Any) -> bool:
    """True for a YAML document with camera_info's ``camera_matrix: {rows, cols, data}``."""
    return isinstance(doc, dict) and isinstance(doc.get("camera_matrix"), dict) \
        and "data" in doc["camera_matrix"]


def _matrix(doc: dict, key: str, path: Path, shape: tuple[int, int]) -> np.ndarray:
    where = f"{path}: {key}"
    m = common.mapping(common.require(doc, key, str(path)), where)
    rows = common.integer(common.require(m, "rows", where), f"{where}.rows")
    cols = common.integer(common.require(m, "cols", where), f"{where}.cols")
    if (rows, cols) != shape:
        raise DatasetError(f"{where}: rows x cols = {rows} x {cols}, expected {shape[0]} x {shape[1]}")
    return common.numbers(common.require(m, "data", where), f"{where}.data", rows * cols).reshape(shape)


def _distortion(doc: dict, path: Path) -> np.ndarray | None:
    model = doc.get("distortion_model", "")
    where = f"{path}: distortion_model"
    if not isinstance(model, str) or model not in _MODELS:
        raise DatasetError(f"{where} = {model!r}: estim's lens model is OpenCV's k1, k2, p1, p2, k3, so it reads "
                           "plumb_bob and rational_polynomial with k4..k6 zero (not equidistant or fisheye)")
    if "distortion_coefficients" not in doc:
        return None
    d = common.mapping(doc["distortion_coefficients"], f"{path}: distortion_coefficients")
    data = common.numbers(common.require(d, "data", f"{path}: distortion_coefficients"),
                          f"{path}: distortion_coefficients.data")
    if data.size == 0:
        return None
    if data.size not in _MODELS[model]:
        raise DatasetError(f"{path}: distortion_coefficients.data holds {data.size} numbers; {model or 'the model'} "
                           f"has {' or '.join(map(str, _MODELS[model]))}")
    return common.distortion(data, f"{path}: distortion_coefficients.data")


def _stereo_pose(docs: list[dict], paths: tuple[Path, ...]) -> np.ndarray | None:
    """T_world_cam of the right camera of a ROS stereo pair (world = the left camera), or None.

    ROS's stereo calibration (OpenCV's stereoRectify) writes R_i (``rectification_matrix``:
    camera i -> its rectified frame) and P_i (``projection_matrix``), whose last column for
    the right camera is ``P_r[:, 3] = [fx' Tx, fy' Ty, 0]``: the rectified right camera sits at
    ``-(Tx, Ty, 0)`` in the rectified left frame. So ``p_r = R_r^T (R_l p_l + (Tx, Ty, 0))``.
    """
    if len(docs) != 2 or any("T_world_cam" in d for d in docs):
        return None
    try:
        R_l, R_r = (_matrix(d, "rectification_matrix", p, (3, 3)) for d, p in zip(docs, paths))
        P_l, P_r = (_matrix(d, "projection_matrix", p, (3, 4)) for d, p in zip(docs, paths))
    except DatasetError:
        return None
    if P_r[0, 3] == 0 and P_r[1, 3] == 0 or P_l[0, 3] != 0 or P_l[1, 3] != 0:
        return None
    common.rotation(R_l, f"{paths[0]}: rectification_matrix")
    common.rotation(R_r, f"{paths[1]}: rectification_matrix")
    t = np.array([P_r[0, 3] / P_r[0, 0], P_r[1, 3] / P_r[1, 1], 0.0])
    T_r_l = np.eye(4)
    T_r_l[:3, :3] = R_r.T @ R_l
    T_r_l[:3, 3] = R_r.T @ t
    return common.inverse_rigid(T_r_l)


def read(paths: tuple[Path, ...], texts: list[str]) -> list[Camera]:
    """The cameras of ROS camera_info files, one per file.

    A pose is ``T_world_cam`` where a file has one. Two files without it that are
    a ROS stereo pair (left, right: the right projection matrix holds the
    baseline) put the world at the left camera and the right camera where the
    rectification says; any other file without it sits at the world origin.
    """
    docs = [common.mapping(filestorage.read_yaml(p, t), f"{p}: the top level") for p, t in zip(paths, texts)]
    right = _stereo_pose(docs, paths)
    cams = []
    for i, (path, doc) in enumerate(zip(paths, docs)):
        size = (common.integer(common.require(doc, "image_width", str(path)), f"{path}: image_width"),
                common.integer(common.require(doc, "image_height", str(path)), f"{path}: image_height"))
        name = doc.get("camera_name") or path.stem
        if not isinstance(name, str):
            raise DatasetError(f"{path}: camera_name = {name!r} is not a string")
        K = _matrix(doc, "camera_matrix", path, (3, 3))
        if "T_world_cam" in doc:
            T = common.rigid(_matrix(doc, "T_world_cam", path, (4, 4)), f"{path}: T_world_cam")
        else:
            T = right if (right is not None and i == 1) else np.eye(4)
        cams.append(common.camera(path, K, T, size, _distortion(doc, path), name))
    return cams


def _block(key: str, M: np.ndarray) -> list[str]:
    return [f"{key}:", f"  rows: {M.shape[0]}", f"  cols: {M.shape[1]}", f"  data: {common.yaml_list(M)}"]


def dumps(cam: Camera) -> str:
    """One camera as ROS camera_info YAML, with its pose as ``T_world_cam``."""
    K, _, _, (w, h), dist = cam.to_opencv()
    P = np.hstack([K, np.zeros((3, 1))])
    lines = [f"image_width: {w}", f"image_height: {h}", f"camera_name: {_yaml_string(cam.name)}",
             *_block("camera_matrix", K), "distortion_model: plumb_bob",
             *_block("distortion_coefficients", dist.reshape(1, 5)), *_block("rectification_matrix", np.eye(3)),
             *_block("projection_matrix", P),
             "# estim: the camera's pose, camera -> world [m] (camera_info has none; docs/conventions.md)",
             *_block("T_world_cam", cam.T_world_cam)]
    return "\n".join(lines) + "\n"


def _yaml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
