"""A sensor the library does not ship, written from the protocol alone, in every backend and the bound.

`RangeBearing` is a radar-like sensor at a known position: range r [m], azimuth az
and elevation el [rad] of the ball centre. It implements only the required members of
`estim.ballistic.sensors.SensorModel` (docs/architecture.md, "Writing a sensor").
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import numpy as np
import pytest

import estim
from estim.ballistic import capabilities
from estim.ballistic.sensors import Frame, TriangulatedPoint
from estim.errors import InvalidInputError
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
G = 9.82


def _velocity(t_s: np.ndarray) -> np.ndarray:
    """The nominal throw's velocity (N, 3) [m/s] (the derivative of eq. 4.7-4.9, Lund 2002)."""
    v, theta, phi = 7.5, np.deg2rad(30.0), np.arctan(4.0)
    v0 = v * np.array([-np.cos(theta) * np.sin(phi), -np.cos(theta) * np.cos(phi), np.sin(theta)])
    return v0 - np.outer(G * t_s, [0.0, 0.0, 1.0])
SENSOR_AT = np.array([-5.0, 1.0, 0.5])
SIGMA = np.array([0.004, 0.002, 0.002])          # [m, rad, rad]


@dataclass(frozen=True)
class RangeBearingTrack:
    """A track of this sensor: t_s (N,), z (N, 3) = (range, azimuth, elevation), NaN = missed."""

    t_s: np.ndarray
    z: np.ndarray


class RangeBearing:
    """z = (|d|, atan2(d_y, d_x), asin(d_z / |d|)) with d = p - position; i.i.d. noise per row."""

    dim = 3
    noise_unit = "m, rad"
    groups = (np.array([0, 1, 2]),)

    def __init__(self, position: np.ndarray, sigma: np.ndarray) -> None:
        self.position, self.R = np.asarray(position, float), np.diag(np.square(sigma))

    def h(self, p_world: np.ndarray) -> np.ndarray:
        d = np.asarray(p_world[:3], float) - self.position
        r = float(np.linalg.norm(d))
        return np.array([r, np.arctan2(d[1], d[0]), np.arcsin(d[2] / r)])

    def jacobian(self, p_world: np.ndarray) -> np.ndarray:
        d = np.asarray(p_world[:3], float) - self.position
        r2 = float(d @ d)
        r, rho2 = np.sqrt(r2), d[0] ** 2 + d[1] ** 2
        rho = np.sqrt(rho2)
        return np.array([d / r,
                         [-d[1] / rho2, d[0] / rho2, 0.0],
                         [-d[0] * d[2] / (r2 * rho), -d[1] * d[2] / (r2 * rho), rho / r2]])

    def noise_cov(self, frame: Frame, rows: np.ndarray) -> np.ndarray:
        return self.R[np.ix_(rows, rows)]

    def point(self, frame: Frame, rows: np.ndarray | None = None) -> TriangulatedPoint | None:
        z = np.asarray(frame.z, float)
        if not np.isfinite(z).all():
            return None
        r, az, el = z
        p = self.position + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        J_inv = np.linalg.inv(self.jacobian(p))                 # dp/dz at the point
        return TriangulatedPoint(p, J_inv @ self.R @ J_inv.T, 0.0, 0)

    def frames(self, track: RangeBearingTrack) -> list[Frame]:
        return [Frame(float(t), self.check_frame(z)) for t, z in zip(track.t_s, track.z)]

    def check_frame(self, z: object) -> np.ndarray:
        out = np.asarray(z, dtype=float)
        if out.shape != (3,):
            raise InvalidInputError(f"a range-bearing measurement is (3,), got {out.shape}")
        return out

    def rows(self, frame: Frame) -> np.ndarray:
        return np.isfinite(np.asarray(frame.z, float))


@pytest.fixture(scope="module")
def sensor() -> RangeBearing:
    return RangeBearing(SENSOR_AT, SIGMA)


def _track(sensor: RangeBearing, rng: np.random.Generator) -> tuple[RangeBearingTrack, np.ndarray]:
    p = thesis_throw(T)
    z = np.stack([sensor.h(q) for q in p]) + rng.normal(0.0, SIGMA, (len(T), 3))
    return RangeBearingTrack(T, z), p


