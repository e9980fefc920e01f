"""Batch GTSAM factor-graph smoothing of the ballistic state (`estimate_gtsam`), for any sensor
and motion model (factors: `factor_graph`; measurement factors: `gtsam_sensors`).

The initial trajectory comes from the shared consensus initialiser
(`init.RobustInitialiser`) over the first frames (with gravity only, refined on
every frame's measurements by `warm_start.gravity_start`), propagated through the model
to every frame; then Gauss-Newton (QR, a chain ordering) to a relative error
decrease of `GN_RELATIVE_TOL` or a step under `GN_STEP_TOL`, and the covariance of the last frame's state from
the root clique of GN's last Bayes tree. Where GN does not converge (a wild
detection, a poor start) Levenberg-Marquardt solves from the same start; with
parameters estimated and q below `CONTINUATION_Q_M2PS3`, LM first solves with
soft dynamics, then with the requested q (a handful of steps instead of ~40).
Outliers: after the solve every observation's whitened residual is
chi-square-tested (per observation group: 2 dof per camera, 3 per point); failures
are flagged ("outliers", info["outliers_rejected"]) and, with ``robust=`` given,
removed and the graph solved again. `estimate_gtsam_resumable` keeps the consensus
start for a re-run on more frames (`registry.BatchTracker`).

The online smoothers (ISAM2, fixed-lag) are `online_smoother.SmootherBackend`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, P, V, W

from estim.ballistic.backends import factor_graph as fg
from estim.ballistic.backends.clock_factors import ClockFactors, ClockSetup
from estim.ballistic.backends.gtsam_sensors import SensorFactors
from estim.ballistic.backends.warm_start import filtered_start, gravity_start
from estim.ballistic.capabilities import check_robust
from estim.ballistic.clock import TimeOffsets
from estim.ballistic.estimate import Anchor, BallisticEstimate
from estim.ballistic.gating import OutlierPolicy, chi2_inconsistent, gate_against_start, outlier_flags
from estim.ballistic.init import InitResult, initial_trajectory
from estim.ballistic.models import BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.parts import Motion
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import Frame, SensorModel, chi2_gates
from estim.ballistic.tracker import FEW_FRAMES
from estim.errors import ConvergenceError
from estim.typing import BoolArray, FloatArray

LM_MAX_ITERATIONS = 100
GN_MAX_ITERATIONS = 10
GN_RELATIVE_TOL = 1e-9        # Gauss-Newton stops when the error falls by less (then near LM's optimum)
GN_STEP_TOL = 1e-6            # ... or after a step with no entry longer [m, m/s, 1/m, rad/s]: convergence is
                              # quadratic near the optimum, so the gap left is far smaller than the step
CONTINUATION_Q_M2PS3 = 0.1     # first-stage process noise when parameters are estimated [m^2/s^3]
BATCH_CARRY_SPAN_S = 2.0        # batch start carried in one vectorised pass up to this span [s]


def _levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                         relative_tol: float = 1e-12) -> tuple[gtsam.Values, int]:
    """LM to tight tolerances (noise-free data converge to ~1e-12 m), QR linear solves."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(LM_MAX_ITERATIONS)
    params.setRelativeErrorTol(relative_tol)
    params.setAbsoluteErrorTol(1e-20)
    params.setLinearSolverType("MULTIFRONTAL_QR")  # the stiff dynamics rows condition QR better than Cholesky
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    result = optimizer.optimize()
    return result, int(optimizer.iterations())


def _gauss_newton(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                  ordering: gtsam.Ordering) -> tuple[gtsam.Values, int, float, object] | None:
    """Gauss-Newton (QR, the elimination `ordering`) from `initial`: (values, iterations, final
    error, the Bayes tree of the last step), or None when it fails.

    GN has no safeguard: a step may raise the error (with drag estimated the first step from
    the consensus start often overshoots, and the second lands on the optimum). It fails when
    the error is not finite, or GN runs out of iterations, or it converges above the start's
    error (a wild detection far from the start, a poor start). The last step is below the
    convergence tolerance, so its Bayes tree, linearised one step before the solution, gives the
    solution's covariance (`_root_covariance`) without another elimination.
    """
    with np.errstate(over="ignore", invalid="ignore"):     # a diverging step is refused below (not finite)
        return _gauss_newton_steps(graph, initial, ordering)


