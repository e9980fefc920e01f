"""GTSAM factor-graph smoothing of the ballistic state: batch (`estimate_gtsam`), ISAM2 and
fixed-lag (`SmootherTracker`), for any sensor and motion model (factors: `factor_graph`).

Batch: the initial trajectory comes from the shared consensus initialiser
(`init.RobustInitialiser`) over the first frames (with gravity only, refined on
every frame's measurements by `warm_start.gravity_start`), propagated through the model
to every frame; then Gauss-Newton (QR, a chain ordering) to a relative error
decrease of `GN_RELATIVE_TOL` or a step under `GN_STEP_TOL`, and the covariance of the last frame's state from
the root clique of GN's last Bayes tree. Where GN does not converge (a wild
detection, a poor start) Levenberg-Marquardt solves from the same start; with
parameters estimated and q below `CONTINUATION_Q_M2PS3`, LM first solves with
soft dynamics, then with the requested q (a handful of steps instead of ~40).
Outliers: after the solve every observation's whitened residual is
chi-square-tested (2 dof per camera, 3 per point); failures are flagged
("outliers", info["outliers_rejected"]) and, with ``robust=`` given, removed and
the graph solved again. `estimate_gtsam_resumable` keeps the consensus start for a
re-run on more frames (`registry.BatchTracker`).

Online: `SmootherTracker` is a `tracking.GatedTracker`: the consensus
initialiser starts the graph from its inlier frames, and every later frame is
gated against the prediction before its factors enter the graph, so an outlier
never reaches ISAM2 (a robust kernel cannot save a state that already took one).
Its graph holds one Vector6 X(k) = [p; v] per frame (`factor_graph.StateFactors`):
each frame's measured rows enter as one factor linear in X(k), linearised at the
prediction; the gravity step is one linear factor, drag and spin one Python factor.
The gravity-only graph is linear: ISAM2 (QR) solves it exactly without
relinearising, and the marginal covariance of the newest state is one 6x6 block of
the root clique. After `REFINE_AT_FRAMES` frames the older frames are linearised
again at their estimates; the newest state then sits within ~1e-5 m (0.004 sigma)
of the batch optimum of the pixel factors on the frames so far, and `refine`
brings it onto it. ISAM2 keeps the whole track; the fixed-lag smoother
marginalises what is older than `lag_s`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, P, V, W, X

from estim.ballistic.backends import factor_graph as fg
from estim.ballistic.backends.warm_start import gravity_start
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.init import InitResult, RobustInitialiser, insufficient_data
from estim.ballistic.models import BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import ROBUST_KERNELS, Frame, SensorModel, chi2_gates
from estim.ballistic.tracking import FEW_FRAMES, GatedTracker
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray

RELINEARIZE_THRESHOLD = 1e-4   # ISAM2: relinearise variables whose delta exceeds this [m, m/s, 1/m, rad/s]
NONLINEAR_RELINEARIZE_SKIP = 10   # ISAM2 updates between relinearisations with drag or spin
LM_MAX_ITERATIONS = 100
GN_MAX_ITERATIONS = 10
GN_RELATIVE_TOL = 1e-9        # Gauss-Newton stops when the error falls by less (then within ~1e-8 m of LM's optimum)
GN_STEP_TOL = 1e-6            # ... or after a step with no entry longer [m, m/s, 1/m, rad/s]: the gap left is
                              # then ~1e-9 (measured near the optimum: each step shrinks it 400-800x, and the
                              # first step from a consensus start, centimetres off, 100x)
CONTINUATION_Q_M2PS3 = 0.1     # first-stage process noise when parameters are estimated [m^2/s^3]
# Online: after this many frames of a track, every frame is linearised again at its estimate
# (`SmootherTracker.refine_measurements`). The early frames were linearised at predictions a few mm
# off; later predictions are good to ~0.1 mm. 1.5x apart: on average < 3 rebuilt factors per frame.
REFINE_AT_FRAMES = frozenset(round(6 * 1.5**i) for i in range(6))      # 6, 9, 14, 20, 30, 46
BATCH_CARRY_SPAN_S = 2.0        # batch start carried in one vectorised pass up to this span [s]
SMOOTHERS = ("isam2", "fixed_lag")


def _check_robust(robust: object) -> None:
    if robust not in ROBUST_KERNELS:
        raise InvalidInputError(f"robust must be None, 'huber' or 'cauchy', got {robust!r}")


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
def _chain_ordering(n_frames: int, layout: ParamLayout) -> gtsam.Ordering:
    """P(0), V(0), ..., P(n-1), V(n-1), then the parameters: the last frame's state and the
    parameters end in the root clique. Cached (elimination only reads an ordering)."""
    ordering = gtsam.Ordering()
    for k in range(n_frames):
        ordering.push_back(P(k))
        ordering.push_back(V(k))
    if layout.drag:
        ordering.push_back(K(0))
    if layout.spin:
        ordering.push_back(W(0))
    return ordering


def initial_trajectory(sensor: SensorModel, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                       prior: ParamPrior | None, policy: OutlierPolicy) -> tuple[InitResult, int]:
    """The consensus start over the track's first frames (sliding on until one agrees).

    Returns the result and the number of points the initialiser refused.
    Raises `InsufficientDataError` when no `policy.n_init_frames` frames agree.
    """
    init = RobustInitialiser(model, layout, prior, policy.n_init_frames, policy.init_window,
                             policy.gate_probability)
    for frame in frames:
        if not sensor.rows(frame).any():
            continue
        init.add(frame.t_s, sensor.point(frame))
        result = init.try_initialise()
        if result is not None:
            return result, init.n_refused
    raise insufficient_data("gtsam" + layout.suffix, frames, sensor, policy.n_init_frames)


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

    Returns
    -------
    BallisticEstimate
        The smoothed state at the last used frame with its marginal covariance;
        info {"iterations", "initial_error", "final_error", "n_factors",
        "outliers_rejected", "reinitialised"}; flags "few_frames",
        "not_converged", "outliers".
    """
    return estimate_gtsam_resumable(sensor, track, model=model, layout=layout, prior=prior,
                                    process_noise_q=process_noise_q, robust=robust, policy=policy)[0]


