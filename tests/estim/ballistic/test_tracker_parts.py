"""A Tracker is assembled from parts; each part is a public protocol a user can replace."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic import Motion, RestartPolicy, Tracker
from estim.ballistic.backends.filter_backend import FilterBackend
from estim.ballistic.backends.online_smoother import SmootherBackend
from estim.ballistic.gating import Gate
from estim.ballistic.init import RobustInitialiser
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.parts import NO_RESTARTS, Backend, Gater, Initiator
from estim.errors import InvalidInputError
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03


def _uv(rig, rng, sigma_px=0.5):
    p = thesis_throw(T)
    return np.stack([cam.project(p) for cam in rig.cameras], axis=1) + rng.normal(0.0, sigma_px, (len(T), 2, 2))


@pytest.mark.parametrize("method", ["kf", "ukf_drag", "isam2"])
def test_assembled_by_hand_equals_the_short_form(rig, method):
    uv = _uv(rig, np.random.default_rng(1))
    short = estim.OnlineTracker(rig, method, sigma_px=0.5)
    sensor = estim.PixelModel(rig, 0.5)
    backend_name = method.split("_")[0]
    motion = Motion(BallisticModel(), ParamLayout(drag=method.endswith("_drag")))
    backend = (FilterBackend(backend_name, sensor, motion) if backend_name in ("kf", "ukf")
               else SmootherBackend(backend_name, sensor, motion))
    by_hand = Tracker(sensor, motion, backend)
    assert isinstance(short, Tracker) and by_hand.method == short.method == method
    for t, z in zip(T, uv):
        a, b = short.update(t, z), by_hand.update(t, z)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a.mean, b.mean)
            np.testing.assert_array_equal(a.cov, b.cov)


class CountingGate:
    """A user's gater: the shipped gate, counting what it is asked."""

    def __init__(self, sensor):
        self.inner, self.calls = Gate(sensor, 0.9999), 0

    def check(self, frame, rows, p_pred, P_pp):
        self.calls += 1
        return self.inner.check(frame, rows, p_pred, P_pp)

    def check_point(self, point, rows, p_pred, P_pp):
        self.calls += 1
        return self.inner.check_point(point, rows, p_pred, P_pp)


class PatientInitiator:
    """A user's initiator: the shipped consensus, but only from the 8th point on."""

    def __init__(self, inner):
        self.inner, self.seen = inner, 0

    @property
    def n_refused(self):
        return self.inner.n_refused

    def add(self, t_s, point):
        self.seen += point is not None
        return self.inner.add(t_s, point)

    def try_initialise(self):
        return self.inner.try_initialise() if self.seen >= 8 else None

    def reset(self):
        self.inner.reset()
        self.seen = 0

    def fresh(self):
        return PatientInitiator(self.inner.fresh())


class PointAverager:
    """A user's backend: constant-velocity least squares on the gated 3-D points, gravity known.

    Deliberately simple (no library filter): it holds every accepted point and refits
    [p, v] at the last one by weighted least squares on p + v tau - g tau^2/2 e_z.
    """

    name = "points_lsq"
    point_updates = True

    def __init__(self, g=9.82):
        self.g = g
        self.reset()

    def reset(self):
        self.points, self.t = [], None

    def begin(self, start, frames):
        self.points = [(start.t_ref_s, start.x[:3], start.P[:3, :3])]
        self.x, self.P, self.t = start.x[:6].copy(), start.P[:6, :6].copy(), start.t_ref_s

    def predict(self, t_s):
        dt = t_s - self.t
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        p = F[:3] @ self.x - np.array([0.0, 0.0, 0.5 * self.g * dt * dt])
        return p, F[:3] @ self.P @ F[:3].T

    def update(self, frame, rows, gate_nis, point):
        if point is None:
            return None
        self.points.append((frame.t_s, point.p_world, point.R))
        self.t = frame.t_s
        A, b, W = [], [], []
        for t, p, R in self.points:
            tau = t - self.t
            A.append(np.hstack([np.eye(3), tau * np.eye(3)]))
            b.append(p + np.array([0.0, 0.0, 0.5 * self.g * tau * tau]))
            W.append(np.linalg.inv(R))
        info = sum(a.T @ w @ a for a, w in zip(A, W))
        self.P = np.linalg.inv(info)
        self.x = self.P @ sum(a.T @ w @ bb for a, w, bb in zip(A, W, b))
        return gate_nis

    def coast(self, t_s):
        return False

    def end_frame(self):
        pass

    def state(self):
        return self.x, self.P, self.t, {}


def test_a_users_gater_and_initiator_take_the_shipped_ones_place(rig):
    uv = _uv(rig, np.random.default_rng(2))
    sensor = estim.PixelModel(rig, 0.5)
    motion = Motion()
    gate = CountingGate(sensor)
    initiator = PatientInitiator(RobustInitialiser(motion.model, motion.layout, None))
    assert isinstance(gate, Gater) and isinstance(initiator, Initiator)
    tracker = Tracker(sensor, motion, FilterBackend("ekf", sensor, motion), gater=gate, initiator=initiator)
    out = [tracker.update(t, z) for t, z in zip(T, uv)]
    first = next(i for i, e in enumerate(out) if e is not None)
    assert first == 7                                   # the 8th frame: the initiator's own rule
    assert gate.calls == len(T) - first - 1             # every later frame went through the user's gate
    assert out[-1].t_first_s <= T[first]


