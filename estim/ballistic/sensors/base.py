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


@dataclass(frozen=True, eq=False, init=False)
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

    def __init__(self, t_s: float, z: FloatArray, cov: FloatArray | None = None) -> None:
        # what the generated __init__ of a frozen dataclass stores, without its object.__setattr__
        # per field: a tracker makes one Frame per frame
        d = self.__dict__
        d["t_s"], d["z"], d["cov"] = t_s, z, cov


@dataclass(frozen=True, eq=False, init=False)
class TriangulatedPoint:
    """A 3-D point from one frame: p_world (3,) [m], its covariance R (3, 3) [m^2], and the
    chi-square of the frame's internal consistency with its degrees of freedom
    (reprojection error of a triangulation, 2 n_seen - 3 dof; 0 dof for a measured point)."""

    p_world: FloatArray
    R: FloatArray
    chi2: float
    dof: int

    def __init__(self, p_world: FloatArray, R: FloatArray, chi2: float, dof: int) -> None:
        d = self.__dict__                                    # as `Frame.__init__`: one per frame
        d["p_world"], d["R"], d["chi2"], d["dof"] = p_world, R, chi2, dof


@runtime_checkable
class SensorModel(Protocol):
    """What a sensor model must offer: a measurement model z = h(p_world) + noise on the ball centre.

    This is the whole protocol a user's sensor implements (docs/architecture.md,
    "Writing a sensor"); every backend, the gate, the initiator and the Cramér-Rao
    bound read measurements through it and nothing else. A frame's measurement is
    flattened to `dim` rows (`Frame.z` holds it as the sensor likes, ``flat`` gives
    the rows); `groups` are the independent observations (one camera's two rows, a
    point's three) that the outlier gate may accept or refuse separately.

    Attributes
    ----------
    dim : int
        Rows of one frame's measurement.
    groups : tuple of int arrays
        The row indices of each independent observation; together they cover 0..dim-1.
    noise_unit : str
        The unit of the measurement noise ("px", "m", or the sensor's own).

    Methods
    -------
    h(p_world) -> (dim,)
        The noise-free measurement of a ball at p_world (3,) [m].
    jacobian(p_world) -> (dim, 3)
        dh/dp at p_world.
    noise_cov(frame, rows) -> (k, k)
        R of the frame's rows selected by the bool mask `rows` (dim,).
    point(frame, rows=None) -> TriangulatedPoint or None
        The frame's 3-D point from its rows (all measured rows when None), with its
        covariance and internal chi-square; None when the rows do not fix a point.
        The initiator starts tracks from these points.
    frames(track) -> list of Frame
        A whole track's frames, checked.
    check_frame(z) -> array
        One frame's measurement as given to ``Tracker.update``, checked (NaN = missed).
    rows(frame) -> (dim,) bool
        Which rows of the frame were measured.

    `as_sensor` completes a sensor that has only these with the shipped defaults of
    the optional fast paths (`CompletedSensor`): ``flat``, ``check_cov``, ``h_batch``,
    ``h_and_jacobian``, ``h_and_jacobian_batch``, ``residual_chi2``, ``noise_scale``.
    """

    dim: int
    noise_unit: str
    groups: tuple[np.ndarray, ...]

    def h(self, p_world: FloatArray) -> FloatArray: ...
    def jacobian(self, p_world: FloatArray) -> FloatArray: ...
    def noise_cov(self, frame: Frame, rows: BoolArray) -> FloatArray: ...
    def point(self, frame: Frame, rows: BoolArray | None = None) -> TriangulatedPoint | None: ...
    def frames(self, track: Any) -> list[Frame]: ...
    def check_frame(self, z: Any) -> FloatArray: ...
    def rows(self, frame: Frame) -> BoolArray: ...


OPTIONAL_METHODS = ("flat", "check_cov", "h_batch", "h_and_jacobian", "h_and_jacobian_batch", "residual_chi2",
                    "noise_scale")