def _gauss_newton_steps(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                        ordering: gtsam.Ordering) -> tuple[gtsam.Values, int, float, object] | None:
    values = initial
    e0 = e = float(graph.error(values))
    try:
        for it in range(1, GN_MAX_ITERATIONS + 1):
            tree = graph.linearize(values).eliminateMultifrontal(ordering, gtsam.EliminateQR)
            step = tree.optimize()
            values = values.retract(step)
            e_new = float(graph.error(values))
            if not math.isfinite(e_new):
                return None
            if 0.0 <= e - e_new <= GN_RELATIVE_TOL * e or \
                    (np.abs(step.vector()).max() < GN_STEP_TOL and e_new <= e * (1.0 + GN_RELATIVE_TOL)):
                return (values, it, e_new, tree) if e_new <= e0 * (1.0 + GN_RELATIVE_TOL) else None
            e = e_new
    except RuntimeError:             # an indeterminate linear system on the way
        return None
    return None


def _solve_graph(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, ordering: gtsam.Ordering,
                 soft: Any = None) -> tuple[gtsam.Values, int, float, bool, object]:
    """Gauss-Newton from `initial`; where it fails, Levenberg-Marquardt (after LM on the `soft`
    graph, when given: the continuation of the module docstring; `soft` builds it).

    From the consensus start GN takes 3-4 steps where LM takes as many, each ~2x dearer (the
    damped system); with drag estimated, GN takes ~5 steps on the near-hard dynamics where LM
    needs the soft graph first (~6 + 3 damped steps). Returns (values, iterations, final
    error, converged, the Bayes tree of the last GN step or None).
    """
    gn = _gauss_newton(graph, initial, ordering)
    if gn is not None:
        values, it, e1, tree = gn
        return values, it, e1, True, tree
    it = GN_MAX_ITERATIONS
    start = initial
    if soft is not None:
        start, more = _levenberg_marquardt(soft(), initial, relative_tol=1e-6)
        it += more
    result, more = _levenberg_marquardt(graph, start)
    return result, it + more, float(graph.error(result)), more < LM_MAX_ITERATIONS, None


def _root_covariance(tree: object, keys: list[int]) -> FloatArray | None:
    """Joint covariance of `keys` (blocks in that order) when they are all frontal in the root
    clique of a QR Bayes tree: the root is N(., (R^T R)^-1) with R its frontal block. None otherwise."""
    roots = tree.roots()
    if len(roots) != 1:
        return None
    conditional = roots[0].conditional()
    R = conditional.R()
    frontal, offsets, at = [], {}, 0
    for key in conditional.keys():
        if at >= R.shape[0]:
            break
        offsets[key] = at
        at += fg.key_dim(key)
        frontal.append(key)
    if not set(keys) <= set(frontal):
        return None
    if frontal[-len(keys):] == list(keys):
        # The keys are the last frontals: with R upper triangular, x_last = R_ll^-1 (white
        # noise), so their covariance needs only the trailing block R_ll (the root of a
        # drag graph holds ~17 frames: a 103 x 103 inverse otherwise).
        d = sum(fg.key_dim(key) for key in keys)
        R_inv = np.linalg.inv(R[-d:, -d:])
        return R_inv @ R_inv.T
    idx = np.concatenate([np.arange(offsets[key], offsets[key] + fg.key_dim(key)) for key in keys])
    R_inv = np.linalg.inv(R)
    return (R_inv @ R_inv.T)[np.ix_(idx, idx)]


@functools.lru_cache(maxsize=64)
def _chain_ordering(n_frames: int, layout: ParamLayout, per_frame: bool = False) -> gtsam.Ordering:
    """P(0), V(0), ..., P(n-1), V(n-1), then the parameters: the last frame's state and the
    parameters end in the root clique (`per_frame`: W(k) after each V(k), `fg.spin_per_frame`).
    Cached (elimination only reads an ordering)."""
    ordering = gtsam.Ordering()
    for k in range(n_frames):
        ordering.push_back(P(k))
        ordering.push_back(V(k))
        if per_frame:
            ordering.push_back(W(k))
    if layout.drag:
        ordering.push_back(K(0))
    if layout.spin and not per_frame:
        ordering.push_back(W(0))
    return ordering


