"""Real measured ball flights: the 125 Hz table-tennis shots and their published predictors, and
any other file of recorded flights.

The files (``datasets/table_tennis_125hz/``, MIT licence, see its README) are in a
table frame in millimetres on the cameras' clock. `load_table_tennis` reads and
validates them and returns `estim.PointTrack`s in metres and seconds (same frame,
same clock), with the published predictors' per-shot crossing errors and latencies.

Any lab's flights come as a points file (`estim.io.load_detections`: ``t_s, x_m, y_m,
z_m, shot_id``, CSV or Parquet), read by `load_recorded_flights` into `RecordedFlights`;
`save_flights_points` writes shots in that format (the table-tennis data's evaluated shots,
for one: `estim flights evaluate` on that file is `estim flights table-tennis`).

Every malformed file raises `estim.errors.DatasetError` naming the file, the row
and the field.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estim.errors import DatasetError, InvalidInputError
from estim.tracks import PointTrack
from estim.typing import FloatArray
from estim.validation import readonly_copy

MM = 1e-3  # [m / mm]
PREDICTORS = ("Physics-only", "Hybrid-GP", "End-to-End GP")
STATUSES = ("ok", "no_z_e_crossing_after_bounce", "no_bounce")
CORNERS = ("top_left", "top_right", "bottom_right", "bottom_left")
MAX_SPAN_M = 100.0  # a shot (or the table) larger than this is not in millimetres
MAX_FRAME_GAP_S = 1.0  # a gap between a shot's frames larger than this is not in seconds
MAX_SHOT_S = 60.0  # nor is a shot longer than this

_HEADERS = {
    "trajectories.csv": ["shot_id", "t_s", "x_mm", "y_mm", "z_mm"],
    "shot_index.csv": ["shot_id", "n_frames", "used_in_evaluation", "cv_fold"],
    "table_corners.csv": ["corner", "x_mm", "y_mm", "z_mm"],
    "crossing_errors.csv": ["shot_id", "cv_fold", "predictor", "status", "crossing_t_s", "error_mm"],
    "paired_bootstrap_ci.csv": ["predictor_a", "predictor_b", "n_paired_shots", "median_diff_mm",
                                "ci95_low_mm", "ci95_high_mm"],
    "latency.csv": ["shot_id", "cv_fold", "predictor", "latency_ms"],
}


@dataclass(frozen=True, eq=False)
class Shot:
    """One measured flight.

    Attributes
    ----------
    shot_id : str
        ``shot_0000`` ... ``shot_0166`` (the table-tennis data), or a file's ``shot_id``.
    track : PointTrack
        Ball centres [m] in the table frame, times [s] on the data's clock; missing
        frames are absent rows (the data set drops them), so use ``track.t_s``.
    used_in_evaluation : bool
        False for the one shot the source left out (shot_0138).
    cv_fold : int or None
        Cross-validation fold 0-4 of the source's protocol (None when not evaluated, or not
        yet assigned: `estim.flights.benchmark.with_folds`).
    """

    shot_id: str
    track: PointTrack
    used_in_evaluation: bool
    cv_fold: int | None

    @property
    def n_frames(self) -> int:
        return self.track.n_frames


@dataclass(frozen=True)
class PublishedScore:
    """One (shot, predictor) row of ``crossing_errors.csv`` with its ``latency.csv`` entry.

    ``crossing_t_s`` and ``error_mm`` are NaN unless ``status == "ok"``.
    """

    shot_id: str
    cv_fold: int
    predictor: str
    status: str
    crossing_t_s: float
    error_mm: float
    latency_ms: float


@dataclass(frozen=True)
class PublishedComparison:
    """One row of ``paired_bootstrap_ci.csv``: error(a) - error(b) on the shots both scored."""

    predictor_a: str
    predictor_b: str
    n_paired_shots: int
    median_diff_mm: float
    ci95_low_mm: float
    ci95_high_mm: float


@dataclass(frozen=True, eq=False)
class TableTennisFlights:
    """The whole data set, validated.

    Attributes
    ----------
    shots : tuple of Shot
        All 167 shots in ``shot_index.csv`` order.
    corners_m : array, shape (4, 3)
        Table-surface corners [m] in the table frame, in `CORNERS` order.
    scores : tuple of PublishedScore
        The published predictors' crossing errors and latencies (166 shots x 3).
    comparisons : tuple of PublishedComparison
        The published paired bootstrap confidence intervals.
    root : Path
        The folder the files were read from.
    """

    shots: tuple[Shot, ...]
    corners_m: FloatArray
    scores: tuple[PublishedScore, ...]
    comparisons: tuple[PublishedComparison, ...]
    root: Path

    def shot(self, shot_id: str) -> Shot:
        for s in self.shots:
            if s.shot_id == shot_id:
                return s
        raise DatasetError(f"no shot {shot_id!r} in {self.root}")

    @property
    def evaluated(self) -> tuple[Shot, ...]:
        """The shots of the source's cross-validation (166)."""
        return tuple(s for s in self.shots if s.used_in_evaluation)

    def scores_of(self, predictor: str) -> dict[str, PublishedScore]:
        """shot_id -> the published row of `predictor`."""
        if predictor not in PREDICTORS:
            raise DatasetError(f"predictor must be one of {PREDICTORS}, got {predictor!r}")
        return {s.shot_id: s for s in self.scores if s.predictor == predictor}

    def __repr__(self) -> str:
        n_rows = sum(s.n_frames for s in self.shots)
        return (f"TableTennisFlights({len(self.shots)} shots, {n_rows} frames, "
                f"{len(self.evaluated)} evaluated, from {self.root})")


