"""Stereo detections of one ball over time: the input of every estimator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, BoolArray, FloatArray
from estim.validation import as_float_array, readonly_copy


@dataclass(frozen=True, eq=False)
class StereoTrack:
    """Synchronised pixel detections from the two cameras of a `StereoRig`.

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release, strictly increasing.
    uv_px : array, shape (N, 2, 2)
        Detections [px]: frame, camera (a, b), (u, v). A missing detection is
        NaN in both coordinates; frames are never dropped.

    Both arrays are copied and made read-only.
    """

    t_s: FloatArray
    uv_px: FloatArray

    def __post_init__(self) -> None:
        t = as_float_array(self.t_s, "t_s", (None,))
        uv = as_float_array(self.uv_px, "uv_px", (t.shape[0], 2, 2), allow_nan=True)
        if t.size > 1 and not (np.diff(t) > 0).all():
            i = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InvalidInputError(f"t_s must be strictly increasing; t_s[{i + 1}] = {t[i + 1]} <= t_s[{i}] = {t[i]}")
        half = np.isnan(uv).any(axis=2) & ~np.isnan(uv).all(axis=2)
        if half.any():
            row, cam = np.argwhere(half)[0]
            raise InvalidInputError(f"uv_px[{row}, {cam}] has one NaN coordinate: a detection is missing as a whole or not at all")
        t, uv = t.copy(), uv.copy()
        t.setflags(write=False)
        uv.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "uv_px", uv)

    def __len__(self) -> int:
        return self.t_s.shape[0]

    @property
    def n_frames(self) -> int:
        return self.t_s.shape[0]

    @property
    def detected(self) -> BoolArray:
        """(N, 2): True where camera a / b detected the ball."""
        return np.isfinite(self.uv_px).all(axis=2)

    @property
    def both_detected(self) -> BoolArray:
        """(N,): True where both cameras detected the ball."""
        return self.detected.all(axis=1)

    def head(self, n_frames: int) -> StereoTrack:
        """The first `n_frames` frames (what a causal estimator has seen by then)."""
        return StereoTrack(self.t_s[:n_frames], self.uv_px[:n_frames])

    def select(self, frames: ArrayLike) -> StereoTrack:
        """A track of the given frame indices or boolean mask."""
        idx = np.asarray(frames)
        return StereoTrack(self.t_s[idx], self.uv_px[idx])

    def __repr__(self) -> str:
        n = self.n_frames
        span = f"{self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s" if n else "empty"
        return f"StereoTrack({n} frames, {span}, both cameras detected in {int(self.both_detected.sum())})"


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
        t = as_float_array(self.t_s, "t_s", (None,))
        p = as_float_array(self.p_world, "p_world", (t.shape[0], 3), allow_nan=True)
        if t.size > 1 and not (np.diff(t) > 0).all():
            i = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InvalidInputError(f"t_s must be strictly increasing; t_s[{i + 1}] = {t[i + 1]} <= t_s[{i}] = {t[i]}")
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
        n = int(n_frames)
        return PointTrack(self.t_s[:n], self.p_world[:n], None if self.cov_world is None else self.cov_world[:n])

    def select(self, frames: ArrayLike) -> PointTrack:
        """A track of the given frame indices or boolean mask."""
        idx = np.asarray(frames)
        return PointTrack(self.t_s[idx], self.p_world[idx], None if self.cov_world is None else self.cov_world[idx])

    def __repr__(self) -> str:
        n = self.n_frames
        span = f"{self.t_s[0]:.3f}..{self.t_s[-1]:.3f} s" if n else "empty"
        return f"PointTrack({n} frames, {span}, {int(self.detected.sum())} measured)"