@dataclass(frozen=True, eq=False)
class Resume:
    """What a batch solve leaves for the next solve on the same track with frames appended
    (`registry.BatchTracker` re-runs the batch after every frame): the consensus start
    `start` and the points it refused, `n_refused`. The consensus scans the frames in
    order and stops at the first that agree, so frames appended later leave it as it
    was: a resumed solve is the cold solve, bit for bit, without the consensus (a third
    of a re-run's cost with drag). `first_t_s`, `n_frames`: the frames it came from (a
    resume for other frames is ignored). (Starting from the last solution instead saves
    no further Gauss-Newton steps: measured on tennis throws.)
    """

    start: InitResult
    n_refused: int
    first_t_s: float
    n_frames: int


def estimate_gtsam_resumable(sensor: SensorModel, track: object, *, model: BallisticModel = BallisticModel(),
                             layout: ParamLayout = ParamLayout(), prior: ParamPrior | None = None,
                             process_noise_q: float = 0.0, robust: str | None = None,
                             policy: OutlierPolicy = OutlierPolicy(),
                             resume: Resume | None = None) -> tuple[BallisticEstimate, Resume]:
    """`estimate_gtsam`, with the consensus start of `resume` when it comes from the same
    track's first frames; also returns the `Resume` of this solve."""
    _check_robust(robust)
    process_noise_q = check_process_noise(process_noise_q)
    measured = [(f, r) for f in sensor.frames(track) for r in (sensor.rows(f),) if r.any()]
    frames, rows = [f for f, _ in measured], [r for _, r in measured]
    if resume is not None and frames and resume.first_t_s == frames[0].t_s and resume.n_frames <= len(frames):
        start, n_refused = resume.start, resume.n_refused
    else:
        start, n_refused = initial_trajectory(sensor, frames, model, layout, prior, policy)
    q = fg.q_effective(process_noise_q, sensor.noise_scale(), sensor.noise_unit)
    gates = chi2_gates(policy.gate_probability, range(0, sensor.dim + 1))
    x_ref, t_ref = start.x, start.t_ref_s
    if model.is_linear and layout.dim == 6:
        x_ref = gravity_start(sensor, frames, rows, model, start, policy.gate_probability)
    # Initial values: the consensus state carried to every frame through the model.
    xs = _carried(model, layout, x_ref, t_ref, np.array([f.t_s for f in frames]))

    def build(q_m2ps3: float, rows_used: list[BoolArray]) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for f in fg.parameter_priors(layout, prior):
            graph.add(f)
        fg.insert_parameters(values, x_ref, layout)
        for f in fg.batch_dynamics_factors(np.diff([fr.t_s for fr in frames]), model, layout, q_m2ps3):
            graph.add(f)
        for k, (frame, r) in enumerate(zip(frames, rows_used)):
            for f in sensor.gtsam_factors(P(k), frame, r, robust):
                graph.add(f)
            fg.insert_state(values, k, xs[k])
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
        result, iterations, e1, converged, tree = _solve_graph(graph, initial, ordering, soft)
        errors["initial"], errors["final"] = float(graph.error(values)), e1
        trees["last"] = tree
        return graph, values, result, iterations, converged

    errors: dict[str, float] = {}
    trees: dict[str, object] = {}
    ordering = _chain_ordering(len(frames), layout)
    graph, values, result, iterations, converged = solve(rows)
    # Residual test of every observation at the solution (one policy, batch side).
    flagged = _inconsistent_observations(sensor, frames, rows, result, layout, gates)
    n_flagged = int(flagged.sum())
    flags = []
    if n_flagged and robust is not None:
        kept = [r & ~m for r, m in zip(rows, flagged)]
        graph, values, result, more_it, converged = solve(kept, result)
        iterations += more_it
    elif n_flagged:
        flags.append("outliers")
    n = len(frames) - 1
    keys = fg.covariance_keys(n, layout)
    cov = _root_covariance(trees["last"], keys) if trees["last"] is not None else None
    if cov is None:
        cov = fg.joint_marginal_covariance(graph, result, keys)
    x = fg.read_state(result, n, layout)
    if len(frames) < FEW_FRAMES:
        flags.append("few_frames")
    if not converged:
        flags.append("not_converged")
    n_obs_flagged = n_flagged // (2 if sensor.noise_unit == "px" else 3)     # each observation flags its 2 or 3 rows
    info = {"iterations": iterations, "initial_error": errors["initial"],
            "final_error": errors["final"], "n_factors": int(graph.size()), "q_m2ps3": q,
            "outliers_rejected": n_refused + start.n_outliers + n_obs_flagged, "reinitialised": 0,
            "n_rejected": n_refused + start.n_outliers + n_obs_flagged}
    est = _estimate("gtsam" + layout.suffix, model, layout, frames[n].t_s, x, cov, frames[0].t_s, len(frames),
                    info, tuple(flags))
    return est, Resume(start, n_refused, frames[0].t_s, len(frames))


