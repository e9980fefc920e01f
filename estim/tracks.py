"""Detections of one ball over time, the input of every estimator: pixels in n cameras
(`PixelTrack`, `StereoTrack` for two) or 3-D points (`PointTrack`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, BoolArray, FloatArray
from estim.validation import as_float_array, as_int, readonly_copy


@dataclass(frozen=True, eq=False)
class PixelTrack:
    """Synchronised pixel detections from the n cameras of an `estim.Rig`.

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s], strictly increasing.
    uv_px : array, shape (N, n, 2)
        Detections [px]: frame, camera, (u, v). A missing detection is NaN in
        both coordinates; frames are never dropped.

    Both arrays are copied and made read-only.
    """

    t_s: FloatArray
    uv_px: FloatArray

    def __post_init__(self) -> None:
        t = _frame_times(self.t_s)
        uv = as_float_array(self.uv_px, "uv_px", (t.shape[0], self._n_cameras(), 2), allow_nan=True)
        half = np.isnan(uv).any(axis=2) & ~np.isnan(uv).all(axis=2)
        if half.any():
            row, cam = np.argwhere(half)[0]
            raise InvalidInputError(f"uv_px[{row}, {cam}] has one NaN coordinate: a detection is missing as a whole "
                                    "or not at all")
        object.__setattr__(self, "t_s", readonly_copy(t))
        object.__setattr__(self, "uv_px", readonly_copy(uv))

    def _n_cameras(self) -> int | None:
        return None

    def __len__(self) -> int:
        return self.t_s.shape[0]

    @property
    def n_frames(self) -> int:
        return self.t_s.shape[0]

    @property
    def n_cameras(self) -> int:
        return self.uv_px.shape[1]

    @property
    def detected(self) -> BoolArray:
        """(N, n): True where each camera detected the ball."""
        return np.isfinite(self.uv_px).all(axis=2)

    @property
    def both_detected(self) -> BoolArray:
        """(N,): True where every camera detected the ball."""
        return self.detected.all(axis=1)

    @property
    def triangulable(self) -> BoolArray:
        """(N,): True where at least two cameras detected the ball."""
        return self.detected.sum(axis=1) >= 2

    def head(self, n_frames: int) -> PixelTrack:
        """The first `n_frames` frames (what a causal estimator has seen by then)."""
        n = _frame_count(n_frames)
        return type(self)(self.t_s[:n], self.uv_px[:n])

    def select(self, frames: ArrayLike) -> PixelTrack:
        """A track of the given frame indices or boolean mask."""
        idx = _frame_index(frames, self.n_frames)
        return type(self)(self.t_s[idx], self.uv_px[idx])

    def __repr__(self) -> str:
        n = self.n_frames
        span = f"{self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s" if n else "empty"
        return (f"{type(self).__name__}({n} frames, {span}, {self.n_cameras} cameras, all cameras detected in "
                f"{int(self.both_detected.sum())})")


@dataclass(frozen=True, eq=False, repr=False)
class StereoTrack(PixelTrack):
    """Synchronised pixel detections from the two cameras of a `StereoRig`: the n = 2 `PixelTrack`.

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release, strictly increasing.
    uv_px : array, shape (N, 2, 2)
        Detections [px]: frame, camera (a, b), (u, v). A missing detection is
        NaN in both coordinates; frames are never dropped.
    """

    def _n_cameras(self) -> int | None:
        return 2


def _frame_times(t_s: ArrayLike) -> FloatArray:
    """Frame times (N,) [s], finite and strictly increasing."""
    t = as_float_array(t_s, "t_s", (None,))
    if t.size > 1 and not (np.diff(t) > 0).all():
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InvalidInputError(f"t_s must be strictly increasing; t_s[{i + 1}] = {t[i + 1]} <= t_s[{i}] = {t[i]}")
    return t


def _frame_count(n_frames: object) -> int:
    return as_int(n_frames, "n_frames", min=0)


def _frame_index(frames: ArrayLike, n: int) -> np.ndarray:
    try:
        idx = np.asarray(frames)
    except (TypeError, ValueError):
        raise InvalidInputError(f"frames must be indices or a boolean mask, got {type(frames).__name__}") from None
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise InvalidInputError(f"a boolean frames mask must have shape ({n},), got {idx.shape}")
        return idx
    if idx.size == 0:
        return idx.astype(int)
    if not np.issubdtype(idx.dtype, np.integer) or idx.ndim != 1:
        raise InvalidInputError(f"frames must be a 1-D array of integer indices or a boolean mask, got {idx.dtype}")
    if (idx >= n).any() or (idx < -n).any():
        raise InvalidInputError(f"frames holds an index out of range for {n} frames")
    return idx


@dataclass(frozen=True, eq=False)
class PointTrack:
    """3-D detections of one ball over time (e.g. a motion-capture or stereo system's output).

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s], strictly increasing (any clock).
    p_world : array, shape (N, 3)
        Measured ball centres in world [m]. A missing detection is a NaN row.
    cov_world : array, shape (N, 3, 3) or None
        Per-frame measurement covariances [m^2] (symmetric positive definite where
        the row is measured); None = use the sensor model's sigma_m.

    Arrays are copied and made read-only.
    """

    t_s: FloatArray
    p_world: FloatArray
    cov_world: FloatArray | None = None

    def __post_init__(self) -> None:
        t = _frame_times(self.t_s)
        p = as_float_array(self.p_world, "p_world", (t.shape[0], 3), allow_nan=True)
        part = np.isnan(p).any(axis=1) & ~np.isnan(p).all(axis=1)
        if part.any():
            raise InvalidInputError(f"p_world[{int(np.flatnonzero(part)[0])}] is partly NaN: a point is missing "
                                    "as a whole or not at all")
        cov = None
        if self.cov_world is not None:
            cov = as_float_array(self.cov_world, "cov_world", (t.shape[0], 3, 3), allow_nan=True)
            ok = np.isfinite(p).all(axis=1)
            if ok.any():
                c = cov[ok]
                if not np.isfinite(c).all():
                    raise InvalidInputError("cov_world holds NaN on a measured row")
                if not np.allclose(c, np.swapaxes(c, 1, 2), rtol=1e-9, atol=1e-15):
                    raise InvalidInputError("cov_world must be symmetric")
                if (np.linalg.eigvalsh(c)[:, 0] <= 0).any():
                    bad = int(np.flatnonzero(ok)[np.flatnonzero(np.linalg.eigvalsh(c)[:, 0] <= 0)[0]])
                    raise InvalidInputError(f"cov_world[{bad}] is not positive definite")
            cov = readonly_copy(cov)
        object.__setattr__(self, "t_s", readonly_copy(t))
        object.__setattr__(self, "p_world", readonly_copy(p))
        object.__setattr__(self, "cov_world", cov)

    def __len__(self) -> int:
        return self.t_s.shape[0]

    @property
    def n_frames(self) -> int:
        return self.t_s.shape[0]

    @property
    def detected(self) -> BoolArray:
        """(N,): True where the point was measured."""
        return np.isfinite(self.p_world).all(axis=1)

    def head(self, n_frames: int) -> PointTrack:
        """The first `n_frames` frames."""
        n = _frame_count(n_frames)
        return PointTrack(self.t_s[:n], self.p_world[:n], None if self.cov_world is None else self.cov_world[:n])

    def select(self, frames: ArrayLike) -> PointTrack:
        """A track of the given frame indices or boolean mask."""
        idx = _frame_index(frames, self.n_frames)
        return PointTrack(self.t_s[idx], self.p_world[idx], None if self.cov_world is None else self.cov_world[idx])

    def __repr__(self) -> str:
        n = self.n_frames
        span = f"{self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s" if n else "empty"
        return f"PointTrack({n} frames, {span}, {int(self.detected.sum())} measured)"