@dataclass(frozen=True, eq=False)
class RecordedFlights:
    """The shots of one points file (`load_recorded_flights`), in the file's order.

    Attributes
    ----------
    shots : tuple of Shot
        Every shot, each ``used_in_evaluation``; ``cv_fold`` None until assigned.
    path : Path or None
        The file they were read from.
    """

    shots: tuple[Shot, ...]
    path: Path | None = None

    def __post_init__(self) -> None:
        shots = tuple(self.shots)
        if not shots or not all(isinstance(s, Shot) for s in shots):
            raise InvalidInputError("shots must be a non-empty sequence of Shot")
        ids = [s.shot_id for s in shots]
        if len(set(ids)) != len(ids):
            raise InvalidInputError("shot ids must be distinct")
        object.__setattr__(self, "shots", shots)

    @property
    def name(self) -> str:
        """The file's name, or ``recorded flights``."""
        return "recorded flights" if self.path is None else self.path.name

    @property
    def evaluated(self) -> tuple[Shot, ...]:
        """The shots to evaluate: all of them."""
        return tuple(s for s in self.shots if s.used_in_evaluation)

    def shot(self, shot_id: str) -> Shot:
        for s in self.shots:
            if s.shot_id == shot_id:
                return s
        raise DatasetError(f"no shot {shot_id!r} in {self.name}")

    def __repr__(self) -> str:
        return (f"RecordedFlights({len(self.shots)} shots, {sum(s.n_frames for s in self.shots)} frames, "
                f"from {self.name})")


def load_recorded_flights(path: str | os.PathLike[str]) -> RecordedFlights:
    """Read a points file of flights (`estim.io.load_detections`: ``t_s, x_m, y_m, z_m[, shot_id]``).

    Raises
    ------
    DatasetError
        As `load_detections` (naming the file and the line or row), a pixel file, or a shot
        whose frames cannot be a flight in seconds.
    """
    from estim.io.detections import PointDetections, load_detections

    det = load_detections(path)
    if not isinstance(det, PointDetections):
        raise DatasetError(f"{path}: a pixel detection file; flights are 3-D points (t_s, x_m, y_m, z_m, shot_id)")
    shots = []
    for sid, track in det.tracks.items():
        gap = float(np.max(np.diff(track.t_s))) if track.t_s.shape[0] > 1 else 0.0
        length = float(track.t_s[-1] - track.t_s[0])
        if gap > MAX_FRAME_GAP_S or length > MAX_SHOT_S:
            raise DatasetError(f"{path}: shot {sid or '(the one shot)'!r} has frames up to {gap:g} s apart, "
                               f"{length:g} s in all (at most {MAX_FRAME_GAP_S:g} s and {MAX_SHOT_S:g} s): are the "
                               "times in milliseconds? t_s must be in seconds")
        shots.append(Shot(sid or "shot", track, True, None))
    return RecordedFlights(tuple(shots), Path(path))


