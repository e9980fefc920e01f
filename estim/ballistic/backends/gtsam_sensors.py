"""GTSAM factors for any sensor model: the adapter between the sensor protocol and the graphs.

A sensor model (`estim.ballistic.sensors`) knows h, H and R and nothing of GTSAM;
the factor-graph backends ask this module for the factors of one frame on its
position variable P(k) (`SensorFactors.factors`):

- `PixelModel`: one native ``TriangulationFactor`` per camera on a fixed camera built
  from the `estim.Camera` (``Pose3(T_world_cam)`` is the camera-to-world pose, OpenCV
  axes as in gtsam); its residual is ``project(P(k)) - uv`` [px]. A camera without
  distortion gets ``Cal3_S2``; one with OpenCV distortion (k1, k2, p1, p2, k3) and
  k3 = 0 gets ``Cal3DS2`` (the same Brown-Conrady model in gtsam's parameter order).
  Cal3DS2 has no k3, so for k3 != 0 the pixel is undistorted with
  `Camera.undistort_px` and measured by a ``Cal3_S2`` camera with the first-order noise
  of the undistorted pixel (`sensors.pixels.undistorted_measurement`).
- `PointModel`: ``PriorFactorPoint3(P(k), z, R)``, exactly the factor of z = p + noise.
- any other sensor that satisfies the protocol: one ``CustomFactor`` per observation
  group with the residual h(p)[rows] - z[rows] and the Jacobian H[rows], whitened by
  the group's R. (Python factors cost more per linearisation than native ones; they
  are the price of a sensor GTSAM does not know.)

Robust kernels (``robust="huber" | "cauchy"``) wrap every factor's noise model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from estim.ballistic.capabilities import check_robust
from estim.ballistic.sensors.base import Frame, SensorModel
from estim.ballistic.sensors.pixels import PixelModel, undistorted_measurement
from estim.ballistic.sensors.points import PointModel
from estim.errors import InvalidInputError
from estim.geometry.camera import Camera
from estim.typing import BoolArray

HUBER_K = 1.345          # whitened units (multiples of sigma); 95 % Gaussian efficiency
CAUCHY_K = 2.3849        # whitened units; 95 % Gaussian efficiency


def robust_noise(base: Any, robust: str | None) -> Any:
    """`base` (a gtsam noise model) wrapped in a Huber or Cauchy M-estimator, or as it is."""
    check_robust(robust)
    if robust is None:
        return base
    if robust == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), base)
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY_K), base)


@dataclass(frozen=True, eq=False)
class GtsamCamera:
    """A fixed gtsam camera for one `estim.Camera`, and how its pixels are measured.

    Attributes
    ----------
    camera : gtsam.PinholeCameraCal3_S2 or gtsam.PinholeCameraCal3DS2
        Pose ``Pose3(T_world_cam)`` (camera to world) and calibration.
    factor_type : type
        ``TriangulationFactorCal3_S2`` or ``TriangulationFactorCal3DS2``.
    undistort : bool
        True for the k3 != 0 fallback (module docstring).
    source : Camera
    """

    camera: object
    factor_type: type
    undistort: bool
    source: Camera


def gtsam_camera(cam: Camera) -> GtsamCamera:
    """The native gtsam camera of an `estim.Camera` (see the module docstring)."""
    if not isinstance(cam, Camera):
        raise InvalidInputError(f"cam must be an estim.Camera, got {type(cam).__name__}")
    Kc = cam.K
    fx, s, cx, fy, cy = Kc[0, 0], Kc[0, 1], Kc[0, 2], Kc[1, 1], Kc[1, 2]
    pose = gtsam.Pose3(np.array(cam.T_world_cam))
    if cam.dist is not None and cam.dist[4] == 0.0:
        k1, k2, p1, p2, _ = (float(c) for c in cam.dist)
        cal = gtsam.Cal3DS2(fx, fy, s, cx, cy, k1, k2, p1, p2)
        return GtsamCamera(gtsam.PinholeCameraCal3DS2(pose, cal), gtsam.TriangulationFactorCal3DS2, False, cam)
    cal = gtsam.Cal3_S2(fx, fy, s, cx, cy)
    return GtsamCamera(gtsam.PinholeCameraCal3_S2(pose, cal), gtsam.TriangulationFactorCal3_S2,
                       cam.dist is not None, cam)


class SensorFactors:
    """The measurement factors of one sensor, with one robust kernel (module docstring).

    Build it once per graph (or per tracker): it caches the sensor's gtsam cameras.

    Parameters
    ----------
    sensor : SensorModel
    robust : {None, "huber", "cauchy"}
    """

    def __init__(self, sensor: SensorModel, robust: str | None) -> None:
        check_robust(robust)
        self.sensor, self.robust = sensor, robust
        if isinstance(sensor, PixelModel):
            self._cameras = tuple(gtsam_camera(cam) for cam in sensor.rig.cameras)
            self._pixel_noise = robust_noise(gtsam.noiseModel.Isotropic.Sigma(2, sensor.sigma_px), robust)
            self.factors = self._pixel_factors           # type: ignore[method-assign]
        elif isinstance(sensor, PointModel):
            self.factors = self._point_factors           # type: ignore[method-assign]
        else:
            self.factors = self._generic_factors         # type: ignore[method-assign]

    def factors(self, key: int, frame: Frame, rows: BoolArray) -> list:
        """The factors of the frame's measured `rows` on the Point3 variable `key`."""
        raise NotImplementedError   # replaced in __init__ by the sensor's own kind

    def _pixel_factors(self, key: int, frame: Frame, rows: BoolArray) -> list:
        """One native projection factor per camera whose rows are in `rows`."""
        out = []
        for c, gcam in enumerate(self._cameras):
            if not (rows[2 * c] and rows[2 * c + 1]):
                continue                                               # missed or refused: no factor
            uv = np.asarray(frame.z[c], dtype=np.float64)
            if gcam.undistort:
                uv_u, cov = undistorted_measurement(gcam.source, uv, self.sensor.sigma_px)
                noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(cov), self.robust)
                out.append(gcam.factor_type(gcam.camera, uv_u, noise, key))
            else:
                out.append(gcam.factor_type(gcam.camera, uv, self._pixel_noise, key))
        return out

    def _point_factors(self, key: int, frame: Frame, rows: BoolArray) -> list:
        if not rows.all():
            return []
        noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(self.sensor.noise_cov(frame, rows)), self.robust)
        return [gtsam.PriorFactorPoint3(key, np.asarray(frame.z, dtype=np.float64), noise)]

    def _generic_factors(self, key: int, frame: Frame, rows: BoolArray) -> list:
        """One Python factor per observation group with all its rows measured and kept."""
        sensor = self.sensor
        z = sensor.flat(frame)
        out = []
        for group in sensor.groups:
            if not rows[group].all():
                continue
            mask = np.zeros(sensor.dim, bool)
            mask[group] = True
            R = sensor.noise_cov(frame, mask)
            noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(np.asarray(R, dtype=np.float64)), self.robust)
            out.append(gtsam.CustomFactor(noise, [key], _group_residual(sensor, group, z[group].copy())))
        return out


def _group_residual(sensor: SensorModel, group: np.ndarray, z_group: np.ndarray):
    """The error function of one observation group: h(p)[group] - z[group], with H[group]."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        p = values.atPoint3(this.keys()[0])
        if jacobians is not None:
            jacobians[0] = np.asarray(sensor.jacobian(p), dtype=np.float64)[group]
        return np.asarray(sensor.h(p), dtype=np.float64)[group] - z_group

    return error
