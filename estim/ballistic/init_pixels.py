"""A start from pixels alone: the initiator of a ball seen by one camera (or by cameras that do
not see it together).

With gravity known, one camera makes a flight observable: the ball's image is the projection
of ``p(t) = p0 + v0 tau - g tau^2 / 2 e_z``, and only the true depth makes the image path
bend as gravity does (the scale is fixed by g). Every pixel seen gives two equations LINEAR in
(p0, v0): with the camera centre c and the unit ray d through the pixel, and e1, e2 unit
vectors perpendicular to d,

    e_j . (p0 + tau v0) = e_j . (c + g tau^2 / 2 e_z)        (j = 1, 2)                    (1)

(the ray constraint d x (p(tau) - c) = 0; cf. the DLT of Hartley and Zisserman, section 4.1,
with the gravity term known). The least-squares solution of (1) over a window of frames is
refined by Gauss-Newton on the reprojection error through the full motion model (drag and
spin at their prior means, the table), observations failing the chi-square gate are
dropped one at a time, and the start is accepted when the rest pass the track-wise gate.

The window must bend: it needs `MIN_FRAMES` frames over `MIN_SPAN_S` seconds at least (0.1 s
drops a ball 5 cm below its tangent; at 25 Hz that is 6 frames, 0.2 s).
"""

from __future__ import annotations

import numpy as np

from estim.ballistic.init import InitResult
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import DEFAULT_PRIOR, ParamPrior
from estim.ballistic.sensors.base import Frame, chi2_gates
from estim.typing import FloatArray

MIN_FRAMES = 6
MIN_SPAN_S = 0.1
MAX_WINDOW = 40              # frames kept while waiting to start
NO_BOUNCE_SPAN_S = 0.4       # [s] of frames without a bounce before a start from gravity alone (with a table)
GN_ITERATIONS = 15
START_COV_INFLATION = 4.0    # the start's covariance x this: drag and spin were fixed at their prior means


class PixelInitialiser:
    """The `parts.Initiator` of a `PixelModel` whose frames give no 3-D point (module docstring).

    It takes whole frames (`takes_frames`): the `Tracker` offers each with `add_frame`.
    """

    takes_frames = True

    def __init__(self, sensor: object, model: BallisticModel, layout: ParamLayout, prior: ParamPrior | None,
                 n_init: int = MIN_FRAMES, gate_probability: float = 0.9999) -> None:
        self.sensor, self.model, self.layout, self.prior = sensor, model, layout, prior
        self.n_init = max(int(n_init), MIN_FRAMES)
        self.gate_probability = gate_probability
        self._frames: list[Frame] = []
        self.n_refused = 0

    def reset(self) -> None:
        self._frames = []

    def fresh(self) -> PixelInitialiser:
        return PixelInitialiser(self.sensor, self.model, self.layout, self.prior, self.n_init, self.gate_probability)

    def __len__(self) -> int:
        return len(self._frames)

    def add(self, t_s: float, point: object) -> bool:
        """The point protocol of `parts.Initiator`: a pixel start takes frames (`add_frame`)."""
        return False

    def add_frame(self, frame: Frame) -> bool:
        if not self.sensor.rows(frame).any():
            return False
        self._frames.append(frame)
        if len(self._frames) > MAX_WINDOW:
            self._frames.pop(0)
        return True

    def try_initialise(self) -> InitResult | None:
        """With a table: the start through the first bounce once frames after it are in
        (`init_bounce`; before it, one camera's depth rests on gravity alone, and a spinning
        ball's Magnus force biases it), or from gravity alone once `NO_BOUNCE_SPAN_S` have
        passed without one (a ball that misses the table). Without: from gravity alone."""
        frames = self._frames
        if len(frames) < self.n_init or frames[-1].t_s - frames[0].t_s < MIN_SPAN_S:
            return None
        result = None
        if self.model.table is not None:
            from estim.ballistic.init_bounce import bounce_start

            result = bounce_start(self.sensor, frames, self.model, self.layout, self.prior)
            if result is not None:
                result = carried(result, frames[-1].t_s, self.model, self.layout)
            elif frames[-1].t_s - frames[0].t_s < NO_BOUNCE_SPAN_S:
                return None
        if result is None:
            result = pixel_start(self.sensor, frames, self.model, self.layout, self.prior, self.gate_probability)
        if result is None:
            return None
        self._frames = []
        return result


def carried(result: InitResult, t_s: float, model: BallisticModel, layout: ParamLayout) -> InitResult:
    """A start carried to `t_s` through the model (first-order covariance): the state of the
    latest frame, so that a filter begins where the frames it was fitted to end."""
    x, Phi = model.propagate_state_jacobian(result.x, t_s - result.t_ref_s, layout)
    P = Phi @ result.P @ Phi.T
    return InitResult(x, 0.5 * (P + P.T), float(t_s), result.inlier_times_s, result.n_outliers, result.chi2_fit)


def _fixed_model(model: BallisticModel, layout: ParamLayout, prior: ParamPrior) -> BallisticModel:
    if layout.drag:
        model = model.with_drag(max(prior.drag_mean_per_m, 0.0))
    if layout.spin:
        model = model.with_spin(prior.spin_mean_radps)
    return model