def save_flights_points(shots: Sequence[Shot] | TableTennisFlights | RecordedFlights, path: str | os.PathLike[str],
                        *, overwrite: bool = False) -> Path:
    """Write shots as a points file (``shot_id, t_s, x_m, y_m, z_m``; CSV, or Parquet for ``.parquet``);
    for a data set, its evaluated shots, in order. Atomic; an existing file only with `overwrite`."""
    from estim.io.detection_writer import save_detections
    from estim.io.detections import PointDetections

    if isinstance(shots, (TableTennisFlights, RecordedFlights)):
        shots = shots.evaluated
    shots = list(shots)
    if not shots or not all(isinstance(s, Shot) for s in shots):
        raise InvalidInputError("shots must be a non-empty sequence of Shot (or a data set)")
    return save_detections(PointDetections({s.shot_id: s.track for s in shots}), path, overwrite=overwrite)


def default_root() -> Path:
    """Where the data set lives: ``estim/flights/data`` (a link to ``datasets/table_tennis_125hz``
    in a source tree, a copy in an installed wheel)."""
    return Path(__file__).resolve().parent.parent / "flights" / "data"


def _read_csv(root: Path, name: str) -> list[dict[str, str]]:
    path = root / name
    if not path.is_file():
        raise DatasetError(f"{path} is missing")
    line_no = 1
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:      # -sig: a byte-order mark is read, not kept
            reader = csv.reader(f)
            try:
                header = next(reader)
            except StopIteration:
                raise DatasetError(f"{path} is empty") from None
            if header != _HEADERS[name]:
                raise DatasetError(f"{path}: header {header} != expected {_HEADERS[name]}{_unit_hint(header, name)}")
            rows = []
            for line_no, row in enumerate(reader, start=2):
                if len(row) != len(header):
                    raise DatasetError(f"{path}, line {line_no}: {len(row)} fields, expected {len(header)}")
                rows.append(dict(zip(header, row, strict=True)) | {"_where": f"{path.name}, line {line_no}"})
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path} is not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except csv.Error as exc:
        raise DatasetError(f"{path}, near line {line_no + 1}: not valid CSV ({exc})") from None
    return rows


def _unit_hint(header: list[str], name: str) -> str:
    """What a header that differs from the expected one only in its columns' units declares."""
    expected = _HEADERS[name]
    if len(header) != len(expected):
        return ""
    diffs = [(h, e) for h, e in zip(header, expected, strict=True) if h != e]
    stem = [(h.rsplit("_", 1), e.rsplit("_", 1)) for h, e in diffs]
    if not diffs or any(len(h) != 2 or len(e) != 2 or h[0] != e[0] for h, e in stem):
        return ""
    got = sorted({h[1] for h, _ in stem})
    want = sorted({e[1] for _, e in stem})
    return (f" (its {', '.join(h for h, _ in diffs)} declare {'/'.join(got)}; this format holds "
            f"{'/'.join(want)}: convert the file)")