def estimate_gtsam(
    sensor: SensorModel,
    track: object,
    *,
    model: BallisticModel = BallisticModel(),
    layout: ParamLayout = ParamLayout(),
    prior: ParamPrior | None = None,
    process_noise_q: float = 0.0,
    robust: str | None = None,
    policy: OutlierPolicy = OutlierPolicy(),
    clock: ClockSetup | None = None,
) -> BallisticEstimate:
    """Batch factor-graph smoothing of a whole track (Gauss-Newton, or Levenberg-Marquardt).

    Parameters
    ----------
    sensor : SensorModel
    track : PixelTrack or PointTrack
        Frames with no measurement are skipped.
    model, layout, prior
        Motion model, estimated parameters and their priors.
    process_noise_q : float
        White acceleration noise density [m^2/s^3] (0: ballistic, with the floor).
    robust : {None, "huber", "cauchy"}
        Robust kernel on the measurement factors; observations whose residual
        fails the gate are then removed and the graph solved again.
    policy : OutlierPolicy
    clock : ClockSetup, optional
        Estimate the clock offsets of the rig's cameras after the first (`clock_factors`): the
        track's frame times are already shifted by ``clock.base_s``; the estimate's
        ``time_offsets`` holds the offsets with their covariance, and its state covariance
        includes their uncertainty (the joint marginal).

    Returns
    -------
    BallisticEstimate
        The smoothed state at the last used frame with its marginal covariance;
        info {"iterations", "initial_error", "final_error", "n_factors",
        "outliers_rejected", "reinitialised"}; flags "few_frames",
        "not_converged", "outliers", "many_outliers", "inconsistent" (a chi-square far
        beyond its degrees of freedom: the solver stayed in a wrong basin).
    """
    return estimate_gtsam_resumable(sensor, track, model=model, layout=layout, prior=prior,
                                    process_noise_q=process_noise_q, robust=robust, policy=policy, clock=clock)[0]


@dataclass(frozen=True, eq=False)
class Resume:
    """What a batch solve leaves for the next solve on the same track with frames appended
    (`registry.BatchTracker` re-runs the batch after every frame): the consensus start
    `start` and the points it refused, `n_refused`. The consensus scans the frames in
    order and stops at the first that agree, so frames appended later leave it as it
    was: a resumed solve is the cold solve, bit for bit, without the consensus (a third
    of a re-run's cost with drag). `first_t_s`, `n_frames`: the frames it came from (a
    resume for other frames is ignored). (Starting from the last solution instead saves
    no further Gauss-Newton steps.) `factors`: the sensor's factor builder, with its cameras.
    """

    start: InitResult
    n_refused: int
    first_t_s: float
    n_frames: int
    factors: SensorFactors


