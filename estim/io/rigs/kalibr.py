"""Kalibr camchain YAML (``camchain.yaml``, ``camchain-imucam.yaml``): a whole rig in one file.

Top-level keys ``cam0``, ``cam1``, ..., each with ``camera_model`` (``pinhole``),
``intrinsics`` ``[fu, fv, pu, pv]`` [px], ``distortion_model`` (``radtan``: k1, k2,
r1, r2, which are OpenCV's k1, k2, p1, p2 with k3 = 0; or ``none``),
``distortion_coeffs``, ``resolution`` ``[width, height]`` [px], and for n >= 1
``T_cn_cnm1`` (4x4): the transform taking camera n-1 coordinates into camera
n's, ``p_cn = T_cn_cnm1 p_cnm1``. ``timeshift_cam_imu`` [s] (``t_imu = t_cam +
shift``) is returned per camera. Keys estim does not use (``T_cam_imu``,
``rostopic``, ``cam_overlaps``) are ignored.

The world frame is cam0's unless cam0 carries ``T_world_cam`` (4x4, camera ->
world [m], estim's extension, written by `dumps` when cam0 is not at the origin).
The cameras are named by their keys.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, InvalidInputError
from estim.geometry.camera import Camera, Rig
from estim.io.rigs import common, filestorage

_CAM_KEY = re.compile(r"cam(\d+)\Z")


def looks_like(doc: Any) -> bool:
    """True for a YAML document whose ``cam0`` is a mapping with ``intrinsics``."""
    return isinstance(doc, dict) and isinstance(doc.get("cam0"), dict) and "intrinsics" in doc["cam0"]


def _camera(path: Path, key: str, c: dict, T_world_cam: np.ndarray,
            size_px: tuple[int, int] | None) -> Camera:
    where = f"{path}: {key}"
    model = c.get("camera_model", "pinhole")
    if model != "pinhole":
        raise DatasetError(f"{where}.camera_model = {model!r}: estim's cameras are pinhole")
    fu, fv, pu, pv = common.numbers(common.require(c, "intrinsics", where), f"{where}.intrinsics", 4)
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    dmodel = c.get("distortion_model", "none")
    if dmodel == "radtan":
        d = common.numbers(common.require(c, "distortion_coeffs", where), f"{where}.distortion_coeffs", 4)
        dist = np.concatenate([d, [0.0]])
    elif dmodel == "none":
        dist = None
    else:
        raise DatasetError(f"{where}.distortion_model = {dmodel!r}: estim's lens model is OpenCV's k1, k2, p1, p2, "
                           "k3, so it reads radtan (or none), not equidistant or fov")
    if "resolution" in c:
        res = common.numbers(c["resolution"], f"{where}.resolution", 2)
        size = (common.integer(res[0], f"{where}.resolution[0]"), common.integer(res[1], f"{where}.resolution[1]"))
    elif size_px is not None:
        size = size_px
    else:
        raise DatasetError(f"{where}: missing key 'resolution' ([width, height] px)")
    return common.camera(path, K, T_world_cam, size, dist, key)


def read(path: Path, text: str, size_px: tuple[int, int] | None) -> tuple[list[Camera], dict[str, float]]:
    """The cameras of a camchain, and ``timeshift_cam_imu`` [s] per camera that has one."""
    doc = common.mapping(filestorage.read_yaml(path, text), f"{path}: the top level")
    keys = [k for k in doc if isinstance(k, str) and _CAM_KEY.match(k)]
    numbers = sorted(int(_CAM_KEY.match(k).group(1)) for k in keys)
    if numbers != list(range(len(numbers))) or not numbers:
        raise DatasetError(f"{path}: a camchain's cameras are cam0, cam1, ... without gaps; got {sorted(keys)}")
    cams: list[Camera] = []
    shifts: dict[str, float] = {}
    T_world_prev = np.eye(4)
    for n in numbers:
        key = f"cam{n}"
        where = f"{path}: {key}"
        c = common.mapping(doc[key], where)
        if n == 0:
            T_world = np.eye(4) if "T_world_cam" not in c else common.rigid(
                common.matrix(c["T_world_cam"], f"{where}.T_world_cam", (4, 4)), f"{where}.T_world_cam")
        else:
            if "T_world_cam" in c:
                raise DatasetError(f"{where}: T_world_cam is read for cam0 only; cam{n}'s pose is T_cn_cnm1's")
            T_cn_cnm1 = common.rigid(common.matrix(common.require(c, "T_cn_cnm1", where), f"{where}.T_cn_cnm1",
                                                   (4, 4)), f"{where}.T_cn_cnm1")
            # T_world_cn = T_world_cnm1 T_cnm1_cn
            T_world = T_world_prev @ common.inverse_rigid(T_cn_cnm1)
        cams.append(_camera(path, key, c, T_world, size_px))
        if "timeshift_cam_imu" in c:
            shifts[key] = common.number(c["timeshift_cam_imu"], f"{where}.timeshift_cam_imu")
        T_world_prev = T_world
    return cams, shifts


def dumps(rig: Rig, time_shift_s: dict[str, float] | None = None) -> str:
    """A rig as a Kalibr camchain; cameras become cam0, cam1, ... in rig order.

    Kalibr's pinhole has no skew and radtan no k3: a camera with either is
    refused (`InvalidInputError`). `time_shift_s` (camera name -> [s]) writes
    ``timeshift_cam_imu``.
    """
    shifts = dict(time_shift_s or {})
    lines = ["# Kalibr camchain written by estim: frames in docs/conventions.md (\"Rig and detection files\")"]
    prev = None
    for n, cam in enumerate(rig.cameras):
        K, _, _, (w, h), dist = cam.to_opencv()
        if K[0, 1] != 0:
            raise InvalidInputError(f"camera {cam.name!r} has skew {K[0, 1]:g}: Kalibr's pinhole has none")
        if dist[4] != 0:
            raise InvalidInputError(f"camera {cam.name!r} has k3 = {dist[4]:g}: Kalibr's radtan has no k3")
        lines.append(f"cam{n}:")
        if n == 0 and not np.array_equal(cam.T_world_cam, np.eye(4)):
            lines.append("  T_world_cam:")
            lines += [f"  - {common.yaml_list(row)}" for row in cam.T_world_cam]
        if prev is not None:
            lines.append("  T_cn_cnm1:")
            lines += [f"  - {common.yaml_list(row)}" for row in common.inverse_rigid(cam.T_world_cam) @ prev.T_world_cam]
            lines.append(f"  cam_overlaps: [{n - 1}]")
        lines += ["  camera_model: pinhole", f"  distortion_coeffs: {common.yaml_list(dist[:4])}",
                  "  distortion_model: radtan", f"  intrinsics: {common.yaml_list([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])}",
                  f"  resolution: [{w}, {h}]", f"  rostopic: /cam{n}/image_raw"]
        if cam.name in shifts:
            lines.append(f"  timeshift_cam_imu: {common.yaml_float(shifts[cam.name])}")
        prev = cam
    return "\n".join(lines) + "\n"