def _carried(model: BallisticModel, layout: ParamLayout, x_ref: FloatArray, t_ref_s: float,
             t_s: FloatArray) -> list[FloatArray]:
    """The state x_ref at t_ref_s carried to every time in t_s (the initial values of a batch graph)."""
    if model.is_linear and layout.dim == 6:                              # closed form, all at once
        dt = (t_s - t_ref_s)[:, None]
        x = np.repeat(np.asarray(x_ref, dtype=np.float64)[None], len(t_s), axis=0)
        x[:, :3] += dt * x[:, 3:6]
        x[:, 2] -= 0.5 * model.g_mps2 * dt[:, 0] ** 2
        x[:, 5] -= model.g_mps2 * dt[:, 0]
        return list(x)
    tau = np.asarray(t_s, dtype=np.float64) - t_ref_s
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


def _inconsistent_observations(sensor: SensorModel, frames: list[Frame], rows: list[BoolArray],
                               result: gtsam.Values, layout: ParamLayout, gates: dict[int, float]) -> BoolArray:
    """Rows (N, dim) of observations whose whitened residual at the solution fails the chi-square gate."""
    p = np.array([result.atPoint3(P(k)) for k in range(len(frames))])
    d2 = sensor.residual_chi2(frames, p)                                 # (N, n_groups)
    used = np.array(rows)                                                # (N, dim)
    bad = np.zeros_like(used)
    for g, group in enumerate(sensor.groups):
        full = used[:, group].all(axis=1)
        fails = full & ~(d2[:, g] <= gates[len(group)])
        if fails.any():
            bad[np.ix_(fails, group)] = True
    return bad


def _estimate(method: str, model: BallisticModel, layout: ParamLayout, t_s: float, x: FloatArray, cov: FloatArray,
              t_first_s: float, n_frames: int, info: dict, flags: tuple[str, ...]) -> BallisticEstimate:
    cov = 0.5 * (cov + cov.T)
    return BallisticEstimate(method, t_s, x[:6], cov[:6, :6], model,
                             drag_k_per_m=float(x[layout.k_index]) if layout.drag else None,
                             cov_full=cov if layout.dim > 6 else None, t_first_s=t_first_s, n_frames=n_frames,
                             info=info, flags=flags,
                             spin_radps=np.array(x[layout.spin_slice]) if layout.spin else None)