class CompletedSensor:
    """A user's `SensorModel` with the optional methods the backends call, from its required ones.

    Each optional method the sensor has itself is used; each it lacks is built here
    from h, jacobian and noise_cov (loops over frames or points: correct for any
    sensor, and as fast as the sensor's own h).
    """

    def __init__(self, sensor: SensorModel) -> None:
        self.sensor = sensor
        self.dim, self.noise_unit, self.groups = int(sensor.dim), str(sensor.noise_unit), tuple(sensor.groups)
        for name in ("h", "jacobian", "noise_cov", "point", "frames", "check_frame", "rows"):
            setattr(self, name, getattr(sensor, name))
        for name in OPTIONAL_METHODS:
            own = getattr(sensor, name, None)
            if own is not None:
                setattr(self, name, own)

    def __repr__(self) -> str:
        return f"CompletedSensor({self.sensor!r})"

    def flat(self, frame: Frame) -> FloatArray:
        return np.asarray(frame.z, dtype=np.float64).reshape(self.dim)

    def check_cov(self, cov: Any) -> None:
        if cov is not None:
            raise InvalidInputError(f"{type(self.sensor).__name__} takes no per-frame covariance (cov=)")
        return None

    def h_batch(self, p_world: FloatArray) -> FloatArray:
        return np.stack([self.sensor.h(p) for p in np.asarray(p_world)[:, :3]])

    def h_and_jacobian(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        return np.asarray(self.sensor.h(p_world[:3]), float), np.asarray(self.sensor.jacobian(p_world[:3]), float)

    def h_and_jacobian_batch(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        pts = np.asarray(p_world)[:, :3]
        return (np.stack([np.asarray(self.sensor.h(p), float) for p in pts]),
                np.stack([np.asarray(self.sensor.jacobian(p), float) for p in pts]))

    def residual_chi2(self, frames: list[Frame], p_world: FloatArray) -> FloatArray:
        """Per frame and group, the whitened squared residual (n_frames, n_groups) (NaN where missed)."""
        out = np.full((len(frames), len(self.groups)), np.nan)
        for k, (frame, p) in enumerate(zip(frames, np.asarray(p_world))):
            y = self.flat(frame) - np.asarray(self.sensor.h(p), float)
            measured = self.rows(frame)
            for g, group in enumerate(self.groups):
                if measured[group].all():
                    mask = np.zeros(self.dim, bool)
                    mask[group] = True
                    out[k, g] = float(y[group] @ np.linalg.solve(self.sensor.noise_cov(frame, mask), y[group]))
        return out

    def noise_scale(self) -> float:
        """A typical noise standard deviation: the root of R's mean diagonal on a full frame."""
        frame = Frame(0.0, np.zeros(self.dim))
        R = np.asarray(self.sensor.noise_cov(frame, np.ones(self.dim, bool)), float)
        return float(np.sqrt(np.mean(np.diag(R))))


def as_sensor(sensor_or_rig: object, sigma_px: float | None) -> SensorModel:
    """The sensor model of the public API's first argument.

    An `estim.Rig` (or `StereoRig`) becomes `PixelModel(rig, sigma_px)` (sigma_px
    defaults to 0.5 px). A sensor model (`PixelModel`, `PointModel`, or any object
    with the `SensorModel` protocol) is used as it is, completed by `CompletedSensor`
    where it lacks optional methods; then `sigma_px` must be left out (the model
    holds its noise).
    """
    from estim.ballistic.sensors.pixels import PixelModel
    from estim.ballistic.sensors.points import PointModel
    from estim.geometry.camera import Rig

    if isinstance(sensor_or_rig, Rig):
        return PixelModel(sensor_or_rig, 0.5 if sigma_px is None else sigma_px)
    if isinstance(sensor_or_rig, (PixelModel, PointModel, CompletedSensor, SensorModel)):
        if sigma_px is not None:
            raise InvalidInputError("sigma_px is given twice: pass it to the sensor model "
                                    f"({type(sensor_or_rig).__name__}) or give a rig, not both")
        if isinstance(sensor_or_rig, (PixelModel, PointModel, CompletedSensor)):
            return sensor_or_rig
        _check_groups(sensor_or_rig)
        if all(hasattr(sensor_or_rig, name) for name in OPTIONAL_METHODS):
            return sensor_or_rig
        return CompletedSensor(sensor_or_rig)  # type: ignore[return-value]
    missing = [m for m in ("dim", "noise_unit", "groups", "h", "jacobian", "noise_cov", "point", "frames",
                           "check_frame", "rows") if not hasattr(sensor_or_rig, m)]
    raise InvalidInputError("the first argument must be an estim.Rig / StereoRig or a sensor model "
                            f"(estim.PixelModel, estim.PointModel, or one with the SensorModel protocol), got "
                            f"{type(sensor_or_rig).__name__}"
                            + (f" (it lacks {', '.join(missing)})" if len(missing) < 10 else ""))


def sensor_model(sensor: object) -> SensorModel:
    """`sensor` ready for the backends: a shipped model as it is, a user's `SensorModel` completed
    (`CompletedSensor`). A rig is refused: its pixel noise must be given (`estim.PixelModel(rig, sigma_px)`)."""
    from estim.geometry.camera import Rig

    if isinstance(sensor, Rig):
        raise InvalidInputError("give a sensor model, e.g. estim.PixelModel(rig, sigma_px), not a rig: the parts "
                                "need the pixel noise")
    return as_sensor(sensor, None)


def _check_groups(sensor: Any) -> None:
    """A user sensor's `dim` and `groups` must agree: the groups partition the rows."""
    dim = sensor.dim
    if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise InvalidInputError(f"{type(sensor).__name__}.dim must be an integer >= 1, got {dim!r}")
    rows = np.concatenate([np.asarray(g, dtype=int).ravel() for g in sensor.groups]) if len(sensor.groups) else []
    if sorted(np.asarray(rows).tolist()) != list(range(int(dim))):
        raise InvalidInputError(f"{type(sensor).__name__}.groups must split the rows 0..{int(dim) - 1} into "
                                f"observations (each row in one group), got {sensor.groups!r}")


def chi2_gates(probability: float, dofs: range | tuple[int, ...]) -> dict[int, float]:
    """chi2.ppf(probability, d) for each d (inf when probability >= 1: no gating; 0 dof: 0)."""
    return {d: _chi2_ppf(float(probability), int(d)) for d in dofs}


@functools.lru_cache(maxsize=512)
def _chi2_ppf(probability: float, dof: int) -> float:
    """Cached: scipy's ppf is slow next to a tracker's frame, and every tracker needs a few dozen."""
    from scipy.stats import chi2

    if probability >= 1.0:
        return math.inf
    return float(chi2.ppf(probability, dof)) if dof > 0 else 0.0