def ray_normals(cam: object, uv_px: FloatArray) -> tuple[FloatArray, FloatArray]:
    """e1, e2 of eq. (1): two unit vectors perpendicular to the ray through the pixel `uv_px` (2,)
    [px] and to each other (the rows of the ray constraint d x (p - c) = 0 that count)."""
    d = np.asarray(cam.ray_world(uv_px), dtype=np.float64).reshape(3)
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def linear_start(sensor: object, frames: list[Frame], t_ref_s: float, g: float) -> FloatArray | None:
    """Eq. (1): [p0, v0] (6,) at `t_ref_s` from every camera row of `frames`, or None if singular."""
    rig = sensor.rig
    A, b = [], []
    for frame in frames:
        tau = frame.t_s - t_ref_s
        uv = frame.z.reshape(rig.n_cameras, 2)
        for cam, q in zip(rig.cameras, uv):
            if not np.isfinite(q).all():
                continue
            c = np.asarray(cam.c_world, dtype=np.float64)
            for e in ray_normals(cam, q):
                A.append(np.concatenate([e, tau * e]))
                b.append(e @ c + 0.5 * g * tau * tau * e[2])
    if len(A) < 6:
        return None
    A, b = np.array(A), np.array(b)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    if not np.isfinite(x).all() or np.linalg.matrix_rank(A) < 6:
        return None
    return x


def pixel_start(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                prior: ParamPrior | None, gate_probability: float) -> InitResult | None:
    """The start of the module docstring over `frames` (in time order), or None."""
    prior = prior or DEFAULT_PRIOR
    t_ref = frames[-1].t_s
    x = linear_start(sensor, frames, t_ref, model.g)
    if x is None:
        return None
    fixed = _fixed_model(model, layout, prior)
    tau = np.array([f.t_s for f in frames]) - t_ref
    z = np.array([sensor.flat(f) for f in frames])
    used = np.isfinite(z)
    sigma = sensor.noise_scale()
    n = len(frames)
    groups = sensor.groups
    n_obs = sum(int(used[:, g].all(axis=1).sum()) for g in groups)
    gates = chi2_gates(1.0 - (1.0 - gate_probability) / max(n_obs, 1), {2})
    n_dropped = 0
    for _ in range(max(n_obs - 6, 1)):
        with np.errstate(over="ignore", invalid="ignore"):    # a diverging step on wild data: refused below
            x, J, r = _gauss_newton(sensor, fixed, x, tau, z, used, n)
        if x is None:
            return None
        d2 = np.stack([(r[:, g] ** 2).sum(axis=1) for g in groups], axis=1) / sigma**2   # (N, n_groups)
        seen = np.stack([used[:, g].all(axis=1) for g in groups], axis=1)
        d2 = np.where(seen, d2, 0.0)
        worst = np.unravel_index(int(np.argmax(d2)), d2.shape)
        if d2[worst] <= gates[2]:
            break
        used[worst[0], groups[worst[1]]] = False                  # the worst observation goes
        n_dropped += 1
        if int(seen.sum()) - 1 < MIN_FRAMES:
            return None
    else:
        return None
    keep = used.any(axis=1)
    if int(keep.sum()) < MIN_FRAMES:
        return None
    info = J.T @ J / sigma**2
    try:
        P6 = START_COV_INFLATION * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(P6).all():
        return None
    dim = layout.dim
    x_aug = np.empty(dim)
    x_aug[:6] = x
    P = np.zeros((dim, dim))
    P[:6, :6] = 0.5 * (P6 + P6.T)
    if dim > 6:
        x_aug[6:] = prior.mean(layout)
        P[6:, 6:] = prior.cov(layout)
    chi2 = float((np.where(used, r, 0.0) ** 2).sum() / sigma**2)
    times = tuple(float(f.t_s) for f, k in zip(frames, keep) if k)
    return InitResult(x_aug, P, t_ref, times, n_dropped, chi2)


def _gauss_newton(sensor: object, model: BallisticModel, x: FloatArray, tau: FloatArray, z: FloatArray,
                  used: np.ndarray, n: int) -> tuple[FloatArray | None, FloatArray, FloatArray]:
    """Gauss-Newton on the reprojection error of [p, v] at tau = 0: (x, the Jacobian of the used
    residuals (m, 6), the residuals (N, dim) with unused entries 0)."""
    J = np.zeros((0, 6))
    r = np.zeros_like(z)
    for _ in range(GN_ITERATIONS):
        states, Phi = model.propagate_state_jacobian_batch(np.repeat(x[None], n, axis=0), tau)
        h, H = sensor.h_and_jacobian_batch(states[:, :3])                # (N, dim), (N, dim, 3)
        if not (np.isfinite(h[used]).all() and np.isfinite(H[used]).all()):
            return None, J, r
        r = np.where(used, z - h, 0.0)
        Jf = H @ Phi[:, :3, :6]                                           # (N, dim, 6)
        J = Jf[used]
        step, *_ = np.linalg.lstsq(J, r[used], rcond=None)
        x = x + step
        if not np.isfinite(x).all():
            return None, J, r
        if np.abs(step).max() < 1e-9:
            break
    states = model.propagate_state_jacobian_batch(np.repeat(x[None], n, axis=0), tau)[0]
    r = np.where(used, z - sensor.h_and_jacobian_batch(states[:, :3])[0], 0.0)
    return x, J, r