def estimate_gtsam_resumable(sensor: SensorModel, track: object, *, model: BallisticModel = BallisticModel(),
                             layout: ParamLayout = ParamLayout(), prior: ParamPrior | None = None,
                             process_noise_q: float = 0.0, robust: str | None = None,
                             policy: OutlierPolicy = OutlierPolicy(),
                             resume: Resume | None = None,
                             clock: ClockSetup | None = None,
                             _start: InitResult | None = None) -> tuple[BallisticEstimate, Resume]:
    """`estimate_gtsam`, with the consensus start of `resume` when it comes from the same
    track's first frames; also returns the `Resume` of this solve. (`_start`: the start of
    `_rescued`'s second solve.)"""
    check_robust(robust)
    process_noise_q = check_process_noise(process_noise_q)
    measured = [(f, r) for f in sensor.frames(track) for r in (sensor.rows(f),) if r.any()]
    frames, rows = [f for f, _ in measured], [r for _, r in measured]
    if _start is not None:
        start, n_refused, sensor_factors = _start, 0, SensorFactors(sensor, robust)
    elif resume is not None and frames and resume.first_t_s == frames[0].t_s and resume.n_frames <= len(frames) \
            and resume.factors.sensor is sensor and resume.factors.robust == robust:
        start, n_refused, sensor_factors = resume.start, resume.n_refused, resume.factors
    else:
        start, n_refused = initial_trajectory(sensor, frames, model, layout, prior, policy)
        sensor_factors = SensorFactors(sensor, robust)
    resume_out = Resume(start, n_refused, frames[0].t_s, len(frames), sensor_factors)
    measured_frames = frames
    used = np.array(rows, dtype=bool).reshape(len(rows), -1)
    n_observations = sum(int(used[:, g].all(axis=1).sum()) for g in sensor.groups)
    q = fg.q_effective(process_noise_q, sensor.noise_scale(), sensor.noise_unit)
    gates = chi2_gates(policy.gate_probability, range(0, sensor.dim + 1))
    x_ref, t_ref = start.x, start.t_ref_s
    if model.is_linear and layout.dim == 6:
        x_ref = gravity_start(sensor, frames, rows, model, start, policy.gate_probability)
    n_pre = 0
    if robust is not None:
        # The kernel alone can settle on the wrong half of the data: keep what agrees with the consensus.
        gated, n_pre = gate_against_start(sensor, frames, rows, model, layout, start, policy.gate_probability)
        if sum(bool(g.any()) for g in gated) >= 2:
            frames, rows = [f for f, g in zip(frames, gated) if g.any()], [g for g in gated if g.any()]
        else:
            n_pre = 0
    # Initial values: the consensus state carried to every frame through the model; through a
    # bounce, a filter's states (`warm_start.filtered_start`).
    per_frame = fg.spin_per_frame(model, layout)
    clock_factors = None if clock is None else ClockFactors(sensor, model, layout, per_frame, robust, clock)
    xs = None
    if model.table is not None and not getattr(start, "whole_track", False):
        fitted = filtered_start(sensor, frames, model, layout, prior, policy)
        if isinstance(fitted, list):
            xs, x_ref = fitted, fitted[-1]
        elif fitted is not None:
            x_ref, t_ref = fitted
    if xs is None:
        xs = _carried(model, layout, x_ref, t_ref, np.array([f.t_s for f in frames]))

    def build(q_m2ps3: float, rows_used: list[BoolArray]) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for f in fg.parameter_priors(layout, prior):
            graph.add(f)
        fg.insert_parameters(values, x_ref, ParamLayout(layout.drag, layout.spin and not per_frame))
        for f in fg.batch_dynamics_factors(np.diff([fr.t_s for fr in frames]), model, layout, q_m2ps3):
            graph.add(f)
        if clock_factors is not None:
            for f in clock_factors.priors():
                graph.add(f)
            clock_factors.insert(values)
        for k, (frame, r) in enumerate(zip(frames, rows_used)):
            for f in sensor_factors.factors(P(k), frame, r if clock is None else clock.native_rows(r)):
                graph.add(f)
            if clock_factors is not None:
                for f in clock_factors.batch(k, frame, r):
                    graph.add(f)
            fg.insert_state(values, k, xs[k])
            if per_frame:
                values.insert(W(k), np.array(xs[k][layout.spin_slice]))
        return graph, values

    def solve(rows_used: list[BoolArray], initial: gtsam.Values | None = None):
        graph, values = build(q, rows_used)
        initial = values if initial is None else initial
        soft = None
        if layout.dim > 6 and process_noise_q < CONTINUATION_Q_M2PS3 and initial is values:
            # Continuation, should GN fail: with parameters free, the near-hard nonlinear dynamics make
            # LM crawl (~40 damped steps); solving first with soft dynamics takes ~3 + 3 steps.
            def soft() -> gtsam.NonlinearFactorGraph:
                return build(CONTINUATION_Q_M2PS3, rows_used)[0]
        try:
            # (a wild trial step of the solver may overflow the dynamics: its error is then not
            # finite and the step refused, with no warning to the user)
            with np.errstate(over="ignore", invalid="ignore"):
                result, iterations, e1, converged, tree = _solve_graph(graph, initial, ordering, soft)
        except RuntimeError as exc:          # gtsam's IndeterminateLinearSystemException and kin
            raise ConvergenceError(f"gtsam{layout.suffix}: the factor graph cannot be solved "
                                   f"({str(exc).strip().splitlines()[0]}): the track does not determine the "
                                   "state (too few consistent frames, or most of them outliers)") from None
        errors["initial"], errors["final"] = float(graph.error(values)), e1
        trees["last"] = tree
        return graph, values, result, iterations, converged

    errors: dict[str, float] = {}
    trees: dict[str, object] = {}
    ordering = _chain_ordering(len(frames), layout, per_frame)
    if clock is not None:
        ordering = gtsam.Ordering([ordering.at(i) for i in range(ordering.size())] + clock.keys)
    graph, values, result, iterations, converged = solve(rows)
    # Residual test of every observation at the solution (one policy, batch side).
    flagged = _inconsistent_observations(sensor, frames, rows, result, layout, gates, clock_factors, per_frame)
    n_flagged = int(flagged.sum())
    flags = []
    if n_flagged and robust is not None:
        kept = [r & ~m for r, m in zip(rows, flagged)]
        graph, values, result, more_it, converged = solve(kept, result)
        iterations += more_it
    elif n_flagged:
        flags.append("outliers")
    n = len(frames) - 1
    keys = fg.covariance_keys(n, layout, per_frame) + ([] if clock is None else clock.keys)
    cov = _root_covariance(trees["last"], keys) if trees["last"] is not None else None
    if cov is None:
        try:
            cov = fg.joint_marginal_covariance(graph, result, keys)
        except RuntimeError as exc:      # gtsam's IndeterminateLinearSystemException at the solution
            raise ConvergenceError(f"gtsam{layout.suffix}: the solution's covariance cannot be computed "
                                   f"({str(exc).strip().splitlines()[0]}): the solve ended where the track does "
                                   "not determine the state (flags of the solve: "
                                   f"{'converged' if converged else 'not converged'}; most frames outliers, "
                                   "or a wrong basin)") from None
    offsets = None
    if clock is not None:
        offsets = _time_offsets(sensor, result, clock, cov[layout.dim:, layout.dim:])
        cov = cov[:layout.dim, :layout.dim]
    x = fg.read_state(result, n, layout, per_frame)
    anchors = _bounce_anchors(graph, result, model, layout, per_frame, [f.t_s for f in frames])
    if len(frames) < FEW_FRAMES:
        flags.append("few_frames")
    if not converged:
        flags.append("not_converged")
    n_rows = int(sum(int(r.sum()) for r in rows))
    if _inconsistent(errors["final"], n_rows):
        flags.append("inconsistent")
    n_obs_flagged = _observations_flagged(sensor, flagged) + n_pre
    many, share = outlier_flags(n_obs_flagged, n_observations)
    flags.extend(many)
    info = {"iterations": iterations, "initial_error": errors["initial"],
            "final_error": errors["final"], "n_factors": int(graph.size()), "q_m2ps3": q,
            # (the batch tests every frame itself, those its start refused among them: counted once)
            "outliers_rejected": n_obs_flagged, "reinitialised": int(_start is not None),
            "n_rejected": n_obs_flagged, "outlier_share": share}
    est = smoothed_estimate(Motion(model, layout).method_name("gtsam"), model, layout, frames[n].t_s, x, cov,
                            frames[0].t_s, len(frames), info, tuple(flags), anchors, offsets)
    failed = not converged or "inconsistent" in flags
    # a start that grazes the table before the second frame (`init_bounce._search`) may be a wrong
    # hypothesis that fits: the rescue's start is tried too, and the better fit kept
    grazing = bool(getattr(start, "grazes_table", False))
    if (failed or grazing) and _start is None:
        rescued = _rescued(sensor, track, measured_frames, start, model=model, layout=layout, prior=prior,
                           process_noise_q=process_noise_q, robust=robust, policy=policy, clock=clock)
        if rescued is not None and (failed or rescued.info["final_error"] < est.info["final_error"]):
            return rescued, resume_out
    return est, resume_out


