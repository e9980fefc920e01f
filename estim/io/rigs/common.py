"""What every rig-file reader and writer shares: the text of a file, checked numbers, poses, the result.

A malformed file raises `estim.errors.DatasetError` whose message starts with the
file's path and names the key (``cam1.T_cn_cnm1``, ``camera_matrix``) that is
wrong. Files are read as UTF-8 with an optional byte-order mark; CRLF line ends
read as LF.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, EstimError
from estim.geometry.camera import Camera, Rig, StereoRig, opencv_dist5
from estim.io.text import read_text_file
from estim.typing import FloatArray

# How far from orthonormal a rotation read from a file may be: max |R^T R - I|.
# Calibration tools print 6 or more significant digits; a matrix further off is
# not a rotation and is refused rather than silently projected onto one.
ROTATION_TOL = 1e-6
MAX_RIG_FILE_BYTES = 16 * 1024 * 1024


@dataclass(frozen=True, eq=False)
class RigFile:
    """A rig read from calibration files, with what the files say beyond the cameras.

    Attributes
    ----------
    rig : Rig
        The cameras (a `StereoRig` for two), in the files' order.
    format : str
        One of ``"opencv"``, ``"opencv-stereo"``, ``"ros"``, ``"kalibr"``, ``"toml"``.
    paths : tuple of Path
        The files read.
    time_shift_s : dict of str to float
        Kalibr's ``timeshift_cam_imu`` per camera name [s] (``t_imu = t_cam + shift``);
        empty for formats that carry no clock offset.
    """

    rig: Rig
    format: str
    paths: tuple[Path, ...]
    time_shift_s: dict[str, float] = field(default_factory=dict)


def read_text(path: Path) -> str:
    """The text of a rig file (`estim.io.text.read_text_file`)."""
    return read_text_file(path, "rig file", MAX_RIG_FILE_BYTES)


def as_path(path: object, what: str = "rig file") -> Path:
    """`path` as a Path, or `DatasetError` naming what it should have been."""
    if isinstance(path, (str, os.PathLike)) and str(path):
        return Path(path)
    raise DatasetError(f"{what} must be a path, got {type(path).__name__} {path!r}")


def number(value: Any, where: str) -> float:
    """A finite float from a file's value (numbers or numeric text such as ``.Nan``)."""
    if isinstance(value, bool) or value is None:
        raise DatasetError(f"{where} = {value!r} is not a number")
    if isinstance(value, str):
        text = value.strip()
        low = text.lower().lstrip("+-")
        if low in (".nan", "nan", ".inf", "inf", "infinity"):
            raise DatasetError(f"{where} = {value!r} is not finite")
        try:
            value = float(text)
        except ValueError:
            raise DatasetError(f"{where} = {value!r} is not a number") from None
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise DatasetError(f"{where} = {value!r} is not a number")
    x = float(value)
    if not math.isfinite(x):
        raise DatasetError(f"{where} = {value!r} is not finite")
    return x


def integer(value: Any, where: str, *, min_value: int = 1) -> int:
    """An int >= `min_value` from a file's value (an integral float such as 640.0 too)."""
    x = number(value, where)
    if x != int(x) or x < min_value or abs(x) > 2**31:
        raise DatasetError(f"{where} = {value!r} is not an integer >= {min_value}")
    return int(x)


def numbers(value: Any, where: str, count: int | tuple[int, ...] | None = None) -> FloatArray:
    """A flat float array from a list of numbers, with `count` (one or several allowed) elements."""
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise DatasetError(f"{where} must be a list of numbers, got {type(value).__name__} {value!r}")
    flat = np.asarray(value, dtype=object).reshape(-1) if isinstance(value, np.ndarray) else _flatten(value, where)
    out = np.array([number(v, f"{where}[{i}]") for i, v in enumerate(flat)], dtype=float)
    allowed = (count,) if isinstance(count, int) else count
    if allowed is not None and out.size not in allowed:
        want = " or ".join(str(c) for c in allowed)
        raise DatasetError(f"{where} must hold {want} numbers, got {out.size}")
    return out


MAX_NUMBERS = 4096  # far more than any key of a rig file holds


def _flatten(value: list | tuple, where: str, out: list | None = None) -> list:
    out = [] if out is None else out
    for v in value:
        if isinstance(v, (list, tuple)):
            _flatten(v, where, out)
        else:
            out.append(v)
        if len(out) > MAX_NUMBERS:
            raise DatasetError(f"{where} holds more than {MAX_NUMBERS} numbers")
    return out


def matrix(value: Any, where: str, shape: tuple[int, int]) -> FloatArray:
    """A float matrix of `shape` from nested lists or a flat row-major list."""
    if isinstance(value, (list, tuple)) and value and all(isinstance(r, (list, tuple)) for r in value):
        rows = [len(r) for r in value]
        if len(value) != shape[0] or any(n != shape[1] for n in rows):
            raise DatasetError(f"{where} must be {shape[0]}x{shape[1]}, got rows of lengths {rows}")
    return numbers(value, where, shape[0] * shape[1]).reshape(shape)