# ---------------------------------------------------------------------- online
class SmootherTracker(GatedTracker):
    """Causal factor-graph smoothing: one ISAM2 or fixed-lag update per frame.

    Parameters
    ----------
    sensor : SensorModel
    backend : {"isam2", "fixed_lag"}
        ``gtsam.ISAM2`` keeps the whole graph (a full smoother, updated
        incrementally); ``gtsam.IncrementalFixedLagSmoother`` marginalises
        variables older than `lag_s`, bounding the cost per update.
    model, layout, prior, process_noise_q, robust, policy
        As in `estimate_gtsam`.
    lag_s : float
        Smoother lag [s] for "fixed_lag" (> 0).
    """

    def __init__(self, sensor: SensorModel, backend: str = "isam2", *, model: BallisticModel = BallisticModel(),
                 layout: ParamLayout = ParamLayout(), prior: ParamPrior | None = None, process_noise_q: float = 0.0,
                 robust: str | None = None, lag_s: float = 0.3, policy: OutlierPolicy = OutlierPolicy()) -> None:
        if backend not in SMOOTHERS:
            raise InvalidInputError(f"backend must be 'isam2' or 'fixed_lag', got {backend!r}")
        _check_robust(robust)
        if isinstance(lag_s, bool):
            raise InvalidInputError(f"lag_s must be a number [s], got {lag_s!r}")
        try:
            lag = float(lag_s)
        except (TypeError, ValueError):
            raise InvalidInputError(f"lag_s must be a number [s], got {lag_s!r}") from None
        if not (math.isfinite(lag) and lag > 0.0):
            raise InvalidInputError(f"lag_s must be finite and > 0 [s], got {lag_s!r}")
        self.backend, self.name, self.lag_s, self.robust = backend, backend + layout.suffix, lag, robust
        self._q = fg.q_effective(check_process_noise(process_noise_q), sensor.noise_scale(), sensor.noise_unit)
        super().__init__(sensor, model, layout, prior, policy)

    @property
    def method(self) -> str:
        return self.name

    def _reset_backend(self) -> None:
        params = gtsam.ISAM2Params()
        params.setFactorization("QR")
        self._factors = fg.StateFactors(self.sensor, self.model, self.layout, self._q, self.robust)
        if self._factors.linear and self.robust is None:
            # Every factor is linear in the X(k) (gravity, frames as points or rows linearised at
            # the prediction): ISAM2 solves the graph exactly, and relinearising would change nothing.
            params.enableRelinearization = False
        else:
            params.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
            # With drag or spin every Python dynamics factor that touches an estimated parameter is
            # relinearised whenever that parameter moves (every frame, early on). Relinearising every
            # NONLINEAR_RELINEARIZE_SKIP updates instead costs 7x less and moves the crossing by
            # < 0.05 mm against the batch optimum (measured on tennis-drag throws; the step of each
            # update is still a full Gauss-Newton step). A robust kernel alone re-weights every update.
            params.relinearizeSkip = 1 if self._factors.linear else NONLINEAR_RELINEARIZE_SKIP
        self._solver = gtsam.ISAM2(params) if self.backend == "isam2" else \
            gtsam.IncrementalFixedLagSmoother(self.lag_s, params)
        self._isam = self._solver if self.backend == "isam2" else self._solver.getISAM2()
        self._k = -1                       # key index of the last frame in the graph
        self._t_k: float | None = None
        self._x_last: FloatArray | None = None
        self._P_last: FloatArray | None = None
        self._x_pred: FloatArray | None = None
        self._t_pred: float | None = None
        self._measured: dict[int, tuple[Frame, BoolArray, int]] = {}   # k -> frame, rows, factor index

    def _begin(self, result: InitResult, frames: list[Frame]) -> None:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        stamps: dict[int, float] = {}
        for f in fg.parameter_priors(self.layout, self.prior):
            graph.add(f)
        fg.insert_parameters(values, result.x, self.layout)
        measured = []
        for i, frame in enumerate(frames):
            if i > 0:
                graph.add(self._factors.dynamics(i - 1, i, frame.t_s - frames[i - 1].t_s))
            x = self.model.propagate_state(result.x, frame.t_s - result.t_ref_s, self.layout)
            rows = self.sensor.rows(frame)
            f = self._factors.measurement(i, frame, rows, x)
            if f is not None:
                measured.append((i, frame, rows, graph.size()))
                graph.add(f)
            fg.insert_online_state(values, i, x)
            stamps[X(i)] = frame.t_s
        new = self._solve(graph, values, stamps, len(frames) - 1, frames[-1].t_s)
        self._measured = {i: (frame, rows, new[j]) for i, frame, rows, j in measured}
        # The consensus start is a few mm off: linearise its frames again at the solution.
        self.refine_measurements()

    def _predict_position(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """The state carried to t_s (kept as the next frame's initial value) and its position covariance."""
        dt = t_s - self._t_k
        x, P_ = self._x_last, self._P_last
        if self._factors.linear:              # closed form of the exact gravity step (eq. 4.7-4.9, Lund 2002)
            x_pred = x.copy()
            x_pred[:3] += dt * x[3:6]
            x_pred[2] -= 0.5 * self.model.g_mps2 * dt * dt
            x_pred[5] -= self.model.g_mps2 * dt
            P_pp = P_[:3, :3] + dt * (P_[:3, 3:6] + P_[3:6, :3]) + (dt * dt) * P_[3:6, 3:6]
        else:
            mean = x.copy()
            if self.layout.drag:
                mean[6] = max(mean[6], 0.0)     # as BallisticEstimate.state_at
            x_pred, Phi = self.model.propagate_state_jacobian(mean, dt, self.layout)
            J = Phi[:3]
            P_pp = J @ P_ @ J.T
        self._x_pred, self._t_pred = x_pred, t_s
        return x_pred[:3], P_pp

    def _update(self, frame: Frame, rows: BoolArray, gate_nis: float) -> float | None:
        k0, t0 = self._k, self._t_k
        k = k0 + 1
        if self._t_pred == frame.t_s:
            x_pred = self._x_pred
        else:
            x_pred = self.model.propagate_state(self._x_last, frame.t_s - t0, self.layout)
        factor = self._factors.measurement(k, frame, rows, x_pred)
        if factor is None:
            return None
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._factors.dynamics(k0, k, frame.t_s - t0))
        graph.add(factor)
        # At REFINE_AT_FRAMES the older frames are linearised again, in the same update (gravity
        # only: with drag or spin that update would relinearise the Python dynamics factors too).
        again, remove = self._relinearised(graph) if k + 1 in REFINE_AT_FRAMES and self._factors.linear \
            else ([], [])
        values = gtsam.Values()
        fg.insert_online_state(values, k, x_pred)
        new = self._solve(graph, values, {X(k): frame.t_s}, k, frame.t_s, remove=remove)
        self._measured[k] = (frame, rows, new[1])
        self._renumber(again, new[2:])
        return gate_nis

    def _solve(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float],
               k: int, t_s: float, force: bool = False, remove: list[int] | None = None) -> list[int]:
        """One solver update with the new factors and values (and without the factors `remove`);
        read back the state of frame k. Returns the indices of the new factors."""
        remove = remove or []
        if self.backend == "isam2":
            result = self._solver.update(graph, values, remove, force_relinearize=force)
        else:
            stamps = dict(stamps)
            if self.layout.drag:
                stamps[K(0)] = t_s         # keep the parameters inside the lag window
            if self.layout.spin:
                stamps[W(0)] = t_s
            self._solver.update(graph, values, stamps, remove)
            result = self._solver.getISAM2Result()
        self._x_last = fg.read_online_state(self._isam, k, self.layout)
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

    def refine(self, iterations: int = 1) -> BallisticEstimate | None:
        """Gauss-Newton iterations without new data (`refine_measurements`).

        `update` linearises each new frame at its prediction, so the newest states
        sit ~1e-5 m from the batch optimum of the pixel factors; a refine after the
        last frame brings ISAM2 onto it (quadratic convergence).
        """
        if not self._started:
            return None
        for _ in range(int(iterations)):
            self.refine_measurements(force=True)
        self._estimate = self._make_estimate()
        return self._estimate

    def _state(self) -> tuple[FloatArray, FloatArray, float, dict[str, Any]]:
        if self.layout.dim == 6:
            cov = self._isam.marginalCovariance(X(self._k))        # the root clique's 6x6 block
        else:
            keys = self._factors.keys(self._k)
            cov = fg.state_block(self._isam.jointMarginalCovariance(keys).at, keys)
        self._P_last = cov
        return self._x_last, cov, self._t_k, {"frame_key": self._k, "q_m2ps3": self._q}