def _rescued(sensor: SensorModel, track: object, frames: list[Frame], tried: InitResult,
             **options: Any) -> BallisticEstimate | None:
    """A solve from the start `tried` that did not converge, or converged to an inconsistent fit
    (a chi-square far beyond its degrees of freedom: a wrong basin), again from the start through
    the bounce that allows a bounce `RESCUE_SIDE_FRAMES` frames before the track's end, when that
    is another start; kept only when it converges to a consistent fit (else None).

    One camera over a table: a track that ends a frame or two after its bounce (at 25 Hz, the
    100 ms a robot waits after it) has too few frames after it for `bounce_start`, so it starts
    as a free flight, whose depth rests on gravity alone, or from an earlier candidate bounce;
    from a wrong depth the graph through the table may not converge, or settle in a wrong
    basin. The frames after the bounce, even two, fix the depth."""
    from estim.ballistic.init_bounce import RESCUE_SIDE_FRAMES, bounce_start, thinned
    from estim.ballistic.sensors import PixelModel

    model = options["model"]
    if model.table is None or not (isinstance(sensor, PixelModel) and sensor.n_cameras == 1):
        return None                                   # (where `initial_trajectory` tries `bounce_start`)
    start = bounce_start(sensor, thinned(frames, model.max_step_s), model, options["layout"], options["prior"],
                         min_side_frames=RESCUE_SIDE_FRAMES)
    if start is None or (start.t_ref_s == tried.t_ref_s and np.array_equal(start.x, tried.x)):
        return None
    try:
        est, _ = estimate_gtsam_resumable(sensor, track, _start=start, **options)
    except ConvergenceError:
        return None
    return None if "not_converged" in est.flags or "inconsistent" in est.flags else est