def rotation(R: FloatArray, where: str) -> FloatArray:
    """`R` (3, 3) if it is a proper rotation to `ROTATION_TOL`, else `DatasetError` naming `where`."""
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if off > ROTATION_TOL or det <= 0:
        raise DatasetError(f"{where} is not a rotation: max |R^T R - I| = {off:.3g} (at most {ROTATION_TOL:g}), "
                           f"det R = {det:.6g}")
    return R


def rigid(T: FloatArray, where: str) -> FloatArray:
    """`T` (4, 4) if it is a rigid transform (rotation block, last row 0 0 0 1), else `DatasetError`."""
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise DatasetError(f"{where}: the last row of a 4x4 transform must be [0, 0, 0, 1], got {T[3].tolist()}")
    rotation(T[:3, :3], f"{where} (its rotation block)")
    return T


def inverse_rigid(T: FloatArray) -> FloatArray:
    """The inverse of a rigid transform (4, 4), by LU rather than [[R^T, -R^T t], [0, 1]].

    Files round their rotations (a 13-digit Kalibr rotation is orthonormal only to
    ~1e-9): the true inverse lets a transform read, inverted and inverted again on
    writing come back as the file's numbers to 1e-15 rather than to R R^T's error.
    """
    out = np.linalg.inv(T)
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def pose_from_world_to_camera(R_cam_world: FloatArray, t_cam_world: FloatArray) -> FloatArray:
    """`T_world_cam` (4, 4) from the world -> camera rotation (3, 3) and translation (3,) [m]."""
    T = np.eye(4)
    T[:3, :3] = R_cam_world
    T[:3, 3] = t_cam_world
    return inverse_rigid(T)


def distortion(value: Any, where: str) -> FloatArray | None:
    """OpenCV distortion coefficients from a file as estim's (k1, k2, p1, p2, k3)."""
    d = numbers(value, where)
    try:
        return opencv_dist5(d, where)
    except EstimError as exc:
        raise DatasetError(str(exc)) from None


def camera(path: Path, K: FloatArray, T_world_cam: FloatArray, size_px: tuple[int, int],
           dist: FloatArray | None, name: str) -> Camera:
    """An `estim.Camera`, with the camera's own complaint (a bad K, ...) reported against the file."""
    try:
        return Camera(K, T_world_cam, size_px, dist, name)
    except EstimError as exc:
        raise DatasetError(f"{path}: camera {name!r}: {exc}") from None


def rig_from(cameras: list[Camera], paths: tuple[Path, ...]) -> Rig:
    """A `StereoRig` for two cameras, an `estim.Rig` otherwise; errors name the files."""
    where = ", ".join(str(p) for p in paths)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise DatasetError(f"{where}: camera names must be distinct, got {names}")
    try:
        return StereoRig(cameras[0], cameras[1]) if len(cameras) == 2 else Rig(tuple(cameras))
    except EstimError as exc:
        posed = "" if "baseline" not in str(exc) else (" (does each file give its camera's pose? A camera without "
                                                       "one sits at the world origin: docs/conventions.md)")
        raise DatasetError(f"{where}: {exc}{posed}") from None


def mapping(value: Any, where: str) -> dict:
    """`value` if it is a mapping (a YAML/TOML table), else `DatasetError`."""
    if not isinstance(value, dict):
        raise DatasetError(f"{where} must be a mapping of keys, got {type(value).__name__}")
    return value


def require(d: dict, key: str, where: str) -> Any:
    """``d[key]``, or `DatasetError` naming the missing key and the keys there are."""
    if key not in d:
        have = ", ".join(sorted(map(str, d))) or "none"
        raise DatasetError(f"{where}: missing key {key!r} (keys: {have})")
    return d[key]


def fmt(x: float) -> str:
    """A float as the shortest text that reads back as the same float (Python's repr)."""
    return repr(float(x))


def yaml_float(x: float) -> str:
    """A float as YAML 1.1 plain text that PyYAML (Kalibr's, ROS's reader) reads back as that float.

    Python's repr writes ``1e-05``, which YAML 1.1 resolves as a string: a ``.0``
    goes before the exponent (``1.0e-05``).
    """
    r = repr(float(x))
    if "e" in r and "." not in r:
        r = r.replace("e", ".0e", 1)
    return r


def yaml_list(values: np.ndarray) -> str:
    """A flow sequence ``[a, b, ...]`` of `yaml_float` numbers."""
    return "[" + ", ".join(yaml_float(v) for v in np.asarray(values, dtype=float).reshape(-1)) + "]"
