"""Detection files from a user's own detector: pixels per camera, or 3-D points (CSV or Parquet).

Two layouts (docs/conventions.md, "Rig and detection files"), told by the header:

- pixels, long format, one row per detection: ``t_s, camera, u_px, v_px[, sigma_px]``.
  Each camera keeps its own clock: `PixelDetections` holds every camera's stamps
  as they are, and `PixelDetections.pixel_track` puts them on common frames only
  when asked (cameras that share a clock);
- 3-D points: ``t_s, x_m, y_m, z_m[, shot_id]``, as `PointDetections`: one
  `estim.PointTrack` per shot.

Columns may come in any order; names are exact (units in the name: ``t_s`` is
seconds, ``x_m`` metres). Rows of one camera (or shot) must have strictly
increasing ``t_s``. A CSV is UTF-8, with or without a byte-order mark, LF or CRLF.
Every problem (an empty file, a wrong or mixed-unit header, a missing or
non-finite value, a repeated or out-of-order row, an unknown camera, a shot of a points
file spanning over 100 m, so not in metres) raises
`estim.errors.DatasetError` naming the file and the line (CSV; the header is
line 1) or row (Parquet, from 1).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, InvalidInputError
from estim.geometry.camera import Rig
from estim.io.dataset import pixel_track
from estim.io.text import read_text_file
from estim.tracks import PixelTrack, PointTrack
from estim.typing import FloatArray
from estim.validation import as_float_array, readonly_copy

PIXEL_COLUMNS = ("t_s", "camera", "u_px", "v_px")
POINT_COLUMNS = ("t_s", "x_m", "y_m", "z_m")
OPTIONAL = {"pixels": ("sigma_px",), "points": ("shot_id",)}
MAX_DETECTION_FILE_BYTES = 2 * 1024**3
MAX_FLIGHT_SPAN_M = 100.0  # a points file's shot larger than this is not in metres (millimetres, most likely)
# A column that names a quantity of the layouts in another unit (t_ms, x_mm, u, ...).
_UNIT = re.compile(r"(t|time|x|y|z|u|v|sigma)(_[a-z]+)?\Z")


@dataclass(frozen=True, eq=False)
class CameraDetections:
    """One camera's detections on its own clock.

    Attributes
    ----------
    name : str
        The camera's name (the ``camera`` column).
    t_s : array, shape (n,)
        Stamps [s] on this camera's clock, strictly increasing.
    uv_px : array, shape (n, 2)
        Pixels (u, v) [px].
    sigma_px : array, shape (n,) or None
        Per-detection standard deviation [px] when the file has ``sigma_px``.
    """

    name: str
    t_s: FloatArray
    uv_px: FloatArray
    sigma_px: FloatArray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InvalidInputError(f"a camera's name must be a non-empty string, got {self.name!r}")
        t = as_float_array(self.t_s, f"{self.name}: t_s", (None,))
        if (np.diff(t) <= 0).any():
            raise InvalidInputError(f"{self.name}: t_s must increase strictly (index "
                                    f"{int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1})")
        uv = as_float_array(self.uv_px, f"{self.name}: uv_px", (t.size, 2))
        sigma = None
        if self.sigma_px is not None:
            sigma = as_float_array(self.sigma_px, f"{self.name}: sigma_px", (t.size,))
            if (sigma <= 0).any():
                raise InvalidInputError(f"{self.name}: sigma_px must be > 0")
            sigma = readonly_copy(sigma)
        object.__setattr__(self, "t_s", readonly_copy(t))
        object.__setattr__(self, "uv_px", readonly_copy(uv))
        object.__setattr__(self, "sigma_px", sigma)

    def __len__(self) -> int:
        return self.t_s.shape[0]


@dataclass(frozen=True, eq=False)
class PixelDetections:
    """Pixel detections of n cameras, each on its own clock (`CameraDetections` in order)."""

    cameras: tuple[CameraDetections, ...]
    path: Path | None = None

    def __post_init__(self) -> None:
        cams = self.cameras
        if isinstance(cams, (CameraDetections, str, bytes)) or not hasattr(cams, "__iter__"):
            raise InvalidInputError(f"cameras must be a sequence of CameraDetections, got {type(cams).__name__}")
        cams = tuple(cams)
        for i, c in enumerate(cams):
            if not isinstance(c, CameraDetections):
                raise InvalidInputError(f"cameras[{i}] must be a CameraDetections, got {type(c).__name__}")
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            raise InvalidInputError(f"camera names must be distinct, got {names}")
        object.__setattr__(self, "cameras", cams)

    @classmethod
    def from_track(cls, rig: Rig, track: PixelTrack) -> PixelDetections:
        """The detections of a synchronised `track` (N, n, 2) of `rig`'s cameras; NaN frames dropped."""
        if not isinstance(rig, Rig) or not isinstance(track, PixelTrack) or track.n_cameras != rig.n_cameras:
            raise InvalidInputError("from_track needs an estim.Rig and a PixelTrack of as many cameras")
        cams = []
        for k, name in enumerate(rig.names):
            seen = ~np.isnan(track.uv_px[:, k]).any(axis=1)
            cams.append(CameraDetections(name, track.t_s[seen], track.uv_px[seen, k]))
        return cls(tuple(cams))

    @property
    def names(self) -> tuple[str, ...]:
        """The cameras' names, in order."""
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> CameraDetections:
        """The detections of the camera called `name`."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise DatasetError(f"{self.path}: no detections of camera {name!r} (cameras: {', '.join(self.names)})")

    def pixel_track(self, rig: Rig, tol_s: float = 1e-9) -> PixelTrack:
        """The detections on common frames, for cameras that share a clock.

        The frames are the union of all cameras' stamps, stamps closer than
        `tol_s` [s] being one frame; a camera without a detection at a frame holds
        NaN there. Columns follow `rig`'s cameras; every camera of the file must
        be in the rig (a rig camera absent from the file is NaN throughout). A
        `StereoTrack` for two cameras; ``sigma_px`` is not carried (a track has none).
        """
        unknown = [n for n in self.names if n not in rig.names]
        if unknown:
            raise DatasetError(f"{self.path}: cameras {unknown} are not in the rig (cameras: {', '.join(rig.names)})")
        stamps = np.unique(np.concatenate([c.t_s for c in self.cameras]))
        if stamps.size:
            keep = np.concatenate([[True], np.diff(stamps) > tol_s])
            stamps = stamps[keep]
        uv = np.full((stamps.size, rig.n_cameras, 2), np.nan)
        for c in self.cameras:
            k = rig.names.index(c.name)
            idx = np.clip(np.searchsorted(stamps, c.t_s - tol_s), 0, max(stamps.size - 1, 0))
            if np.unique(idx).size != idx.size:
                raise DatasetError(f"{self.path}: camera {c.name!r} has two detections within tol_s = {tol_s:g} s")
            uv[idx, k] = c.uv_px
        return pixel_track(stamps, uv)


@dataclass(frozen=True, eq=False)
class PointDetections:
    """3-D detections, one `estim.PointTrack` per shot (``shot_id``; one shot ``""`` without the column)."""

    tracks: dict[str, PointTrack]
    path: Path | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.tracks, dict) or not self.tracks:
            raise InvalidInputError(f"tracks must be a non-empty dict shot_id -> PointTrack, got {self.tracks!r}")
        for k, v in self.tracks.items():
            if not isinstance(k, str) or not isinstance(v, PointTrack):
                raise InvalidInputError(f"tracks must map shot ids (str) to PointTrack, got {k!r}: "
                                        f"{type(v).__name__}")
        object.__setattr__(self, "tracks", dict(self.tracks))

    @property
    def shot_ids(self) -> tuple[str, ...]:
        """The shots, in the file's order."""
        return tuple(self.tracks)

    @property
    def track(self) -> PointTrack:
        """The one track of a file with one shot."""
        if len(self.tracks) != 1:
            raise DatasetError(f"{self.path} holds {len(self.tracks)} shots: pick one from .tracks")
        return next(iter(self.tracks.values()))


