"""Detection files written in the layouts `estim.io.load_detections` reads (CSV, or Parquet).

Pixels as ``t_s, camera, u_px, v_px[, sigma_px]`` rows in time order (cameras in
their order at equal stamps); points as ``[shot_id,] t_s, x_m, y_m, z_m`` shot by
shot (``shot_id`` left out for a single shot named ``""``), a missing point (a NaN
row of the track) left out. Numbers are written with Python's shortest round-trip
repr, so a file read back holds the same floats.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from estim.errors import InvalidInputError
from estim.io.atomic import atomic_output, output_path, write_text_atomic
from estim.io.detections import PixelDetections, PointDetections


def _rows(det: PixelDetections | PointDetections) -> tuple[list[str], list[list[object]]]:
    if isinstance(det, PixelDetections):
        sigma = any(c.sigma_px is not None for c in det.cameras)
        if sigma and not all(c.sigma_px is not None for c in det.cameras):
            raise InvalidInputError("sigma_px must be given for every camera or none")
        header = ["t_s", "camera", "u_px", "v_px"] + (["sigma_px"] if sigma else [])
        rows = []
        for k, c in enumerate(det.cameras):
            for i in range(len(c)):
                row = [float(c.t_s[i]), c.name, float(c.uv_px[i, 0]), float(c.uv_px[i, 1])]
                rows.append((row[0], k, row + ([float(c.sigma_px[i])] if sigma else [])))
        rows.sort(key=lambda r: (r[0], r[1]))
        return header, [r[2] for r in rows]
    if isinstance(det, PointDetections):
        named = list(det.tracks) != [""]
        header = (["shot_id"] if named else []) + ["t_s", "x_m", "y_m", "z_m"]
        out = []
        for shot, track in det.tracks.items():
            for i in np.flatnonzero(track.detected):
                p = track.p_world[i]
                out.append(([shot] if named else []) + [float(track.t_s[i]), float(p[0]), float(p[1]), float(p[2])])
        return header, out
    raise InvalidInputError(f"detections must be PixelDetections or PointDetections, got {type(det).__name__}")


def _csv_field(v: object) -> str:
    if isinstance(v, float):
        return repr(v)
    text = str(v)
    if any(ch in text for ch in ',"\r\n') or text != text.strip():
        return '"' + text.replace('"', '""') + '"'
    return text


def save_detections(detections: PixelDetections | PointDetections, path: str | os.PathLike[str], *,
                    overwrite: bool = False) -> Path:
    """Write `detections` to `path` (Parquet for a ``.parquet``/``.pq`` suffix, else CSV); return the path."""
    header, rows = _rows(detections)
    out = output_path(path, "detection file")
    if out.suffix.lower() in (".parquet", ".pq"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({h: [r[j] for r in rows] for j, h in enumerate(header)})
        with atomic_output(out, overwrite=overwrite, what="detection file") as tmp:
            pq.write_table(table, tmp)
        return out
    text = "\n".join([",".join(header)] + [",".join(_csv_field(v) for v in r) for r in rows]) + "\n"
    return write_text_atomic(out, text, overwrite=overwrite, what="detection file")
