"""Learned flight priors as a file: what `estim flights learn` writes and `estim flights predict` reads.

One JSON object (numbers written with Python's shortest round-trip repr, so a file read
back predicts exactly what the priors it was written from predict)::

    {"format": "estim.flight_priors", "version": 1,
     "window": {"n_frames": 20} | {"window_s": 0.15},    # what each prediction sees
     "z_cross_m": 0.25,                                  # the crossing height, a z of the data's frame [m]
     "config": {"priors": true, "spin": true, "table_fit": true, "calibrate": true, "g": 9.82},
     "table": {"given": false, "point_m": [...], "normal": [...], "ball_radius_m": 0.02},   # unbounded
     "bounce": {"a_v": [[...] x 3], "a_w": [...], "cov_v_out": [...], "cov_rw_out": [...], "radius_m": 0.02},
     "theta_mean": [4], "theta_cov": [4 x 4], "sigma_m": [[3] x N], "k_out_per_m": ...,
     "theta_offset_b": [4], "cov_scale": ..., "noise_lag1": ..., "shot_ids": [...],
     "source": "the file the priors were learned from"}

`save_priors` writes atomically and replaces a file only with ``overwrite``; `load_priors`
refuses another format or version, damaged JSON, a missing or unknown key, and a value of the
wrong shape or not finite (a covariance that is not symmetric positive definite too), each
with a `DatasetError` naming the file and the key.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from estim.ballistic.motion.bounce import LinearBounce
from estim.ballistic.motion.table import Table
from estim.errors import DatasetError, EstimError, InvalidInputError
from estim.flights.priors import FlightPriors, ModelConfig
from estim.io.atomic import write_json_atomic
from estim.io.text import read_text_file
from estim.typing import FloatArray
from estim.validation import as_float, as_int

FORMAT_NAME = "estim.flight_priors"
VERSION = 1
MAX_PRIORS_FILE_BYTES = 16 * 1024**2
_KEYS = ("format", "version", "window", "z_cross_m", "config", "table", "bounce", "theta_mean", "theta_cov",
         "sigma_m", "k_out_per_m", "theta_offset_b", "cov_scale", "noise_lag1", "shot_ids", "source")


@dataclass(frozen=True, eq=False)
class SavedPriors:
    """Priors with what they were learned for.

    Attributes
    ----------
    priors : FlightPriors
    n_frames, window_s : the window each prediction sees (one of them None)
    z_cross_m : the crossing height [m], a z of the data's frame
    table_given : whether the table was given (``--table z=Z``) rather than fitted
    source : the file they were learned from (free text)
    """

    priors: FlightPriors
    n_frames: int | None
    window_s: float | None
    z_cross_m: float
    table_given: bool = False
    source: str = ""


def _rows(a: FloatArray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def priors_to_json(saved: SavedPriors) -> dict:
    """The JSON object of `saved` (the module's layout)."""
    if not isinstance(saved, SavedPriors):
        raise InvalidInputError(f"saved must be a SavedPriors, got {type(saved).__name__}")
    p = saved.priors
    b = p.bounce
    if not isinstance(b, LinearBounce):
        raise InvalidInputError(f"the priors' bounce must be a LinearBounce, got {type(b).__name__}")
    c = p.config
    window = {"n_frames": int(saved.n_frames)} if saved.window_s is None else {"window_s": float(saved.window_s)}
    return {
        "format": FORMAT_NAME, "version": VERSION, "window": window, "z_cross_m": float(saved.z_cross_m),
        "config": {"priors": c.priors, "spin": c.spin, "table_fit": c.table_fit, "calibrate": c.calibrate,
                   "g": float(c.g)},
        "table": {"given": bool(saved.table_given), "point_m": _rows(p.table.point_m),
                  "normal": _rows(p.table.normal), "ball_radius_m": float(p.table.ball_radius_m)},
        "bounce": {"a_v": _rows(b.a_v), "a_w": _rows(b.a_w), "cov_v_out": _rows(b.cov_v_out),
                   "cov_rw_out": _rows(b.cov_rw_out), "radius_m": float(b.radius_m)},
        "theta_mean": _rows(p.theta_mean), "theta_cov": _rows(p.theta_cov), "sigma_m": _rows(p.sigma_m),
        "k_out_per_m": float(p.k_out_per_m), "theta_offset_b": _rows(p.theta_offset_b),
        "cov_scale": float(p.cov_scale), "noise_lag1": float(p.noise_lag1), "shot_ids": list(p.shot_ids),
        "source": str(saved.source),
    }


def save_priors(saved: SavedPriors, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write `saved` to `path` (JSON) atomically; an existing file only with `overwrite`. Returns the path."""
    doc = priors_to_json(saved)
    return write_json_atomic(path, doc, overwrite=overwrite, what="priors file", allow_nan=False)


class _Reader:
    """Checked values of one priors document, each error naming the file and the key."""

    def __init__(self, path: Path, doc: dict) -> None:
        self.path, self.doc = path, doc

    def fail(self, key: str, why: str) -> DatasetError:
        return DatasetError(f"{self.path}: {key} {why}")

    def get(self, key: str, parent: dict | None = None, where: str = "") -> Any:
        d = self.doc if parent is None else parent
        if key not in d:
            raise DatasetError(f"{self.path}: {where + '.' if where else ''}{key} is missing")
        return d[key]

    def array(self, value: Any, key: str, shape: tuple[int | None, ...]) -> FloatArray:
        try:
            a = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(key, "is not an array of numbers") from None
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)) \
                or isinstance(value, bool) or _has_bool(value):
            want = " x ".join("N" if s is None else str(s) for s in shape)
            raise self.fail(key, f"must be a {want} array of numbers, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise self.fail(key, "holds a value that is not finite")
        return a

    def number(self, value: Any, key: str, **bounds: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r:.60}")
        try:
            return as_float(value, key, **bounds)
        except InvalidInputError as exc:
            raise self.fail(key, f"is out of range ({exc})") from None

    def flag(self, value: Any, key: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r:.60}")
        return value

    def cov(self, value: Any, key: str, n: int, *, definite: bool) -> FloatArray:
        a = self.array(value, key, (n, n))
        if not np.allclose(a, a.T, rtol=1e-9, atol=1e-12 * max(np.abs(a).max(), 1e-300)):
            raise self.fail(key, "is not symmetric")
        evals = np.linalg.eigvalsh(0.5 * (a + a.T))
        if (definite and evals.min() <= 0.0) or evals.min() < -1e-9 * max(evals.max(), 0.0):
            raise self.fail(key, "is not positive " + ("definite" if definite else "semi-definite"))
        return a


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, list):
        return any(_has_bool(v) for v in value)
    return False


def priors_from_json(doc: Any, path: str | os.PathLike[str] = "<priors>") -> SavedPriors:
    """`SavedPriors` from a parsed priors document (`load_priors` without the file)."""
    path = Path(path)
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: not a priors file (a JSON object with format {FORMAT_NAME!r})")
    r = _Reader(path, doc)
    fmt = doc.get("format")
    if fmt != FORMAT_NAME:
        raise DatasetError(f"{path}: format = {fmt!r}, expected {FORMAT_NAME!r} (a file of `estim flights learn`)")
    version = doc.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise DatasetError(f"{path}: version = {version!r}; this estim reads priors files of version {VERSION}")
    unknown = sorted(set(doc) - set(_KEYS))
    if unknown:
        raise DatasetError(f"{path}: unknown keys {unknown} (a priors file of version {VERSION} has {', '.join(_KEYS)})")
    win = r.get("window")
    if not isinstance(win, dict) or len(win) != 1 or not set(win) <= {"n_frames", "window_s"}:
        raise r.fail("window", f"must be {{\"n_frames\": N}} or {{\"window_s\": S}}, got {win!r:.80}")
    n_frames = window_s = None
    if "n_frames" in win:
        v = win["n_frames"]
        if isinstance(v, bool) or not isinstance(v, int):
            raise r.fail("window.n_frames", f"must be an integer, got {v!r:.60}")
        try:
            n_frames = as_int(v, "window.n_frames", min=4)
        except InvalidInputError as exc:
            raise r.fail("window.n_frames", f"is out of range ({exc})") from None
    else:
        window_s = r.number(win["window_s"], "window.window_s", positive=True)
    z_cross = r.number(r.get("z_cross_m"), "z_cross_m")
    cfg = r.get("config")
    if not isinstance(cfg, dict) or set(cfg) != {"priors", "spin", "table_fit", "calibrate", "g"}:
        raise r.fail("config", "must hold priors, spin, table_fit, calibrate (true/false) and g [m/s^2]")
    config = ModelConfig(*(r.flag(cfg[k], f"config.{k}") for k in ("priors", "spin", "table_fit", "calibrate")),
                         g=r.number(cfg["g"], "config.g", min=0.0))
    tab = r.get("table")
    if not isinstance(tab, dict) or set(tab) != {"given", "point_m", "normal", "ball_radius_m"}:
        raise r.fail("table", "must hold given, point_m, normal and ball_radius_m")
    bnc = r.get("bounce")
    if not isinstance(bnc, dict) or set(bnc) != {"a_v", "a_w", "cov_v_out", "cov_rw_out", "radius_m"}:
        raise r.fail("bounce", "must hold a_v, a_w, cov_v_out, cov_rw_out and radius_m")
    try:
        bounce = LinearBounce(r.array(bnc["a_v"], "bounce.a_v", (3, 7)), r.array(bnc["a_w"], "bounce.a_w", (3, 7)),
                              r.cov(bnc["cov_v_out"], "bounce.cov_v_out", 3, definite=False),
                              r.cov(bnc["cov_rw_out"], "bounce.cov_rw_out", 3, definite=False),
                              r.number(bnc["radius_m"], "bounce.radius_m", positive=True))
        normal = r.array(tab["normal"], "table.normal", (3,))
        table = Table(r.array(tab["point_m"], "table.point_m", (3,)), normal, (math.inf, math.inf), None, bounce,
                      r.number(tab["ball_radius_m"], "table.ball_radius_m", positive=True))
    except DatasetError:
        raise
    except EstimError as exc:
        raise DatasetError(f"{path}: table or bounce: {exc}") from None
    sigma = r.array(r.get("sigma_m"), "sigma_m", (None, 3))
    if sigma.shape[0] < 1 or (sigma <= 0.0).any():
        raise r.fail("sigma_m", "must be one or more rows of noise levels > 0 [m]")
    ids = r.get("shot_ids")
    if not isinstance(ids, list) or not all(isinstance(s, str) for s in ids):
        raise r.fail("shot_ids", "must be a list of strings")
    source = r.get("source")
    if not isinstance(source, str):
        raise r.fail("source", "must be a string")
    priors = FlightPriors(
        r.array(r.get("theta_mean"), "theta_mean", (4,)), r.cov(r.get("theta_cov"), "theta_cov", 4, definite=True),
        sigma, table, bounce, r.number(r.get("k_out_per_m"), "k_out_per_m"), config, tuple(ids),
        r.array(r.get("theta_offset_b"), "theta_offset_b", (4,)),
        r.number(r.get("cov_scale"), "cov_scale", positive=True),
        r.number(r.get("noise_lag1"), "noise_lag1", min=-1.0, max=1.0))
    return SavedPriors(priors, n_frames, window_s, z_cross, r.flag(tab["given"], "table.given"), source)


def load_priors(path: str | os.PathLike[str]) -> SavedPriors:
    """Read a priors file of `save_priors`.

    Raises
    ------
    DatasetError
        Naming the file: missing, unreadable, not UTF-8, empty, not JSON (with the line and
        column), another format or version, or a key missing, unknown or holding a bad value.
    """
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)) or not str(path):
        raise DatasetError(f"path must be a path, got {type(path).__name__} {path!r}")
    path = Path(path)
    text = read_text_file(path, "priors file", MAX_PRIORS_FILE_BYTES)
    try:
        doc = json.loads(text, parse_constant=lambda name: _refuse_constant(path, name))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg}); is it "
                           "whole? A priors file is written by `estim flights learn`") from None
    return priors_from_json(doc, path)


def _refuse_constant(path: Path, name: str) -> float:
    raise DatasetError(f"{path}: {name} is not a number a priors file holds (every value is finite)")