def _time_offsets(sensor: SensorModel, result: gtsam.Values, clock: ClockSetup, cov_s2: FloatArray) -> TimeOffsets:
    """The estimated offsets (the reference camera's 0) and their joint covariance [s^2]."""
    n = len(clock.base_s)
    d = np.zeros(n)
    c = np.zeros((n, n))
    for i, key in zip(clock.cameras, clock.keys):
        d[i] = result.atDouble(key)
    c[1:, 1:] = 0.5 * (cov_s2 + cov_s2.T)
    return TimeOffsets(tuple(sensor.rig.names), d, c)


def _bounce_anchors(graph: gtsam.NonlinearFactorGraph, result: gtsam.Values, model: BallisticModel,
                    layout: ParamLayout, per_frame: bool, t_s: list[float]) -> tuple[Anchor, ...]:
    """The smoothed state and its marginal at the last frame before each bounce
    (`Table.bounced_between` two frames): the anchors of
    `estimate.BallisticEstimate`."""
    if model.table is None:
        return ()
    v = [result.atVector(V(k)) for k in range(len(t_s))]
    out = []
    for k in (k for k in range(len(t_s) - 1) if model.table.bounced_between(v[k], v[k + 1])):
        keys = fg.covariance_keys(int(k), layout, per_frame)
        cov = fg.joint_marginal_covariance(graph, result, keys)
        out.append(Anchor(float(t_s[k]), fg.read_state(result, int(k), layout, per_frame), 0.5 * (cov + cov.T)))
    return tuple(out)


def _carried(model: BallisticModel, layout: ParamLayout, x_ref: FloatArray, t_ref_s: float,
             t_s: FloatArray) -> list[FloatArray]:
    """The state x_ref at t_ref_s carried to every time in t_s (the initial values of a batch graph)."""
    if model.is_linear and layout.dim == 6:                              # closed form, all at once
        dt = (t_s - t_ref_s)[:, None]
        x = np.repeat(np.asarray(x_ref, dtype=np.float64)[None], len(t_s), axis=0)
        x[:, :3] += dt * x[:, 3:6]
        x[:, 2] -= 0.5 * model.g * dt[:, 0] ** 2
        x[:, 5] -= model.g * dt[:, 0]
        return list(x)
    tau = np.asarray(t_s, dtype=np.float64) - t_ref_s
    if model.table is not None and np.abs(tau).max() <= BATCH_CARRY_SPAN_S:
        return list(model.trajectory(x_ref, tau, layout, jacobian=False)[0])    # through the bounces: one pass
    if np.abs(tau).max() <= BATCH_CARRY_SPAN_S:
        # With drag or spin: every frame from t_ref in one vectorised RK4 pass (each takes the
        # step count of the longest span: the bound on the step holds for all).
        x = np.repeat(np.asarray(x_ref, dtype=np.float64)[None], len(t_s), axis=0)
        return list(model.propagate_state_jacobian_batch(x, tau, layout)[0])
    out: list[FloatArray | None] = [None] * len(t_s)                    # long tracks: frame to frame
    i0 = min(int(np.searchsorted(t_s, t_ref_s)), len(t_s) - 1)
    x, t = x_ref, t_ref_s
    for i in range(i0, len(t_s)):
        x, t = model.propagate_state(x, t_s[i] - t, layout), t_s[i]
        out[i] = x
    x, t = out[i0], t_s[i0]
    for i in range(i0 - 1, -1, -1):
        x, t = model.propagate_state(x, t_s[i] - t, layout), t_s[i]
        out[i] = x
    return out  # type: ignore[return-value]