def test_the_protocol_is_all_it_needs(sensor):
    assert isinstance(sensor, estim.ballistic.sensors.SensorModel)
    assert not hasattr(sensor, "h_and_jacobian") and not hasattr(sensor, "gtsam_factors")
    p = thesis_throw(np.array([0.2]))[0]
    eps = 1e-6
    J_num = np.stack([(sensor.h(p + eps * e) - sensor.h(p - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(sensor.jacobian(p), J_num, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("method", [n for n, c in capabilities.BACKENDS.items() if c.sensors == capabilities.ANY])
def test_every_backend_estimates_with_a_user_sensor(sensor, method):
    rng = np.random.default_rng(7)
    track, p_true = _track(sensor, rng)
    x_true = np.r_[p_true[-1], _velocity(T)[-1]]
    caps = capabilities.BACKENDS[method]
    if caps.batch:
        est = estim.estimate_ballistic(sensor, track, method)
    else:
        tracker = estim.OnlineTracker(sensor, method)
        for t, z in zip(track.t_s, track.z):
            est = tracker.update(t, z)
    mean, cov = est.state_at(T[-1])
    err = mean - x_true
    nees = float(err @ np.linalg.solve(cov, err))
    assert nees < 30.0                                   # chi2(6) at 1 - 1e-5 is ~ 33
    assert np.linalg.norm(err[:3]) < 0.015


def test_drag_is_estimated_through_a_user_sensor(sensor):
    rng = np.random.default_rng(8)
    track, _ = _track(sensor, rng)
    est = estim.estimate_ballistic(sensor, track, "gtsam_drag")
    assert est.method == "gtsam_drag" and est.drag_k_per_m is not None


def test_the_bound_takes_a_user_sensor_and_gtsam_is_near_it(sensor):
    plane = estim.Plane.x_equals(-3.0)
    x0 = np.r_[thesis_throw(T[:1])[0], _velocity(T[:1])[0]]
    bound = estim.crlb_crossing(sensor, T, x0, None, plane)
    errors = []
    for seed in range(40):
        track, _ = _track(sensor, np.random.default_rng(100 + seed))
        est = estim.estimate_ballistic(sensor, track, "gtsam")
        errors.append(est.crossing(plane).p_world - bound.p_world)
    mse = np.mean(np.sum(np.square(errors), axis=1))
    assert 0.6 < mse / np.trace(bound.cov_p) < 1.6            # efficient, within Monte-Carlo spread of 40 runs


def test_closed_forms_refuse_a_user_sensor_clearly(sensor):
    track, _ = _track(sensor, np.random.default_rng(1))
    with pytest.raises(InvalidInputError, match="closed form for estim.PixelModel and estim.PointModel"):
        estim.estimate_ballistic(sensor, track, "lsq")
    with pytest.raises(InvalidInputError, match="stereo"):
        estim.estimate_ballistic(sensor, track, "thesis")
    with pytest.raises(InvalidInputError, match="sigma_px is given twice"):
        estim.estimate_ballistic(sensor, track, "gtsam", sigma_px=0.5)


def test_a_broken_sensor_is_refused_by_name():
    class Half:
        dim = 3
        noise_unit = "m"
        groups = (np.array([0, 1]),)

        def h(self, p): ...
        def jacobian(self, p): ...
        def noise_cov(self, frame, rows): ...
        def point(self, frame, rows=None): ...
        def frames(self, track): ...
        def check_frame(self, z): ...
        def rows(self, frame): ...

    with pytest.raises(InvalidInputError, match="groups must split the rows"):
        estim.OnlineTracker(Half(), "ukf")

    class NoPoint:
        dim = 3

    with pytest.raises(InvalidInputError, match="lacks"):
        estim.OnlineTracker(NoPoint(), "ukf")


def test_sensors_never_import_gtsam():
    """The sensor models load and work in a process where gtsam cannot be imported."""
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'gtsam' or name.startswith('gtsam.'):\n"
        "            raise ImportError('gtsam is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import numpy as np\n"
        "import estim.ballistic.sensors as s\n"
        "from estim.ballistic.sensors import pixels, points, base\n"
        "m = s.PointModel(0.003)\n"
        "assert m.point(s.Frame(0.0, np.zeros(3))) is not None\n"
        "assert 'gtsam' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_a_tracker_assembled_by_hand_takes_the_user_sensor_as_it_is(sensor):
    from estim.ballistic import Motion, Tracker
    from estim.ballistic.backends.filter_backend import FilterBackend
    from estim.ballistic.backends.online_smoother import SmootherBackend

    track, p_true = _track(sensor, np.random.default_rng(9))
    motion = Motion()
    for backend in (FilterBackend("ukf", sensor, motion), SmootherBackend("isam2", sensor, motion)):
        tracker = Tracker(sensor, motion, backend)
        for t, z in zip(track.t_s, track.z):
            est = tracker.update(t, z)
        assert np.linalg.norm(est.mean[:3] - p_true[-1]) < 0.015
    with pytest.raises(InvalidInputError, match="not a rig"):
        Tracker(estim.StereoRig(*[estim.Camera.look_at(np.diag([500.0, 500.0, 1.0]) + np.array(
            [[0, 0, 160], [0, 0, 120], [0, 0, 0]]), c, (0, 0, 1), (320, 240), name=n)
            for c, n in (((3, -1, 1), "a"), ((3, 1, 1), "b"))]), motion, FilterBackend("ukf", sensor, motion))
