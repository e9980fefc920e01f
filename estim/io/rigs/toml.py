"""estim's own rig file: TOML a person can read and edit (docs/conventions.md).

::

    format = "estim.rig"
    version = 1

    [[cameras]]
    name = "left"
    size_px = [640, 480]                      # (width, height) [px]
    K = [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]]
    dist = [-0.1, 0.01, 0.0, 0.0, 0.0]        # OpenCV k1, k2, p1, p2, k3; omitted: none
    T_world_cam = [[1.0, 0.0, 0.0, 0.0], ...] # 4x4, camera -> world [m]

Numbers are written with Python's shortest round-trip repr, so a rig saved and
read back has the same floats.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from estim.errors import DatasetError
from estim.geometry.camera import Camera, Rig
from estim.io.rigs import common

FORMAT_NAME = "estim.rig"
VERSION = 1


def looks_like(text: str) -> bool:
    """True when `text` parses as TOML with a ``[[cameras]]`` array or estim's format name."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    return doc.get("format") == FORMAT_NAME or isinstance(doc.get("cameras"), list)


def read(path: Path, text: str) -> list[Camera]:
    """The cameras of an estim rig TOML file."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(f"{path}: not valid TOML: {exc}") from None
    fmt = doc.get("format", FORMAT_NAME)
    if fmt != FORMAT_NAME:
        raise DatasetError(f"{path}: format = {fmt!r}, expected {FORMAT_NAME!r}")
    version = doc.get("version", VERSION)
    if version != VERSION:
        raise DatasetError(f"{path}: version = {version!r}; this estim reads version {VERSION}")
    cams = common.require(doc, "cameras", str(path))
    if not isinstance(cams, list) or not cams:
        raise DatasetError(f"{path}: cameras must be a non-empty array of tables ([[cameras]])")
    out = []
    for i, c in enumerate(cams):
        where = f"{path}: cameras[{i}]"
        c = common.mapping(c, where)
        unknown = sorted(set(c) - {"name", "size_px", "K", "dist", "T_world_cam"})
        if unknown:
            raise DatasetError(f"{where}: unknown keys {unknown} (expected name, size_px, K, dist, T_world_cam)")
        name = c.get("name", f"cam{i}")
        if not isinstance(name, str) or not name:
            raise DatasetError(f"{where}.name = {name!r} is not a non-empty string")
        size = common.numbers(common.require(c, "size_px", where), f"{where}.size_px", 2)
        size_px = (common.integer(size[0], f"{where}.size_px[0]"), common.integer(size[1], f"{where}.size_px[1]"))
        K = common.matrix(common.require(c, "K", where), f"{where}.K", (3, 3))
        dist = common.distortion(c["dist"], f"{where}.dist") if "dist" in c else None
        T = common.rigid(common.matrix(common.require(c, "T_world_cam", where), f"{where}.T_world_cam", (4, 4)),
                         f"{where}.T_world_cam")
        out.append(common.camera(path, K, T, size_px, dist, name))
    return out


def _toml_string(s: str) -> str:
    # JSON's escapes (\" \\ \n \uXXXX ...) are TOML's; DEL must be escaped in TOML too
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007F")


def _row(values: np.ndarray) -> str:
    return "[" + ", ".join(common.fmt(v) for v in values) + "]"


def _rows(M: np.ndarray) -> str:
    return "[" + ", ".join(_row(r) for r in M) + "]"


def dumps(rig: Rig) -> str:
    """The TOML text of `rig`."""
    lines = ["# estim rig: frames and units in docs/conventions.md (\"Rig and detection files\")",
             f"format = \"{FORMAT_NAME}\"", f"version = {VERSION}", ""]
    for cam in rig.cameras:
        lines += ["[[cameras]]", f"name = {_toml_string(cam.name)}", f"size_px = [{cam.width}, {cam.height}]",
                  f"K = {_rows(cam.K)}"]
        if cam.dist is not None:
            lines.append(f"dist = {_row(cam.dist)}")
        lines += [f"T_world_cam = {_rows(cam.T_world_cam)}", ""]
    return "\n".join(lines)
