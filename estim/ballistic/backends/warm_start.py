"""Where the batch smoother's Gauss-Newton begins: for gravity-only tracks (`gravity_start`),
and through a bounce (`filtered_start`, at the end).

With gravity only, every frame's position is linear in the state at the reference time,
``p_k = p + v tau_k - g tau_k^2 / 2 e_z`` (eq. 4.7-4.9, Lund 2002), so the track's most
likely trajectory under hard dynamics is a least-squares problem in 6 numbers. A few
Gauss-Newton steps on it, from the consensus start, with h and H of all frames in one
vectorised pass (`SensorModel.h_and_jacobian_batch`), cost ~30 us each. GTSAM's Gauss-Newton
on the whole graph (one state per frame, dynamics soft only by the process-noise floor, which
moves its optimum by ~1e-7 m) then starts that close and stops after one step, where from the
consensus start, centimetres off at the far end of a track, it takes three at ~0.15 ms
each. The answer is still GTSAM's: this moves only the point its iterations begin from.

The refined start is used only when it is consistent with the consensus start and with
the data: finite, a lower measurement cost, a state change inside the consensus
covariance's 6-dof chi-square gate, and no observation (a camera's pixel pair, or a point)
outside the track-wise chi-square gate (Bonferroni: the gate probability's complement
shared among the track's observations, so that a clean track of 4,000 observations is not
refused by chance a third of the time). A track with an outlier the consensus did not see
(it looks only at the first frames) therefore starts from the consensus start, as before
this refinement existed: with a robust kernel, whose cost has more than one minimum, the
start that an outlier pulled is not the one to begin from.
"""

from __future__ import annotations

import numpy as np

from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.init import InitResult
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import DEFAULT_PRIOR, ParamPrior
from estim.ballistic.sensors import PixelModel
from estim.ballistic.sensors.base import Frame, SensorModel, chi2_gates
from estim.typing import BoolArray, FloatArray

LATE_START_FRAMES = 3   # a filter that begins more frames than this into the track began late
MAX_STEPS = 10       # a consensus from the first 3 of 2,000 frames 0.3 ms apart is 6 m/s off: 6 steps
STEP_TOL = 1e-6      # [m, m/s]: the gap left is then ~1e-9 (the iteration converges quadratically here)


