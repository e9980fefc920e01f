"""Calibrated rigs from and to the ecosystem's files: OpenCV, ROS camera_info, Kalibr, estim's TOML.

`load_rig` reads one file or several (one per camera, or OpenCV's stereo pair),
telling the format from the content (`detect.detect_format`), and returns an
`estim.Rig`; `load_rig_file` returns the same with what the files say beyond the
cameras (Kalibr's time shifts). `save_rig` writes a rig in any of the formats.
Frames, names and the pose each format carries are in docs/conventions.md
("Rig and detection files").
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from estim.errors import DatasetError, InvalidInputError
from estim.geometry.camera import Camera, Rig
from estim.io.atomic import write_text_atomic
from estim.io.rigs import detect, kalibr, opencv, ros
from estim.io.rigs import toml as toml_format
from estim.io.rigs.common import RigFile, as_path, read_text, rig_from
from estim.validation import as_int

_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
RIG_SUFFIXES = (".toml", ".yml", ".yaml", ".xml", ".json")
FORMATS = ("toml", "opencv", "opencv-stereo", "ros", "kalibr")
PathLike = str | os.PathLike[str]


def load_rig_file(path_or_paths: PathLike | Sequence[PathLike], *, size_px: tuple[int, int] | None = None) -> RigFile:
    """Read a rig from calibration files, with the format and what else they hold.

    Parameters
    ----------
    path_or_paths : path or sequence of paths
        One file holding a whole rig (estim TOML, a Kalibr camchain, OpenCV's
        stereo file M1 D1 M2 D2 R T), or one file per camera (OpenCV FileStorage
        YAML/XML, ROS camera_info), or OpenCV's stereo pair as two files
        (``intrinsics.yml`` and ``extrinsics.yml``). All files must be of one format.
        A folder stands for its files of `RIG_SUFFIXES`, in name order (what
        `save_rig` writes for a per-camera format).
    size_px : (int, int), optional
        Image (width, height) [px] for files that carry no image size (OpenCV's
        stereo calibration sample writes none); a size in the file wins.

    Returns
    -------
    RigFile
        The rig (cameras in file order), its format, the paths, Kalibr's time shifts.
    """
    size_px = _check_size(size_px)
    if isinstance(path_or_paths, (str, os.PathLike)):
        paths = (as_path(path_or_paths),)
    elif isinstance(path_or_paths, Sequence) and path_or_paths:
        paths = tuple(as_path(p) for p in path_or_paths)
    else:
        raise DatasetError(f"load_rig needs a path or a non-empty list of paths, got {path_or_paths!r}")
    if len(paths) == 1 and paths[0].is_dir():
        folder = paths[0]
        paths = tuple(sorted(p for p in folder.iterdir() if p.suffix.lower() in RIG_SUFFIXES and p.is_file()))
        if not paths:
            raise DatasetError(f"{folder}: a folder without rig files ({', '.join(RIG_SUFFIXES)})")
    texts = [read_text(p) for p in paths]
    try:
        return _read(paths, texts, size_px)
    except RecursionError:  # the parsers and the readers recurse into nested lists and mappings
        raise DatasetError(f"{', '.join(map(str, paths))}: lists or mappings nested too deeply for a rig file") \
            from None


def _check_size(size_px: object) -> tuple[int, int] | None:
    """`size_px` as (width, height) of positive integers [px], or None; checked also when the files
    carry their own size (a wrong size is the user's mistake whether or not it is used)."""
    if size_px is None:
        return None
    items = size_px.tolist() if isinstance(size_px, np.ndarray) else size_px
    if not isinstance(items, (list, tuple)) or len(items) != 2:
        raise InvalidInputError(f"size_px must be (width, height) [px], got {size_px!r}")
    w, h = (as_int(v, "size_px") for v in items)
    if w < 1 or h < 1:
        raise InvalidInputError(f"size_px must be (width, height) > 0 [px], got {size_px!r}")
    return (w, h)


def _read(paths: tuple[Path, ...], texts: list[str], size_px: tuple[int, int] | None) -> RigFile:
    formats = [detect.detect_format(p, t) for p, t in zip(paths, texts)]
    family = {f if f != "opencv-stereo" else "opencv" for f in formats}
    if len(family) != 1:
        raise DatasetError("rig files of different formats cannot make one rig: "
                           + ", ".join(f"{p} ({f})" for p, f in zip(paths, formats)))
    fmt = formats[0]
    if fmt in ("toml", "kalibr") and len(paths) != 1:
        raise DatasetError(f"a {fmt} rig file holds the whole rig: give one file, got {len(paths)}")
    time_shift_s: dict[str, float] = {}
    if fmt == "toml":
        cameras = toml_format.read(paths[0], texts[0])
    elif fmt == "kalibr":
        cameras, time_shift_s = kalibr.read(paths[0], texts[0], size_px)
    elif fmt == "ros":
        cameras = ros.read(paths, texts)
    else:
        cameras, fmt = opencv.read(paths, texts, formats, size_px)
    return RigFile(rig_from(cameras, paths), fmt, paths, time_shift_s)


def load_rig(path_or_paths: PathLike | Sequence[PathLike], *, size_px: tuple[int, int] | None = None) -> Rig:
    """Read a rig from calibration files (see `load_rig_file`); a `StereoRig` for two cameras.

    Every malformed file raises `estim.errors.DatasetError` naming the file and the key.
    """
    return load_rig_file(path_or_paths, size_px=size_px).rig


def format_for(path: PathLike, format: str | None = None) -> str:
    """The format `save_rig` writes `path` in: `format` checked, or told by the suffix.

    ``.toml`` is ``"toml"``, ``.xml`` is ``"opencv"``; other suffixes (``.yml``,
    ``.yaml`` are several formats) need `format`. Raises `InvalidInputError`, so a
    command can check its output path before a long run.
    """
    path = as_path(path, "path")
    if format is not None:
        if format not in FORMATS:
            raise InvalidInputError(f"format must be one of {FORMATS}, got {format!r}")
        return format
    if path.suffix.lower() == ".toml":
        return "toml"
    if path.suffix.lower() == ".xml":
        return "opencv"
    raise InvalidInputError(f"cannot tell the rig format from {path.name!r}: pass format= one of {FORMATS}")


def save_rig(rig: Rig | Sequence[Camera], path: PathLike, format: str | None = None, *,
             overwrite: bool = False, time_shift_s: dict[str, float] | None = None) -> list[Path]:
    """Write `rig` to calibration files; return the files written.

    Parameters
    ----------
    rig : Rig or sequence of Camera
        The cameras to write.
    path : path
        The file; for a per-camera format (``"opencv"``, ``"ros"``) with more than
        one camera, a folder (created if missing) that receives ``<name>.yml`` for
        each camera (its name is the file's stem when read back). One camera's
        OpenCV file is XML for an ``.xml`` path, YAML otherwise.
    format : str, optional
        One of `FORMATS`; default from the suffix (``.toml``: ``"toml"``, ``.xml``:
        ``"opencv"``).
    overwrite : bool
        Replace existing files (otherwise `estim.errors.OutputExistsError`).
    time_shift_s : dict of str to float, optional
        Kalibr's ``timeshift_cam_imu`` per camera name [s] (`RigFile.time_shift_s`);
        written by the ``"kalibr"`` format only.

    Every format reads back (`load_rig`) to the same numbers; what a format
    cannot hold (skew in Kalibr, k3 in Kalibr's radtan, a first camera off the
    world origin in OpenCV's stereo file) is refused with `InvalidInputError`.
    """
    if not isinstance(rig, Rig):
        if isinstance(rig, Sequence) and rig and all(isinstance(c, Camera) for c in rig):
            rig = Rig(tuple(rig))
        else:
            raise InvalidInputError(f"rig must be an estim.Rig or a sequence of estim.Camera, got "
                                    f"{type(rig).__name__}")
    out = as_path(path, "path")
    fmt = format_for(out, format)
    if fmt == "toml":
        files = {out: toml_format.dumps(rig)}
    elif fmt == "kalibr":
        files = {out: kalibr.dumps(rig, time_shift_s)}
    elif fmt == "opencv-stereo":
        files = {out: opencv.dumps_stereo(rig, xml=out.suffix.lower() == ".xml")}
    else:
        xml = out.suffix.lower() == ".xml"
        dump = ros.dumps if fmt == "ros" else (lambda cam: opencv.dumps_camera(cam, xml=xml))
        if rig.n_cameras == 1 and out.suffix:
            files = {out: dump(rig.cameras[0])}
        elif out.suffix:
            raise InvalidInputError(f"format {fmt!r} writes one file per camera: for {rig.n_cameras} cameras give a "
                                    f"folder, not {out.name!r}")
        else:
            for cam in rig.cameras:
                if not _SAFE_NAME.fullmatch(cam.name):
                    raise InvalidInputError(f"camera name {cam.name!r} cannot name a file (letters, digits, . _ -)")
            out.mkdir(parents=True, exist_ok=True)
            files = {out / f"{cam.name}.yml": dump(cam) for cam in rig.cameras}
    return [write_text_atomic(p, text, overwrite=overwrite, what="rig file") for p, text in files.items()]


__all__ = ["FORMATS", "RigFile", "format_for", "load_rig", "load_rig_file", "save_rig"]