def _plausible(sid: str, t_s: FloatArray, p_m: FloatArray) -> None:
    """Refuse a shot whose size or clock cannot be millimetres and seconds."""
    span = float(np.max(np.ptp(p_m, axis=0))) if p_m.shape[0] else 0.0
    if span > MAX_SPAN_M:
        raise DatasetError(f"trajectories.csv: {sid} spans {span:g} m (x_mm, y_mm, z_mm read as millimetres); "
                           f"a ball flight spans at most {MAX_SPAN_M:g} m: are the coordinates in another unit?")
    gap = float(np.max(np.diff(t_s))) if t_s.shape[0] > 1 else 0.0
    length = float(t_s[-1] - t_s[0]) if t_s.shape[0] else 0.0
    if gap > MAX_FRAME_GAP_S or length > MAX_SHOT_S:
        raise DatasetError(f"trajectories.csv: t_s of {sid} has frames up to {gap:g} s apart, {length:g} s in all "
                           f"(at most {MAX_FRAME_GAP_S:g} s and {MAX_SHOT_S:g} s): are the times in milliseconds? "
                           f"t_s must be in seconds")


def _number(row: dict[str, str], field: str, *, empty_ok: bool = False) -> float:
    text = row[field].strip()
    if text == "" and empty_ok:
        return math.nan
    try:
        value = float(text)
    except ValueError:
        raise DatasetError(f"{row['_where']}: {field} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise DatasetError(f"{row['_where']}: {field} = {text!r} is not finite")
    return value


def _fold(row: dict[str, str], *, empty_ok: bool) -> int | None:
    text = row["cv_fold"].strip()
    if text == "" and empty_ok:
        return None
    if text not in {"0", "1", "2", "3", "4"}:
        raise DatasetError(f"{row['_where']}: cv_fold = {text!r} is not one of 0..4")
    return int(text)


def load_table_tennis(root: str | Path | None = None) -> TableTennisFlights:
    """Read and validate the table-tennis data set.

    Parameters
    ----------
    root : path or None
        Folder holding the CSV files; None = the copy shipped with estim (`default_root`).

    Returns
    -------
    TableTennisFlights

    Raises
    ------
    DatasetError
        A file is missing, has a wrong header, a non-numeric or non-finite cell, a shot
        whose row count differs from ``n_frames``, times that do not increase, a shot that
        cannot be millimetres and seconds (spanning over 100 m, frames over 1 s apart or
        over 60 s in all: another unit, most likely; a header declaring other units is
        named as such), an unknown
        fold, predictor or status, or published rows that disagree with the shot index.
    """
    if root is not None and (isinstance(root, bool) or not isinstance(root, (str, os.PathLike))):
        raise InvalidInputError(f"root must be a folder path or None, got {type(root).__name__} {root!r}")
    root = default_root() if root is None else Path(root)
    if not root.is_dir():
        raise DatasetError(f"data folder {root} does not exist")

    index = _read_csv(root, "shot_index.csv")
    meta: dict[str, tuple[int, bool, int | None]] = {}
    for row in index:
        sid = row["shot_id"]
        if sid in meta:
            raise DatasetError(f"{row['_where']}: shot_id {sid!r} listed twice")
        n = _number(row, "n_frames")
        if n != int(n) or n < 2:
            raise DatasetError(f"{row['_where']}: n_frames = {row['n_frames']!r} is not an integer >= 2")
        used_text = row["used_in_evaluation"].strip()
        if used_text not in {"True", "False"}:
            raise DatasetError(f"{row['_where']}: used_in_evaluation = {used_text!r} is not True/False")
        used = used_text == "True"
        fold = _fold(row, empty_ok=not used)
        meta[sid] = (int(n), used, fold)

    traj = _read_csv(root, "trajectories.csv")
    per_shot: dict[str, list[tuple[float, float, float, float]]] = {sid: [] for sid in meta}
    for row in traj:
        sid = row["shot_id"]
        if sid not in per_shot:
            raise DatasetError(f"{row['_where']}: shot_id {sid!r} is not in shot_index.csv")
        per_shot[sid].append(tuple(_number(row, f) for f in ("t_s", "x_mm", "y_mm", "z_mm")))

    shots = []
    for sid, (n, used, fold) in meta.items():
        rows = np.array(per_shot[sid], dtype=np.float64).reshape(-1, 4)
        if rows.shape[0] != n:
            raise DatasetError(f"trajectories.csv: {sid} has {rows.shape[0]} rows but shot_index.csv says "
                               f"n_frames = {n}")
        if not (np.diff(rows[:, 0]) > 0).all():
            raise DatasetError(f"trajectories.csv: t_s of {sid} does not strictly increase")
        _plausible(sid, rows[:, 0], rows[:, 1:] * MM)
        shots.append(Shot(sid, PointTrack(rows[:, 0], rows[:, 1:] * MM), used, fold))

    corner_rows = _read_csv(root, "table_corners.csv")
    names = [r["corner"] for r in corner_rows]
    if sorted(names) != sorted(CORNERS):
        raise DatasetError(f"table_corners.csv: corners {names} != {list(CORNERS)}")
    by_name = {r["corner"]: r for r in corner_rows}
    corners = np.array([[_number(by_name[c], f) for f in ("x_mm", "y_mm", "z_mm")] for c in CORNERS]) * MM
    if float(np.max(np.ptp(corners, axis=0))) > MAX_SPAN_M:
        raise DatasetError(f"table_corners.csv: the corners span {float(np.max(np.ptp(corners, axis=0))):g} m "
                           f"(x_mm, y_mm, z_mm read as millimetres); a table spans a few metres: are they in "
                           f"another unit?")

    errors = _read_csv(root, "crossing_errors.csv")
    latency = _read_csv(root, "latency.csv")
    if len(errors) != len(latency):
        raise DatasetError(f"crossing_errors.csv has {len(errors)} rows but latency.csv has {len(latency)}")
    scores = []
    for e, lat in zip(errors, latency, strict=True):
        key = (e["shot_id"], e["cv_fold"], e["predictor"])
        if key != (lat["shot_id"], lat["cv_fold"], lat["predictor"]):
            raise DatasetError(f"{lat['_where']}: key {key} differs from {e['_where']}")
        sid = e["shot_id"]
        if sid not in meta or not meta[sid][1]:
            raise DatasetError(f"{e['_where']}: {sid!r} is not an evaluated shot of shot_index.csv")
        fold = _fold(e, empty_ok=False)
        if fold != meta[sid][2]:
            raise DatasetError(f"{e['_where']}: cv_fold {fold} != {meta[sid][2]} in shot_index.csv")
        if e["predictor"] not in PREDICTORS:
            raise DatasetError(f"{e['_where']}: predictor {e['predictor']!r} not one of {PREDICTORS}")
        status = e["status"]
        if status not in STATUSES:
            raise DatasetError(f"{e['_where']}: status {status!r} not one of {STATUSES}")
        ok = status == "ok"
        t_c, err = _number(e, "crossing_t_s", empty_ok=not ok), _number(e, "error_mm", empty_ok=not ok)
        if not ok and not (math.isnan(t_c) and math.isnan(err)):
            raise DatasetError(f"{e['_where']}: status {status!r} but crossing_t_s/error_mm are given")
        scores.append(PublishedScore(sid, fold, e["predictor"], status, t_c, err, _number(lat, "latency_ms")))

    comparisons = []
    for r in _read_csv(root, "paired_bootstrap_ci.csv"):
        for f in ("predictor_a", "predictor_b"):
            if r[f] not in PREDICTORS:
                raise DatasetError(f"{r['_where']}: {f} {r[f]!r} not one of {PREDICTORS}")
        n_pairs = _number(r, "n_paired_shots")
        comparisons.append(PublishedComparison(
            r["predictor_a"], r["predictor_b"], int(n_pairs),
            *(_number(r, f) for f in ("median_diff_mm", "ci95_low_mm", "ci95_high_mm"))))

    return TableTennisFlights(tuple(shots), readonly_copy(corners), tuple(scores), tuple(comparisons), root)
