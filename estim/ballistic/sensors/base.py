"""What every sensor model offers (`SensorModel`), one frame's measurement (`Frame`), and
`as_sensor`, which turns the first argument of the public API into a sensor model."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame's measurement as a sensor model reads it.

    Attributes
    ----------
    t_s : float
        Frame time [s].
    z : array
        The measurement: (n, 2) pixels [px] for `PixelModel` (NaN rows: a camera
        missed), (3,) point [m] for `PointModel` (NaN: missed).
    cov : array, shape (3, 3) or None
        Per-frame covariance of a point measurement [m^2] (None: the model's).
    """

    t_s: float
    z: FloatArray
    cov: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class TriangulatedPoint:
    """A 3-D point from one frame: p_world (3,) [m], its covariance R (3, 3) [m^2], and the
    chi-square of the frame's internal consistency with its degrees of freedom
    (reprojection error of a triangulation, 2 n_seen - 3 dof; 0 dof for a measured point)."""

    p_world: FloatArray
    R: FloatArray
    chi2: float
    dof: int


@runtime_checkable
class SensorModel(Protocol):
    """A measurement model z = h(p_world) + noise on the ball centre p_world.

    Measurements of a frame are flattened to `dim` rows; `groups` are the
    independent observations (one camera's two rows, or a point's three) that
    the outlier gate may accept or refuse separately.
    """

    dim: int
    noise_unit: str
    groups: tuple[np.ndarray, ...]

    def frames(self, track: Any) -> list[Frame]: ...
    def check_frame(self, z: Any, cov: Any = None) -> FloatArray: ...
    def check_cov(self, cov: Any) -> FloatArray | None: ...
    def rows(self, frame: Frame) -> BoolArray: ...
    def flat(self, frame: Frame) -> FloatArray: ...
    def h(self, p_world: FloatArray) -> FloatArray: ...
    def h_batch(self, p_world: FloatArray) -> FloatArray: ...
    def jacobian(self, p_world: FloatArray) -> FloatArray: ...
    def h_and_jacobian(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]: ...
    def h_and_jacobian_batch(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]: ...
    def noise_cov(self, frame: Frame, rows: BoolArray) -> FloatArray: ...
    def point(self, frame: Frame, rows: BoolArray | None = None) -> TriangulatedPoint | None: ...
    def residual_chi2(self, frames: list[Frame], p_world: FloatArray) -> FloatArray: ...
    def noise_scale(self) -> float: ...
    def track_kind(self) -> str: ...


def as_sensor(sensor_or_rig: object, sigma_px: float | None) -> SensorModel:
    """The sensor model of the public API's first argument.

    An `estim.Rig` (or `StereoRig`) becomes `PixelModel(rig, sigma_px)` (sigma_px
    defaults to 0.5 px); a sensor model is used as it is, and then `sigma_px`
    must be left out (the model holds its noise).
    """
    from estim.ballistic.sensors.pixels import PixelModel
    from estim.ballistic.sensors.points import PointModel
    from estim.geometry.camera import Rig

    if isinstance(sensor_or_rig, (PixelModel, PointModel)):
        if sigma_px is not None:
            raise InvalidInputError("sigma_px is given twice: pass it to the sensor model "
                                    f"({type(sensor_or_rig).__name__}) or give a rig, not both")
        return sensor_or_rig
    if isinstance(sensor_or_rig, Rig):
        return PixelModel(sensor_or_rig, 0.5 if sigma_px is None else sigma_px)
    raise InvalidInputError("the first argument must be an estim.Rig / StereoRig or a sensor model "
                            f"(estim.PixelModel, estim.PointModel), got {type(sensor_or_rig).__name__}")


def chi2_gates(probability: float, dofs: range | tuple[int, ...]) -> dict[int, float]:
    """chi2.ppf(probability, d) for each d (inf when probability >= 1: no gating; 0 dof: 0)."""
    return {d: _chi2_ppf(float(probability), int(d)) for d in dofs}


@functools.lru_cache(maxsize=512)
def _chi2_ppf(probability: float, dof: int) -> float:
    """Cached: scipy's ppf costs ~0.3 ms a call, and every tracker needs a few dozen."""
    from scipy.stats import chi2

    if probability >= 1.0:
        return math.inf
    return float(chi2.ppf(probability, dof)) if dof > 0 else 0.0