# ---------------------------------------------------------------------------------------------- reading
def _read_csv(path: Path) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """The header and ``(where, fields)`` rows of a CSV file."""
    text = read_text_file(path, "detection file", MAX_DETECTION_FILE_BYTES)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
        rows = []
        for fields in reader:
            if not fields or all(not f.strip() for f in fields):
                continue
            rows.append((f"{path}, line {reader.line_num}", fields))
    except csv.Error as exc:
        raise DatasetError(f"{path}, line {reader.line_num}: {exc}") from None
    return [h.strip() for h in header], rows


def _read_parquet(path: Path) -> tuple[list[str], list[tuple[str, list[Any]]]]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise DatasetError(f"{path}: reading Parquet needs pyarrow (pip install pyarrow)") from None
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except Exception as exc:  # noqa: BLE001 - pyarrow raises its own ArrowInvalid / OSError for a damaged file
        raise DatasetError(f"{path}: not a readable Parquet file: {exc}") from None
    header = [str(n) for n in table.column_names]
    columns = [table.column(i).to_pylist() for i in range(table.num_columns)]
    rows = [(f"{path}, row {i + 1}", [col[i] for col in columns]) for i in range(table.num_rows)]
    return header, rows


def _layout(path: Path, header: list[str]) -> str:
    names = set(header)
    if len(names) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise DatasetError(f"{path}, line 1: columns {dup} appear twice")
    for layout, required in (("pixels", PIXEL_COLUMNS), ("points", POINT_COLUMNS)):
        if set(required) <= names:
            extra = sorted(names - set(required) - set(OPTIONAL[layout]))
            if extra:
                raise DatasetError(f"{path}, line 1: unknown columns {extra}; {layout} files have "
                                   f"{', '.join(required)}[, {', '.join(OPTIONAL[layout])}]")
            return layout
    wrong_units = [h for h in header if _UNIT.match(h) and h not in PIXEL_COLUMNS + POINT_COLUMNS + ("sigma_px",)]
    hint = (f" (mixed or other units: {wrong_units}; estim reads seconds t_s, metres x_m y_m z_m, pixels "
            "u_px v_px sigma_px)") if wrong_units else ""
    raise DatasetError(f"{path}, line 1: header {header} is neither pixels ({', '.join(PIXEL_COLUMNS)}[, sigma_px]) "
                       f"nor points ({', '.join(POINT_COLUMNS)}[, shot_id]){hint}")


