"""The one initialiser of every ballistic backend: a minimal-set consensus over the first frames.

Each frame that gives a 3-D point (`SensorModel.point`: a triangulation seen by
two or more cameras, or a measured point) and whose internal consistency passes
its chi-square gate enters a sliding window of the latest `window` points. Once
it holds `n_init` points, every pair of them fixes a trajectory (two points
and the model give [p, v] exactly: the minimal set), and every point of the
window is tested against it with its Mahalanobis distance under
R_i + J_i P_pair J_i^T (the point's noise plus the pair's own uncertainty
carried to it). The pair with the most inliers (ties: the smallest sum of
distances) wins; the state is then fitted by weighted least squares to its
inliers, with the priors of the estimated parameters (`ParamPrior`), and the fit's
chi-square (3 n - 6 dof) is gated. Outliers in the first frames therefore never
reach a backend: one wild detection cannot bend the start the way it bends a
plain least-squares start (RANSAC, Fischler & Bolles 1981; see docs/architecture.md).

`fit_state` is the weighted least-squares fit itself (Gauss-Newton through the
model's exact Jacobians; a single linear solve for the gravity-only model).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.ballistic.crossing import MAX_HORIZON_S
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import DEFAULT_PRIOR, ParamPrior
from estim.ballistic.sensors.base import TriangulatedPoint, chi2_gates
from estim.errors import InsufficientDataError
from estim.linalg import sym
from estim.typing import FloatArray

DEFAULT_N_INIT_FRAMES = 3
DEFAULT_INIT_WINDOW = 8
GN_ITERATIONS = 10


def fit_state(
    model: BallisticModel,
    layout: ParamLayout,
    prior: ParamPrior | None,
    tau_s: FloatArray,
    p_world: FloatArray,
    W: FloatArray,
) -> tuple[FloatArray, FloatArray, float]:
    """Weighted least-squares augmented state at tau = 0 from points.

    Parameters
    ----------
    model : BallisticModel
        Gravity, and the drag / spin used where `layout` does not estimate them.
    layout : ParamLayout
        The estimated parameters (their `prior` is part of the fit).
    tau_s : array, shape (n,)
        Point times relative to the reference time [s].
    p_world : array, shape (n, 3)
        Points [m].
    W : array, shape (n, 3, 3)
        Their information matrices R_i^-1 [1/m^2].

    Returns
    -------
    x : array, shape (layout.dim,)
    P : array, shape (layout.dim, layout.dim)
        Inverse of the information sum_i J_i^T W_i J_i (+ the parameter prior).
    chi2_fit : float
        sum_i r_i^T W_i r_i at the solution (3n - 6 dof; the prior excluded).

    Raises
    ------
    numpy.linalg.LinAlgError
        When the points do not determine the state (callers treat it as a failed fit).
    """
    n = tau_s.shape[0]
    # Drag-free model, linear in x: p_i + g tau_i^2 / 2 e_z = p + v tau_i (eq. 4.7-4.9, Lund 2002).
    # With A_i = [I, tau_i I] the normal equations are sums of W_i weighted by 1, tau_i, tau_i^2.
    b = p_world.copy()
    b[:, 2] += 0.5 * model.g * tau_s**2
    powers = np.stack([np.ones(n), tau_s, tau_s**2])                   # (3, n)
    sums = (powers @ W.reshape(n, 9)).reshape(3, 3, 3)                # sum_i tau_i^k W_i, k = 0, 1, 2
    info = np.empty((6, 6))
    info[:3, :3], info[:3, 3:], info[3:, :3], info[3:, 3:] = sums[0], sums[1], sums[1], sums[2]
    Wb = (W @ b[:, :, None])[..., 0]                                   # (n, 3)
    x = np.linalg.solve(info, (powers[:2] @ Wb).reshape(6))
    if layout.dim == 6 and model.is_linear:
        r = b - x[:3] - tau_s[:, None] * x[3:]
        return x, sym(np.linalg.inv(info)), float((r * (W @ r[:, :, None])[..., 0]).sum())
    # Otherwise the map is nonlinear: Gauss-Newton from the drag-free solution.
    prior = prior or DEFAULT_PRIOR
    m0, C0 = prior.mean(layout), prior.cov(layout)
    W0 = np.linalg.inv(C0) if C0.size else np.zeros((0, 0))
    x = np.concatenate([x, m0])
    for _ in range(GN_ITERATIONS):
        # all points in one vectorised propagation (the same RK4 map and exact Jacobian)
        xi, Phi = model.propagate_state_jacobian_batch(np.repeat(x[None], n, axis=0), tau_s, layout)
        J = Phi[:, :3, :]                                       # (n, 3, dim)
        r = p_world - xi[:, :3]
        WJ = W @ J
        info = np.einsum("nki,nkj->ij", J, WJ)
        grad = np.einsum("nki,nk->i", WJ, r)
        info[6:, 6:] += W0                                      # parameter prior
        grad[6:] += W0 @ (m0 - x[6:])
        step = np.linalg.solve(info, grad)
        x = x + step
        if np.abs(step).max() < 1e-10:           # [m, m/s, 1/m, rad/s]: far below any noise
            break
    r_all = p_world - model.propagate_state_jacobian_batch(np.repeat(x[None], n, axis=0), tau_s, layout)[0][:, :3]
    return x, sym(np.linalg.inv(info)), float(np.einsum("nk,nkl,nl->", r_all, W, r_all))


def insufficient_data(name: str, frames: list, sensor: object, n_init: int) -> InsufficientDataError:
    """The error of a backend that never found `n_init` agreeing points in a track."""
    if getattr(sensor, "n_cameras", 0) == 1:
        return InsufficientDataError(f"the {name} could not start from one camera's {len(frames)} frame(s): it needs "
                                     f"{max(n_init, 6)} frames over 0.1 s at least that agree with one flight (with a "
                                     "table: frames on both sides of a bounce, or 0.4 s without one)")
    n_pts = sum(1 for f in frames if sensor.point(f) is not None)
    what = " (every detection is missing)" if not any(sensor.rows(f).any() for f in frames) else ""
    return InsufficientDataError(f"track has {n_pts} frame(s) with a 3-D point (seen by two or more cameras, or "
                                 f"measured){what}; the {name} needs at least {n_init} that agree on a trajectory")


@dataclass(frozen=True, eq=False)
class InitResult:
    """A consensus start: the augmented state `x` (layout.dim,) and its covariance `P` at
    `t_ref_s` (the last inlier's time), fitted to `inlier_times_s`; `n_outliers` window
    points refused."""

    x: FloatArray
    P: FloatArray
    t_ref_s: float
    inlier_times_s: tuple[float, ...]
    n_outliers: int
    chi2_fit: float

    @property
    def t_first_s(self) -> float:
        return self.inlier_times_s[0]


class RobustInitialiser:
    """Minimal-set consensus over a sliding window of points (module docstring).

    Parameters
    ----------
    model, layout, prior
        As for `fit_state`.
    n_init : int
        Inliers needed to start (>= 3: two fix [p, v], the third checks them).
    window : int
        Points kept (>= n_init); older ones slide out.
    gate_probability : float
        Of every chi-square gate (1 disables them).
    """

    def __init__(self, model: BallisticModel, layout: ParamLayout, prior: ParamPrior | None,
                 n_init: int = DEFAULT_N_INIT_FRAMES, window: int = DEFAULT_INIT_WINDOW,
                 gate_probability: float = 0.9999) -> None:
        self.model, self.layout, self.prior = model, layout, prior
        self.n_init, self.window, self.gate_probability = n_init, max(window, n_init), gate_probability
        self._gates = chi2_gates(gate_probability, range(0, 3 * self.window + 1))
        self._points: list[tuple[float, TriangulatedPoint]] = []
        self.n_refused = 0          # points refused on their own (inconsistent triangulation)

    def reset(self) -> None:
        """Drop the points offered so far (the count of refused points stays)."""
        self._points = []

    def fresh(self) -> RobustInitialiser:
        """A new, empty initialiser with the same settings."""
        return RobustInitialiser(self.model, self.layout, self.prior, self.n_init, self.window, self.gate_probability)

    def __len__(self) -> int:
        return len(self._points)

    def add(self, t_s: float, point: TriangulatedPoint | None) -> bool:
        """Offer one frame's point; False (and counted) when it is inconsistent on its own."""
        if point is None:
            return False
        if point.dof > 0 and point.chi2 > self._gates[point.dof]:
            self.n_refused += 1
            return False
        self._points.append((float(t_s), point))
        if len(self._points) > self.window:
            self._points.pop(0)
        return True

    def try_initialise(self) -> InitResult | None:
        """The consensus start, or None while the window has no `n_init` agreeing points."""
        pts = self._points
        if len(pts) < self.n_init:
            return None
        t = np.array([p[0] for p in pts])
        p = np.array([p[1].p_world for p in pts])
        R = np.array([p[1].R for p in pts])
        W = np.linalg.inv(R)
        fixed = self._fixed_model()
        best: tuple[int, float, np.ndarray] | None = None
        for inliers, d2 in self._pair_tests(fixed, t, p, R, W):
            score = (int(inliers.sum()), -float(d2[inliers].sum()))
            if best is None or score > (best[0], best[1]):
                best = (score[0], score[1], inliers)
        if best is None or best[0] < self.n_init:
            return None
        inl = best[2]
        t_in = t[inl]
        t_ref = float(t_in[-1])
        try:
            x, P, chi2_fit = fit_state(self.model, self.layout, self.prior, t_in - t_ref, p[inl], W[inl])
        except np.linalg.LinAlgError:
            return None
        dof = 3 * int(inl.sum()) - 6
        if not (np.isfinite(x).all() and np.isfinite(P).all()) or chi2_fit > self._gates[dof]:
            return None
        self._points = []
        return InitResult(x, P, t_ref, tuple(float(v) for v in t_in), int((~inl).sum()), chi2_fit)

    def _pair_tests(self, fixed: BallisticModel, t: FloatArray, p: FloatArray, R: FloatArray,
                    W: FloatArray) -> list[tuple[np.ndarray, FloatArray]]:
        """For every pair (i, j) of the window, in `itertools.combinations` order: the trajectory
        through the two points and each point's Mahalanobis distance to it (module docstring),
        as (inliers, d2). Pairs whose fit is singular are left out; with drag or spin, so are
        pairs more than `crossing.MAX_HORIZON_S` apart, and a point that far from a pair's
        reference agrees with none (no flight is carried further; RK4 over such spans costs
        seconds for times in milliseconds, and overflows)."""
        n = len(t)
        gate3 = self._gates[3]
        pairs = list(itertools.combinations(range(n), 2))
        out = []
        if not fixed.is_linear:
            pairs = [(i, j) for i, j in pairs if abs(t[j] - t[i]) <= MAX_HORIZON_S]
            if not pairs:
                return []
        if fixed.is_linear:
            # Gravity only, in closed form for all pairs at once. Two points fix [p, v] exactly:
            # from point j (tau = t - t_j), p = p_j and v = (b_i - p_j) / tau_i with
            # b_m = p_m + g tau_m^2 / 2 e_z, so the state carried to point m is the interpolation
            # c_m = p_j + s_m (b_i - p_j) - g tau_m^2 / 2 e_z, s_m = tau_m / tau_i, and its
            # covariance J_m P J_m^T (J_m = [I, tau_m I], P the pair's) is (1 - s_m)^2 R_j + s_m^2 R_i.
            # (The weighted solve it replaces gave the same numbers through a 6x6 inverse per pair.)
            ii = np.array([a for a, _ in pairs])
            jj = np.array([b for _, b in pairs])
            tau_i = t[ii] - t[jj]
            good = np.flatnonzero(tau_i != 0.0)                              # two points at one time fix no v
            if good.size == 0:
                return []
            ii, jj, tau_i = ii[good], jj[good], tau_i[good]
            tau = t[None, :] - t[jj][:, None]                                # (g, n)
            lift = 0.5 * fixed.g * tau**2
            b = np.broadcast_to(p, (good.size, n, 3)).copy()
            b[..., 2] += lift                                                # b_m, from each pair's point j
            s_m = (tau / tau_i[:, None])[..., None]                          # (g, n, 1)
            r = b - p[jj][:, None] - s_m * (b[np.arange(good.size), ii] - p[jj])[:, None]
            S = R[None] + (1.0 - s_m[..., None]) ** 2 * R[jj][:, None] + s_m[..., None] ** 2 * R[ii][:, None]
            d2 = (r * np.linalg.solve(S, r[..., None])[..., 0]).sum(axis=-1)
            full = np.full((len(pairs), n), np.inf)
            full[good] = d2
            for q in good:
                out.append((full[q] <= gate3, full[q]))
            return out
        try:
            return self._pair_tests_nonlinear(fixed, t, p, R, W, pairs)
        except np.linalg.LinAlgError:
            pass                                 # a singular pair: one at a time below, skipping it
        for i, j in pairs:
            try:
                x, P, _ = fit_state(fixed, ParamLayout(), None, t[[i, j]] - t[j], p[[i, j]], W[[i, j]])
            except np.linalg.LinAlgError:
                continue
            near = np.abs(t - t[j]) <= MAX_HORIZON_S
            d2 = np.full(n, np.inf)
            xm, Phi = fixed.propagate_state_jacobian_batch(np.repeat(x[None], int(near.sum()), axis=0),
                                                           t[near] - t[j], ParamLayout())
            J = Phi[:, :3, :]
            S = R[near] + np.einsum("mki,ij,mlj->mkl", J, P, J)
            r = p[near] - xm[:, :3]
            d2[near] = np.einsum("mk,mk->m", r, np.linalg.solve(S, r[..., None])[..., 0])
            out.append((d2 <= gate3, d2))
        return out

    def _pair_tests_nonlinear(self, fixed: BallisticModel, t: FloatArray, p: FloatArray, R: FloatArray,
                              W: FloatArray, pairs: list[tuple[int, int]]) -> list[tuple[np.ndarray, FloatArray]]:
        """`_pair_tests` with drag or spin at their prior means: `fit_state`'s Gauss-Newton for all
        pairs at once (each pair's two points in one vectorised propagation per step), then
        every point against every pair's trajectory in one more. Raises LinAlgError when
        any pair is singular (the caller then takes them one at a time)."""
        n, nq = len(t), len(pairs)
        layout = ParamLayout()
        pick = np.array(pairs)                                               # (n_pairs, 2)
        tau2 = (t[pick] - t[pick[:, 1]][:, None]).reshape(-1)                # time from the pair's point j
        p2, W2 = p[pick], W[pick]                                            # (n_pairs, 2, 3[, 3])
        # Drag-free start: p_i + g tau_i^2 / 2 e_z = p + v tau_i (as `fit_state`).
        A = np.zeros((nq, 2, 3, 6))
        A[..., :3] = np.eye(3)
        A[..., 3:] = tau2.reshape(nq, 2)[..., None, None] * np.eye(3)
        b = p2.copy()
        b[..., 2] += 0.5 * fixed.g * tau2.reshape(nq, 2) ** 2
        AtW = A.swapaxes(-1, -2) @ W2
        x = np.linalg.solve((AtW @ A).sum(axis=1), (AtW @ b[..., None]).sum(axis=1))[..., 0]
        gate3 = self._gates[3]
        for _ in range(GN_ITERATIONS):
            xi, Phi = fixed.propagate_state_jacobian_batch(np.repeat(x, 2, axis=0), tau2, layout)
            J = Phi[:, :3, :].reshape(nq, 2, 3, 6)
            r = p2 - xi[:, :3].reshape(nq, 2, 3)
            JtW = J.swapaxes(-1, -2) @ W2
            info = (JtW @ J).sum(axis=1)
            step = np.linalg.solve(info, (JtW @ r[..., None]).sum(axis=1))[..., 0]
            x = x + step
            finite = np.isfinite(x).all(axis=1)
            if not finite.any():
                # Every pair's flight overflowed (a span far beyond what the drag allows: times in
                # milliseconds): none agrees with anything, and more steps would cost as much.
                return [(np.zeros(n, dtype=bool), np.full(n, np.inf)) for _ in range(nq)]
            if np.abs(step[finite]).max() < 1e-10:      # (an overflowed pair agrees with nothing)
                break
        P = np.linalg.inv(info)
        tau = (t[None, :] - t[pick[:, 1]][:, None]).reshape(-1)              # every point from each pair
        near = np.abs(tau) <= MAX_HORIZON_S          # a point beyond its pair's horizon agrees with none
        xm, Phi = fixed.propagate_state_jacobian_batch(np.repeat(x, n, axis=0)[near], tau[near], layout)
        J = Phi[:, :3, :]
        S = np.broadcast_to(R[None], (nq, n, 3, 3)).reshape(-1, 3, 3)[near] \
            + J @ np.repeat(P, n, axis=0)[near] @ J.swapaxes(-1, -2)
        r = np.broadcast_to(p[None], (nq, n, 3)).reshape(-1, 3)[near] - xm[:, :3]
        d2 = np.full(nq * n, np.inf)
        d2[near] = (r * np.linalg.solve(S, r[..., None])[..., 0]).sum(axis=-1)
        d2 = np.where(np.isfinite(d2), d2, np.inf).reshape(nq, n)          # (an overflowed pair agrees with none)
        return [(d2[q] <= gate3, d2[q]) for q in range(nq)]

    def _fixed_model(self) -> BallisticModel:
        """The model with the estimated parameters at their prior means (for the minimal sets)."""
        model = self.model
        if self.layout.dim == 6:
            return model
        prior = self.prior or DEFAULT_PRIOR
        if self.layout.drag:
            model = model.with_drag(max(prior.drag_mean_per_m, 0.0))
        if self.layout.spin:
            model = model.with_spin(prior.spin_mean_radps)
        return model


def starts_from_pixels(sensor: Any, frames: list, n_init_frames: int) -> bool:
    """Whether a track's start must come from pixels alone (`init_pixels`): one camera, or cameras
    that do not see the ball in the same frames (each on its own clock, one camera per frame).
    A rig of which only one camera ever sees the ball is not such a track: its other cameras are
    more likely wrong than absent, and the consensus says so."""
    from estim.ballistic.init_pixels import MIN_FRAMES
    from estim.ballistic.sensors import PixelModel

    if not isinstance(sensor, PixelModel):
        return False
    if sensor.n_cameras == 1:
        return True
    if not frames:
        return False
    seen = np.array([sensor.rows(f)[::2] for f in frames]).reshape(len(frames), sensor.n_cameras)
    n_seen = seen.sum(axis=1)
    return bool((n_seen >= 2).sum() < n_init_frames and (n_seen == 1).sum() >= MIN_FRAMES
                and int(seen.any(axis=0).sum()) >= 2)


def initial_trajectory(sensor: Any, frames: list, model: BallisticModel, layout: ParamLayout,
                       prior: ParamPrior | None, policy: Any, name: str = "gtsam") -> tuple[InitResult, int]:
    """The consensus start over a track's first frames (sliding on until one agrees), for the
    batch estimators.

    Returns the result and the number of points the initialiser refused.
    Raises `InsufficientDataError` when no `policy.n_init_frames` frames agree.
    One camera, or cameras that do not see the ball in the same frames: the start from pixels
    alone (`init_pixels`).
    """
    from estim.ballistic.init_pixels import MIN_FRAMES, MIN_SPAN_S, PixelInitialiser

    if starts_from_pixels(sensor, frames, policy.n_init_frames):
        # one camera, or cameras that never see a frame together (clocks of their own)
        if model.table is not None and sensor.n_cameras == 1:
            from estim.ballistic.init_bounce import bounce_start, thinned

            result = bounce_start(sensor, thinned(frames, model.max_step_s), model, layout, prior)
            if result is not None:
                return result, 0
        # no bounce the table could fix the depth with: a free-flight start from the first frames
        # (the graph then carries it through the table)
        start = PixelInitialiser(sensor, model.with_table(None), layout, prior, policy.n_init_frames,
                                 policy.gate_probability)
        for frame in frames:
            if start.add_frame(frame) and (result := start.try_initialise()) is not None:
                return result, 0
        raise InsufficientDataError(f"the {name + layout.suffix} could not start from one camera's {len(frames)} "
                                    f"frame(s): it needs {max(policy.n_init_frames, MIN_FRAMES)} frames over "
                                    f"{MIN_SPAN_S:g} s at least that agree with one flight")
    init = RobustInitialiser(model, layout, prior, policy.n_init_frames, policy.init_window,
                             policy.gate_probability)
    for frame in frames:
        if not sensor.rows(frame).any():
            continue
        init.add(frame.t_s, sensor.point(frame))
        result = init.try_initialise()
        if result is not None:
            return result, init.n_refused
    raise insufficient_data(name + layout.suffix, frames, sensor, policy.n_init_frames)