def test_a_users_backend_tracks_the_throw(rig):
    uv = _uv(rig, np.random.default_rng(3))
    sensor = estim.PixelModel(rig, 0.5)
    backend = PointAverager()
    assert isinstance(backend, Backend)
    tracker = Tracker(sensor, Motion(), backend)
    for t, z in zip(T, uv):
        est = tracker.update(t, z)
    assert est.method == "points_lsq" and est.info["n_updates"] > 10
    truth = thesis_throw(T)[-1]
    err = est.mean[:3] - truth
    assert float(err @ np.linalg.solve(est.cov[:3, :3], err)) < 16.3      # chi2(3) at 0.999
    assert np.linalg.norm(err) < 0.01


def test_restarts_are_a_part_too(rig):
    uv = _uv(rig, np.random.default_rng(4))
    t = T.copy()
    t[10:] += 1.0                                       # a 1 s gap: the shipped policy starts a new throw
    sensor = estim.PixelModel(rig, 0.5)
    motion = Motion()
    runs = {}
    for name, restarts in (("default", None), ("never", NO_RESTARTS), ("patient", RestartPolicy(max_refused_in_a_row=100, max_gap_s=2.0))):
        tracker = Tracker(sensor, motion, FilterBackend("ukf", sensor, motion), restarts=restarts)
        for tt, z in zip(t, uv):
            tracker.update(tt, z)
        runs[name] = tracker.estimate
    assert runs["default"].info["reinitialised"] == 1 and "reinitialised" in runs["default"].flags
    assert runs["never"].info["reinitialised"] == 0 and runs["patient"].info["reinitialised"] == 0


@pytest.mark.parametrize(("method", "restarts"), [(m, "default") for m in ("kf", "ukf_drag", "ekf_drag", "isam2_drag")]
                         + [(m, "never") for m in ("kf", "ukf_drag", "ekf_drag")])
def test_a_minute_without_detections_between_throws(rig, method, restarts):
    """A live stream: a throw, 75 s of frames without the ball, a second throw. The tracker holds the
    first throw's estimate once it is over (or, never restarting, once it cannot be carried further:
    a drag-estimating UKF's sigma points diverged to a raw filterpy ValueError) and tracks the second
    (never restarting, from scratch: no flight is carried past the model's 60 s horizon)."""
    uv = _uv(rig, np.random.default_rng(7))
    sensor = estim.PixelModel(rig, 0.5)
    spec = estim.ballistic.registry.parse(method)
    tracker = spec.make_tracker(rig, sigma_px=0.5) if restarts == "default" else None
    if tracker is None:
        motion = Motion(layout=ParamLayout(drag=spec.estimate_drag))
        tracker = Tracker(sensor, motion, FilterBackend(spec.backend, sensor, motion), restarts=NO_RESTARTS)
    with np.errstate(all="raise"):                     # no overflow reaches the user either
        for t0 in (0.0, 75.0):
            for tt, z in zip(T, uv):
                tracker.update(t0 + tt, z)
            if t0 == 0.0:
                first = tracker.estimate
                for tt in np.arange(0.6, 75.0, 0.5):
                    tracker.update(tt, np.full((2, 2), np.nan))
                held = tracker.estimate
                assert held is not None and np.isfinite(held.p_world).all()
                if restarts == "default":
                    assert held.t_s - first.t_s <= 1.0          # coasted only until the throw was over
    est = tracker.estimate
    assert est is not None and est.t_s == pytest.approx(75.0 + T[-1])
    truth = thesis_throw(T[-1:])[0]
    assert np.linalg.norm(est.p_world - truth) < 0.05    # never restarting too: 75 s is past any flight


def test_parts_that_break_the_protocol_are_named(rig):
    sensor = estim.PixelModel(rig, 0.5)
    motion = Motion()

    class HalfBackend:
        name = "half"

        def predict(self, t_s):
            return None

    with pytest.raises(InvalidInputError, match="HalfBackend is not a Backend: it lacks .*begin"):
        Tracker(sensor, motion, HalfBackend())
    with pytest.raises(InvalidInputError, match="motion must be an estim.ballistic.Motion"):
        Tracker(sensor, "gravity", FilterBackend("ukf", sensor, motion))
    with pytest.raises(InvalidInputError, match="max_gap_s must be > 0"):
        RestartPolicy(max_gap_s=0.0)
    with pytest.raises(InvalidInputError, match="max_refused_in_a_row"):
        RestartPolicy(max_refused_in_a_row=True)
    with pytest.raises(InvalidInputError, match="refine"):
        Tracker(sensor, motion, FilterBackend("ukf", sensor, motion)).refine()


def test_a_joint_prior_is_checked_and_kept_whole():
    from estim.ballistic import ParamPrior

    C = np.diag([0.01, 400.0, 900.0, 100.0])
    C[0, 2] = C[2, 0] = 1.5
    prior = ParamPrior.gaussian([0.1, 0.0, -50.0, 0.0], C)
    both = ParamLayout(drag=True, spin=True)
    np.testing.assert_array_equal(prior.cov(both), C)
    np.testing.assert_array_equal(prior.cov(ParamLayout(drag=True)), C[:1, :1])
    assert prior.spin_std_radps == 30.0 and prior.spin_mean_radps == (0.0, -50.0, 0.0)
    with pytest.raises(InvalidInputError, match="positive definite"):
        ParamPrior.gaussian(np.zeros(4), -np.eye(4))
    with pytest.raises(InvalidInputError, match="mean \\(4,\\)"):
        ParamPrior.gaussian(np.zeros(3), np.eye(4))
    with pytest.raises(InvalidInputError, match="joint_cov"):
        ParamPrior(joint_cov=((1.0, 2.0), (3.0, 4.0)))