def _number(value: Any, column: str, where: str) -> float:
    if value is None or (isinstance(value, str) and not value.strip()):
        raise DatasetError(f"{where}: {column} is missing")
    if isinstance(value, bool):
        raise DatasetError(f"{where}: {column} = {value!r} is not a number")
    try:
        x = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {column} = {value!r} is not a number") from None
    if not math.isfinite(x):
        raise DatasetError(f"{where}: {column} = {value!r} is not finite")
    return x


def _text(value: Any, column: str, where: str) -> str:
    if value is None or not str(value).strip():
        raise DatasetError(f"{where}: {column} is missing")
    return str(value).strip()


def _grouped(path: Path, header: list[str], rows: list[tuple[str, list[Any]]], key: str | None,
             columns: tuple[str, ...]) -> dict[str, tuple[list[float], list[list[float]], list[str]]]:
    """Rows grouped by `key` (camera or shot; one group without it) in first-appearance order, checked."""
    index = {h: i for i, h in enumerate(header)}
    groups: dict[str, tuple[list[float], list[list[float]], list[str]]] = {}
    for where, fields in rows:
        if len(fields) != len(header):
            raise DatasetError(f"{where}: {len(fields)} fields, the header has {len(header)}")
        group = _text(fields[index[key]], key, where) if key is not None and key in index else ""
        t = _number(fields[index["t_s"]], "t_s", where)
        values = [_number(fields[index[c]], c, where) for c in columns]
        ts, vs, wheres = groups.setdefault(group, ([], [], []))
        if ts and t <= ts[-1]:
            what = f"{key} {group!r}" if key is not None and group else "the file"
            kind = "repeats" if t == ts[-1] else "is before"
            raise DatasetError(f"{where}: t_s = {t!r} {kind} the previous row of {what} ({wheres[-1]}): rows of one "
                               f"{key or 'file'} must have strictly increasing t_s")
        ts.append(t)
        vs.append(values)
        wheres.append(where)
    if not groups:
        raise DatasetError(f"{path}: a header but no rows")
    return groups


def load_detections(path: str | os.PathLike[str], rig: Rig | None = None) -> PixelDetections | PointDetections:
    """Read a detection file (CSV, or Parquet for a ``.parquet`` / ``.pq`` suffix).

    Parameters
    ----------
    path : path
        The file.
    rig : Rig, optional
        For pixel files: every ``camera`` must name one of its cameras (an unknown
        name is refused at its first row), and the cameras come in the rig's order.

    Returns
    -------
    PixelDetections or PointDetections
        As the header says (see the module's docstring).
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise DatasetError(f"path must be a path, got {type(path).__name__} {path!r}")
    if rig is not None and not isinstance(rig, Rig):
        raise InvalidInputError(f"rig must be an estim.Rig (or None), got {type(rig).__name__}")
    path = Path(path)
    header, rows = _read_parquet(path) if path.suffix.lower() in (".parquet", ".pq") else _read_csv(path)
    layout = _layout(path, header)
    if layout == "points":
        groups = _grouped(path, header, rows, "shot_id", ("x_m", "y_m", "z_m"))
        for g, (_, v, wheres) in groups.items():
            span = float(np.max(np.ptp(np.array(v), axis=0)))
            if span > MAX_FLIGHT_SPAN_M:
                what = f"shot {g!r}" if g else "the flight"
                raise DatasetError(f"{path}: {what} (from {wheres[0]}) spans {span:g} m in x_m, y_m, z_m; a ball "
                                   f"flight spans at most {MAX_FLIGHT_SPAN_M:g} m: are the coordinates in "
                                   f"millimetres? points files hold metres")
        return PointDetections({g: PointTrack(np.array(t), np.array(v)) for g, (t, v, _) in groups.items()}, path)
    sigma = "sigma_px" in header
    groups = _grouped(path, header, rows, "camera", ("u_px", "v_px", "sigma_px") if sigma else ("u_px", "v_px"))
    if rig is not None:
        for name, (_, _, wheres) in groups.items():
            if name not in rig.names:
                raise DatasetError(f"{wheres[0]}: camera {name!r} is not in the rig (cameras: {', '.join(rig.names)})")
        order = [n for n in rig.names if n in groups]
    else:
        order = list(groups)
    cams = []
    for name in order:
        t, v, wheres = groups[name]
        arr = np.array(v)
        if sigma and (arr[:, 2] <= 0).any():
            raise DatasetError(f"{wheres[int(np.flatnonzero(arr[:, 2] <= 0)[0])]}: sigma_px must be > 0")
        cams.append(CameraDetections(name, readonly_copy(np.array(t)), readonly_copy(arr[:, :2]),
                                     readonly_copy(arr[:, 2]) if sigma else None))
    return PixelDetections(tuple(cams), path)