def gravity_start(sensor: SensorModel, frames: list[Frame], rows: list[BoolArray], model: BallisticModel,
                  start: InitResult, gate_probability: float) -> FloatArray:
    """The hard-dynamics least-squares state at ``start.t_ref_s`` from every used row of
    `frames`, or ``start.x`` when the refinement is not consistent with it or with the data
    (module docstring; `gate_probability` is the outlier policy's).

    Every row weighs the same (a pixel model's noise is isotropic; per-frame point
    covariances are left out: this is a start, and GTSAM's solve weighs each measurement as
    it should).
    """
    x0 = np.asarray(start.x, dtype=np.float64)
    n = len(frames)
    used = np.array(rows)                                              # (N, dim)
    z = np.where(used, np.array([sensor.flat(f) for f in frames]), 0.0)
    tau = np.array([f.t_s for f in frames]) - start.t_ref_s
    powers = np.stack([np.ones(n), tau, tau**2])                        # (3, N)
    drop = 0.5 * model.g * tau**2

    def residual(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        X = x[:3] + tau[:, None] * x[3:6]
        X[:, 2] -= drop
        h, H = sensor.h_and_jacobian_batch(X)
        return np.where(used, z - h, 0.0), H

    def step(r: FloatArray, H: FloatArray) -> FloatArray | None:
        # J = [H, tau H] per frame (unused rows zeroed): J^T J and J^T r from per-frame sums
        # weighted by 1, tau and tau^2, as in `init.fit_state`
        Hu = H * used[:, :, None]
        Ht = Hu.transpose(0, 2, 1)
        HtH = (Ht @ Hu).reshape(n, 9)
        Htr = (Ht @ r[:, :, None])[..., 0]                              # (N, 3)
        sums = (powers @ HtH).reshape(3, 3, 3)
        info = np.empty((6, 6))
        info[:3, :3], info[:3, 3:], info[3:, :3], info[3:, 3:] = sums[0], sums[1], sums[1], sums[2]
        try:
            return np.linalg.solve(info, (powers[:2] @ Htr).reshape(6))
        except np.linalg.LinAlgError:
            return None

    x = x0.copy()
    r, H = residual(x)
    cost0 = cost = float((r * r).sum())
    for _ in range(MAX_STEPS):
        if not np.isfinite(cost) or cost > cost0:
            return x0
        dx = step(r, H)
        if dx is None or not np.isfinite(dx).all():
            return x0
        x = x + dx
        if np.abs(dx).max() < STEP_TOL:
            break    # the cost is not evaluated again: a step this short cannot raise it
        r, H = residual(x)
        cost = float((r * r).sum())
    else:
        return x0    # not converged in MAX_STEPS
    d = x - x0
    try:
        moved = float(d @ np.linalg.solve(start.P[:6, :6], d))
    except np.linalg.LinAlgError:
        return x0
    if not moved <= chi2_gates(gate_probability, (6,))[6]:
        return x0
    # every observation against the track-wise gate, at the last point evaluated (a step of
    # under STEP_TOL before x)
    r2 = r * r / sensor.noise_scale() ** 2
    seen = [used[:, group].all(axis=1) for group in sensor.groups]
    n_obs = max(sum(int(m.sum()) for m in seen), 1)
    gates = chi2_gates(1.0 - (1.0 - gate_probability) / n_obs, {len(g) for g in sensor.groups})
    for group, m in zip(sensor.groups, seen):
        if (r2[m][:, group].sum(axis=1) > gates[len(group)]).any():
            return x0
    return x


def filtered_start(sensor: SensorModel, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                   prior: ParamPrior | None, policy: OutlierPolicy) -> tuple[FloatArray, float] | list | None:
    """The start of a batch graph through a bounce: one state [p, v, (k), (omega)] and its time,
    whose flight through the model (and the table) fits the whole track; failing that the
    filter's state at every frame (a list); None when the filter does not start.

    A UKF runs over the track first; it has followed the measurements through the bounce. Its
    per-frame states jump at every update, and against the near-hard dynamics of the graph
    Gauss-Newton's first step from them can land past the bounce in another minimum; carrying
    one early state through the bounce instead puts every later frame far off when the spin of
    the start is off (the bounce turns a spin error into outgoing velocity). So the start is the
    filter's state at the last frame before the first bounce it saw, fitted by the damped
    Gauss-Newton on growing windows past the bounce of `init_bounce` (hard dynamics, every
    frame): a trajectory consistent everywhere, from which the graph's Gauss-Newton converges
    in a step or two. Without a bounce in the track, the filter's last state.
    """
    from estim.ballistic.backends.filter_backend import filter_tracker
    from estim.ballistic.init_bounce import refine_through_bounce

    tracker = filter_tracker(sensor, "ukf", model=model, layout=layout, prior=prior, policy=policy)
    for frame in frames:
        tracker.advance(frame)
    est = tracker.estimate
    late = est is None or sum(f.t_s < est.t_first_s for f in frames) > LATE_START_FRAMES
    if late and isinstance(sensor, PixelModel):
        # the filter began late (the cameras saw the first frames one at a time): the table fixes
        # the depth of the frames a single camera saw (`init_bounce`)
        from estim.ballistic.init_bounce import bounce_start

        found = bounce_start(sensor, frames, model, layout, prior)
        if found is not None:
            return found.x, found.t_ref_s
    if est is None:
        return None
    if est.anchors:
        x, t_ref = np.array(est.anchors[0].x), est.anchors[0].t_s    # a frame or two before the first bounce
    else:                                        # no bounce seen (or the filter began after it): its first frame
        at = est.full_state_at if layout.dim > 6 else est.state_at
        x, t_ref = np.array(at(est.t_first_s)[0]), est.t_first_s
    result = refine_through_bounce(sensor, frames, model, layout, prior or DEFAULT_PRIOR, x, t_ref, spin_starts=False)
    if result is not None:
        return result.x, result.t_ref_s
    # no trajectory fits the whole track from that state (e.g. a filter that began after a bounce
    # its cameras saw one at a time): the filter's per-frame trajectory, carried back before it began
    at = est.full_state_at if layout.dim > 6 else est.state_at
    return [np.array(at(f.t_s)[0]) for f in frames]
