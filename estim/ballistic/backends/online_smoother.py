"""Causal factor-graph smoothing as a tracker backend (`SmootherBackend`): ISAM2 and fixed-lag.

The `Tracker`'s initiator starts the graph from its inlier frames, and every later
frame is gated against the prediction before its factors enter the graph, so an
outlier never reaches ISAM2 (a robust kernel cannot save a state that already took
one). The graph holds one Vector6 X(k) = [p; v] per frame (`online_factors.StateFactors`):
each frame's measured rows enter as one factor linear in X(k), linearised at the
prediction; the gravity step is one linear factor, drag and spin one Python factor.
The gravity-only graph is linear: ISAM2 (QR) solves it exactly without
relinearising, and the marginal covariance of the newest state is one 6x6 block of
the root clique. After `REFINE_AT_FRAMES` frames the older frames are linearised
again at their estimates, which keeps the newest state within a small fraction of
a standard deviation of the batch optimum of the pixel factors on the frames so far;
`refine` brings it onto it. ISAM2 keeps the whole track; the fixed-lag smoother
marginalises what is older than `lag_s`.

Clock offsets (ISAM2, `set_clock`): one D(c) per camera after the first beside the states, and
the pixels of those cameras as `clock_factors.ClockFactors` on X(k) and D(c) (nonlinear: ISAM2
relinearises them). The frames come on the reference clock shifted by the start offsets
(`clock.ClockAligner`), which also says which camera the next frame is from, so `predict` carries
the state on to that camera's exposure and widens the gate by the offset's variance.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, W, X

from estim.ballistic.backends import factor_graph as fg
from estim.ballistic.backends import online_factors
from estim.ballistic.backends.clock_factors import ClockFactors, ClockSetup
from estim.ballistic.capabilities import check_robust
from estim.ballistic.clock import TimeOffsets
from estim.ballistic.init import InitResult
from estim.ballistic.models import ParamLayout, check_process_noise
from estim.ballistic.parts import Motion
from estim.ballistic.sensors.base import Frame, SensorModel, TriangulatedPoint, sensor_model
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float

SMOOTHERS = ("isam2", "fixed_lag")
RELINEARIZE_THRESHOLD = 1e-4   # ISAM2: relinearise variables whose delta exceeds this [m, m/s, 1/m, rad/s]
NONLINEAR_RELINEARIZE_SKIP = 10   # ISAM2 updates between relinearisations with drag or spin
# Through a bounce the older frames' factors were linearised on a flight whose bounce the frames
# after it move (the bounce turns a spin error into outgoing velocity): the updates of the first
# frames after a bounce relinearise every factor that moved (a few dearer updates per bounce).
RELINEARIZE_AFTER_BOUNCE = 4
# After this many frames of a track, every frame is linearised again at its estimate
# (`SmootherBackend.refine_measurements`). The early frames were linearised at predictions a few mm
# off; later predictions are good to ~0.1 mm. 1.5x apart: on average < 3 rebuilt factors per frame.
REFINE_AT_FRAMES = frozenset(round(6 * 1.5**i) for i in range(6))      # 6, 9, 14, 20, 30, 46


def check_lag(lag_s: object) -> float:
    """`lag_s` as a finite float > 0 [s]."""
    return as_float(lag_s, "lag_s", positive=True)


class SmootherBackend:
    """ISAM2 or fixed-lag smoothing as a `parts.Backend`: one solver update per frame.

    Parameters
    ----------
    kind : {"isam2", "fixed_lag"}
        ``gtsam.ISAM2`` keeps the whole graph (a full smoother, updated
        incrementally); ``gtsam.IncrementalFixedLagSmoother`` marginalises
        variables older than `lag_s`, bounding the cost per update.
    sensor : SensorModel
    motion : Motion
    process_noise_q : float
        White acceleration noise density [m^2/s^3] (0: ballistic, with the floor).
    robust : {None, "huber", "cauchy"}
        Robust kernel on the measurement factors.
    lag_s : float
        Smoother lag [s] for "fixed_lag" (> 0).
    """

    point_updates = False

    def __init__(self, kind: str, sensor: SensorModel, motion: Motion, process_noise_q: float = 0.0, *,
                 robust: str | None = None, lag_s: float = 0.3) -> None:
        if kind not in SMOOTHERS:
            raise InvalidInputError(f"backend must be 'isam2' or 'fixed_lag', got {kind!r}")
        check_robust(robust)
        sensor = sensor_model(sensor)
        self.name, self.sensor, self.motion = kind, sensor, motion
        self.model, self.layout = motion.model, motion.layout
        self.lag_s, self.robust = check_lag(lag_s), robust
        self.q = fg.q_effective(check_process_noise(process_noise_q), sensor.noise_scale(), sensor.noise_unit)
        self._clock: ClockFactors | None = None
        self.next_camera: int | None = None     # the camera of the next frame, when the clocks differ
        self.reset()

    def set_clock(self, setup: ClockSetup | None) -> None:
        """Estimate the clock offsets of `setup` from the next `begin` on (module docstring)."""
        if setup is not None and self.name != "isam2":
            raise InvalidInputError("time_offsets='estimate' online is an ISAM2 graph: use method 'isam2' "
                                    f"(the {self.name!r} smoother marginalises the offsets' evidence away)")
        self._clock = None if setup is None else ClockFactors(self.sensor, self.model, self.layout,
                                                              fg.spin_per_frame(self.model, self.layout),
                                                              self.robust, setup)
        self.reset()

    def reset(self) -> None:
        params = gtsam.ISAM2Params()
        params.setFactorization("QR")
        self._factors = online_factors.StateFactors(self.sensor, self.model, self.layout, self.q, self.robust)
        if self._factors.linear and self.robust is None and getattr(self, "_clock", None) is None:
            # Every factor is linear in the X(k) (gravity, frames as points or rows linearised at
            # the prediction): ISAM2 solves the graph exactly, and relinearising would change nothing.
            params.enableRelinearization = False
        else:
            params.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
            # With drag or spin every Python dynamics factor that touches an estimated parameter is
            # relinearised whenever that parameter moves (every frame, early on). Relinearising every
            # NONLINEAR_RELINEARIZE_SKIP updates instead costs several times less and moves the
            # crossing by a small fraction of a millimetre against the batch optimum (the step of each
            # update is still a full Gauss-Newton step). A robust kernel alone re-weights every update.
            params.relinearizeSkip = 1 if self._factors.linear else NONLINEAR_RELINEARIZE_SKIP
        self._solver = gtsam.ISAM2(params) if self.name == "isam2" else \
            gtsam.IncrementalFixedLagSmoother(self.lag_s, params)
        self._isam = self._solver if self.name == "isam2" else self._solver.getISAM2()
        self._k = -1                       # key index of the last frame in the graph
        self._relinearise_left = 0         # updates still to relinearise everything (after a bounce)
        self._t_k: float | None = None
        self._x_last: FloatArray | None = None
        self._P_last: FloatArray | None = None
        self._x_pred: FloatArray | None = None
        self._t_pred: float | None = None
        self._measured: dict[int, tuple[Frame, BoolArray, int]] = {}   # k -> frame, rows, factor index
        self._offsets: tuple[FloatArray, FloatArray] | None = None       # D(c) and their covariance, last read

    def begin(self, start: InitResult, frames: list[Frame]) -> None:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        stamps: dict[int, float] = {}
        for f in fg.parameter_priors(self.layout, self.motion.prior):
            graph.add(f)
        per_frame = self._factors.per_frame
        fg.insert_parameters(values, start.x, ParamLayout(self.layout.drag, self.layout.spin and not per_frame))
        if self._clock is not None:
            for f in self._clock.priors():
                graph.add(f)
            self._clock.insert(values)
        measured = []
        for i, frame in enumerate(frames):
            if i > 0:
                graph.add(self._factors.dynamics(i - 1, i, frame.t_s - frames[i - 1].t_s))
            x = self.model.propagate_state(start.x, frame.t_s - start.t_ref_s, self.layout)
            rows = self._native_rows(self.sensor.rows(frame))
            f = self._factors.measurement(i, frame, rows, x) if rows.any() else None
            if f is not None:
                measured.append((i, frame, rows, graph.size()))
                graph.add(f)
            if self._clock is not None:
                for cf in self._clock.online(i, frame, self.sensor.rows(frame)):
                    graph.add(cf)
            self._factors.insert(values, i, x)
            stamps[X(i)] = frame.t_s
            if per_frame:
                stamps[W(i)] = frame.t_s
        new = self._solve(graph, values, stamps, len(frames) - 1, frames[-1].t_s)
        self._measured = {i: (frame, rows, new[j]) for i, frame, rows, j in measured}
        # The consensus start is a few mm off: linearise its frames again at the solution.
        self.refine_measurements()

    def predict(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """The state carried to t_s (kept as the next frame's initial value) and its position covariance."""
        dt = t_s - self._t_k
        x, P_ = self._x_last, self._P_last
        if self._factors.linear:              # closed form of the exact gravity step (eq. 4.7-4.9, Lund 2002)
            x_pred = x.copy()
            x_pred[:3] += dt * x[3:6]
            x_pred[2] -= 0.5 * self.model.g * dt * dt
            x_pred[5] -= self.model.g * dt
            P_pp = P_[:3, :3] + dt * (P_[:3, 3:6] + P_[3:6, :3]) + (dt * dt) * P_[3:6, 3:6]
        else:
            mean = x.copy()
            if self.layout.drag:
                mean[6] = max(mean[6], 0.0)     # as BallisticEstimate.state_at
            x_pred, Phi = self.model.propagate_state_jacobian(mean, dt, self.layout)
            J = Phi[:3]
            P_pp = J @ P_ @ J.T
        self._x_pred, self._t_pred = x_pred, t_s
        c = self.next_camera
        if self._clock is not None and c is not None and c > 0 and self._offsets is not None:
            # camera c exposed at t_s + (D(c) - base_c): the gate's position and its spread
            d, cov_d = self._offsets
            s = self._clock.shift_s(c, d[c])
            x_c = self.model.propagate_state(x_pred, s, self.layout)
            v = x_c[3:6]
            return x_c[:3], P_pp + cov_d[c, c] * np.outer(v, v)
        return x_pred[:3], P_pp

    def update(self, frame: Frame, rows: BoolArray, gate_nis: float,
               point: TriangulatedPoint | None = None) -> float | None:
        k0, t0 = self._k, self._t_k
        k = k0 + 1
        if self._t_pred == frame.t_s:
            x_pred = self._x_pred
        else:
            x_pred = self.model.propagate_state(self._x_last, frame.t_s - t0, self.layout)
        native = self._native_rows(rows)
        factor = self._factors.measurement(k, frame, native, x_pred) if native.any() else None
        clocked = [] if self._clock is None else self._clock.online(k, frame, rows)
        if factor is None and not clocked:
            return None
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._factors.dynamics(k0, k, frame.t_s - t0))
        if factor is not None:
            graph.add(factor)
        for cf in clocked:
            graph.add(cf)
        # At REFINE_AT_FRAMES the older frames are linearised again, in the same update (gravity
        # only: with drag or spin that update would relinearise the Python dynamics factors too).
        again, remove = self._relinearised(graph) if k + 1 in REFINE_AT_FRAMES and self._factors.linear \
            else ([], [])
        values = gtsam.Values()
        self._factors.insert(values, k, x_pred)
        stamps = {X(k): frame.t_s, W(k): frame.t_s} if self._factors.per_frame else {X(k): frame.t_s}
        table = self.model.table
        if table is not None and table.bounced_between(self._x_last[3:6], x_pred[3:6]):
            self._relinearise_left = RELINEARIZE_AFTER_BOUNCE
        force = self._relinearise_left > 0
        self._relinearise_left = max(self._relinearise_left - 1, 0)
        new = self._solve(graph, values, stamps, k, frame.t_s, force=force, remove=remove)
        n_new = 1 + (factor is not None) + len(clocked)
        if factor is not None:
            self._measured[k] = (frame, native, new[1])
        self._renumber(again, new[n_new:])
        return gate_nis

    def _native_rows(self, rows: BoolArray) -> BoolArray:
        """The rows measured by the sensor's own factors (without the cameras whose clock is estimated)."""
        return rows if self._clock is None else self._clock.setup.native_rows(rows)

    def coast(self, t_s: float) -> bool:
        """A frame without measurement adds nothing to the graph: the state stays at the last frame."""
        return False

    def end_frame(self) -> None:
        """Nothing to do after a frame (the solver was updated in `update`)."""

    def _solve(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float],
               k: int, t_s: float, force: bool = False, remove: list[int] | None = None) -> list[int]:
        """One solver update with the new factors and values (and without the factors `remove`);
        read back the state of frame k. Returns the indices of the new factors."""
        remove = remove or []
        if self.name == "isam2":
            result = self._solver.update(graph, values, remove, force_relinearize=force)
        else:
            stamps = dict(stamps)
            if self.layout.drag:
                stamps[K(0)] = t_s         # keep the parameters inside the lag window
            if self.layout.spin and not self._factors.per_frame:
                stamps[W(0)] = t_s
            self._solver.update(graph, values, stamps, remove)
            result = self._solver.getISAM2Result()
        self._x_last = online_factors.read_online_state(self._isam, k, self.layout, self._factors.per_frame)
        self._k, self._t_k = k, t_s
        return list(result.getNewFactorsIndices())

    def _relinearised(self, graph: gtsam.NonlinearFactorGraph) -> tuple[list[int], list[int]]:
        """Add to `graph` every frame's measurement factor still in the solver, linearised
        again at the current estimate. Returns the frames (in order) and the old factors' indices."""
        isam = self._isam
        self._measured = {k: m for k, m in self._measured.items() if isam.valueExists(X(k))}
        frames, remove = [], []
        for k, (frame, rows, index) in self._measured.items():
            f = self._factors.measurement(k, frame, rows, isam.calculateEstimateVector(X(k)))
            if f is not None:
                frames.append(k)
                remove.append(index)
                graph.add(f)
        return frames, remove

    def _renumber(self, frames: list[int], indices: list[int]) -> None:
        for k, index in zip(frames, indices):
            frame, rows, _ = self._measured[k]
            self._measured[k] = (frame, rows, index)

    def refine_measurements(self, force: bool = False) -> None:
        """Every frame's measurement factor linearised again at the current estimate; with
        `force`, the nonlinear dynamics relinearised too (then it is a Gauss-Newton step)."""
        graph = gtsam.NonlinearFactorGraph()
        frames, remove = self._relinearised(graph)
        self._renumber(frames, self._solve(graph, gtsam.Values(), {}, self._k, self._t_k, force, remove))

    def refine(self, iterations: int = 1) -> None:
        """Gauss-Newton iterations without new data (`refine_measurements`).

        `update` linearises each new frame at its prediction, so the newest states
        sit slightly off the batch optimum of the pixel factors; a refine after the
        last frame brings ISAM2 onto it (quadratic convergence).
        """
        for _ in range(int(iterations)):
            self.refine_measurements(force=True)

    def state(self) -> tuple[FloatArray, FloatArray, float, dict[str, Any]]:
        extra: dict[str, Any] = {"frame_key": self._k, "q_m2ps3": self.q}
        if self._clock is not None:
            keys = self._factors.keys(self._k)
            d_keys = self._clock.setup.keys
            joint = self._isam.jointMarginalCovariance(keys + d_keys)
            full = fg.state_block(joint.at, keys + d_keys)
            n_state = full.shape[0] - len(d_keys)
            cov = full[:n_state, :n_state]
            n = len(self._clock.setup.base_s)
            d = np.zeros(n)
            cov_d = np.zeros((n, n))
            for c, key in zip(self._clock.setup.cameras, d_keys):
                d[c] = self._isam.calculateEstimateDouble(key)
            cov_d[1:, 1:] = 0.5 * (full[n_state:, n_state:] + full[n_state:, n_state:].T)
            self._offsets = (d, cov_d)
            extra["time_offsets"] = TimeOffsets(tuple(self.sensor.rig.names), d, cov_d)
        elif self.layout.dim == 6:
            cov = self._isam.marginalCovariance(X(self._k))        # the root clique's 6x6 block
        else:
            keys = self._factors.keys(self._k)
            cov = fg.state_block(self._isam.jointMarginalCovariance(keys).at, keys)
        self._P_last = cov
        return self._x_last, cov, self._t_k, extra
