"""Sensor (measurement) models, each written once: h(x), its Jacobian, R, whitening, gtsam factors.

- `PixelModel(rig, sigma_px)`: the ball centre's pixels in the n cameras of an
  `estim.Rig` (`PixelTrack` input; a frame is (n, 2) with NaN rows for cameras
  that missed it).
- `PointModel(sigma_m)`: 3-D points (`PointTrack` input; a frame is (3,) with an
  optional per-frame covariance).

Every backend (lsq, kf, ekf, ukf, gtsam, isam2, fixed_lag), the initialiser, the
outlier gate and the Cramér-Rao bound use these and nothing else to read a
measurement: a measurement model never imports a backend.
"""

from estim.ballistic.sensors.base import Frame, SensorModel, TriangulatedPoint, as_sensor
from estim.ballistic.sensors.pixels import PixelModel
from estim.ballistic.sensors.points import PointModel

__all__ = ["Frame", "PixelModel", "PointModel", "SensorModel", "TriangulatedPoint", "as_sensor"]