def _inconsistent(final_error: float, n_rows: int) -> bool:
    """A solution far beyond what the noise explains: twice gtsam's error (the chi-square) over its
    degrees of freedom by more than `gating.INCONSISTENT_SIGMAS` standard deviations
    (`gating.chi2_inconsistent`, the rule of every batch method: a start in the wrong basin that
    the solver could not leave, not a few outliers). The error holds the parameters' priors,
    a row for each estimated parameter, and the dynamics, a row for each state after the first:
    n_rows less the 6 of the first [p, v] (a clock offset brings its prior too)."""
    return chi2_inconsistent(2.0 * final_error, n_rows - 6)


def _observations_flagged(sensor: SensorModel, flagged: BoolArray) -> int:
    """How many observations (groups of rows of one frame) `flagged` (N, dim) marks."""
    return sum(int(flagged[:, group].all(axis=1).sum()) for group in sensor.groups)


def _inconsistent_observations(sensor: SensorModel, frames: list[Frame], rows: list[BoolArray],
                               result: gtsam.Values, layout: ParamLayout, gates: dict[int, float],
                               clock: ClockFactors | None = None, per_frame: bool = False) -> BoolArray:
    """Rows (N, dim) of observations whose whitened residual at the solution fails the chi-square gate
    (a camera with an estimated clock offset: at the position carried by it)."""
    p = np.array([result.atPoint3(P(k)) for k in range(len(frames))])
    d2 = sensor.residual_chi2(frames, p)                                 # (N, n_groups)
    if clock is not None:
        states = np.array([fg.read_state(result, k, layout, per_frame) for k in range(len(frames))])
        for c, key in zip(clock.setup.cameras, clock.setup.keys):
            shift = clock.shift_s(c, result.atDouble(key))
            p_c = np.array([clock.model.propagate_state(x, shift, layout)[:3] for x in states])
            d2[:, c] = sensor.residual_chi2(frames, p_c)[:, c]
    used = np.array(rows)                                                # (N, dim)
    bad = np.zeros_like(used)
    for g, group in enumerate(sensor.groups):
        full = used[:, group].all(axis=1)
        fails = full & ~(d2[:, g] <= gates[len(group)])
        if fails.any():
            bad[np.ix_(fails, group)] = True
    return bad


def smoothed_estimate(method: str, model: BallisticModel, layout: ParamLayout, t_s: float, x: FloatArray, cov: FloatArray,
              t_first_s: float, n_frames: int, info: dict, flags: tuple[str, ...],
              anchors: tuple[Anchor, ...] = (), time_offsets: TimeOffsets | None = None) -> BallisticEstimate:
    cov = 0.5 * (cov + cov.T)
    return BallisticEstimate(method, t_s, x[:6], cov[:6, :6], model,
                             drag_k_per_m=float(x[layout.k_index]) if layout.drag else None,
                             cov_full=cov if layout.dim > 6 else None, t_first_s=t_first_s, n_frames=n_frames,
                             info=info, flags=flags,
                             spin_radps=np.array(x[layout.spin_slice]) if layout.spin else None, anchors=anchors,
                            time_offsets=time_offsets)
