"""The start of a one-camera track that bounces: the table fixes the depth that one camera lacks.

From one camera, a free flight's depth rests on gravity alone (`init_pixels`), and a spinning
ball's Magnus force bends the image path as a different depth would (topspin of 50 rev/s adds
a fifth of g: the depth comes out a fifth off). At a bounce the ball touches the table's
contact plane: the ray through its image there meets the plane at the ball's centre. So:

1. the bounce is found in the image, as the split of the track into two quadratics in time
   (per image coordinate) that explains it best; the bounce time and image point are where
   the two curves meet (`_image_bounce`);
2. the ball's centre at the bounce, P_b, is that ray's intersection with the contact plane;
3. each side of the bounce is the flight through P_b with a constant acceleration a (gravity,
   drag and Magnus over a short span), linear in (v, a) given P_b, by the ray constraints of
   `init_pixels` eq. (1):

       e_j . (tau v + tau^2 / 2 a) = e_j . (c - P_b)                                          (1)

4. the state at the bounce is then (P_b, v) with the drag and the spin at their prior means
   (the incoming side's acceleration is too noisy to read a spin from), carried back to the frame
   before the last one before the bounce: every frame lies within a short flight of it;
5. Gauss-Newton (Levenberg-damped) on the reprojection error of every frame through the full
   model with the table, over [p, v] at that frame and the estimated parameters, with their
   priors.

None when no bounce is found on the table: then `init_pixels` starts the track.
"""

from __future__ import annotations

import math

import numpy as np

from estim.ballistic.gating import DEFAULT_GATE_PROBABILITY
from estim.ballistic.image_outliers import suspect_frames
from estim.ballistic.init import InitResult
from estim.ballistic.init_pixels import ray_normals
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import DEFAULT_PRIOR, ParamPrior
from estim.ballistic.sensors.base import Frame, chi2_gates
from estim.typing import FloatArray

MIN_SIDE_FRAMES = 3
RESCUE_SIDE_FRAMES = 2      # a batch that did not converge, or fit inconsistently, is retried with bounces this
                            # close to the track's end (`smoother._rescued`)
SIDE_SPAN_S = 0.1           # [s] of frames each side of a candidate bounce
JUMP_OVER_MEDIAN = 2.0      # a candidate's image-velocity jump over the track's median jump
LM_ITERATIONS = 30
REFINE_WINDOWS_S = (0.05, 0.15)   # [s] after the bounce: the growing windows of step 5
START_MARGIN_M = 0.3         # [m] a candidate bounce this far off the table is still tried
CONTACT_SEARCH_STEPS = 9     # contact times tried across the frame gap of a candidate bounce
SPEED_SEARCH_MPS = 8.0       # [m/s] either way along the least-seen velocity direction, when no speed fits
MAX_SPEED_MPS = 25.0         # [m/s] the line search's stretch: no faster ball (strokes reach about 20 m/s)
SPEED_SEARCH_STEPS = 17     # per pass of the line search (two passes: coarse, then fine)
FALLBACK_GAPS = 6            # dense frames: the gaps of largest jump tried when no candidate fits
DENSE_GAP_S = 0.02          # [s] frames closer than this place the contact well enough by the image curves
SCORE_SPAN_S = 0.2          # [s] each side of the bounce: the frames a candidate start is scored on
GOOD_FIT_SIGMAS = 2.0       # a spin hypothesis fitting this well ends the search
BOUNCE_BEFORE_TOL_S = 0.01  # [s] a bounce this close before the reference is the reference's own
CHI2_SIGMAS = 6.0           # a start's chi-square may exceed its dof by this many standard deviations
MAX_SPIN_RADPS = 1200.0     # a start's spin is clipped here (about 190 rev/s, beyond any stroke)
STATE_DOF = 6               # [p, v]: the unknowns without a prior (drag and spin each bring theirs)


def _quadratic(t: FloatArray, q: FloatArray) -> FloatArray:
    """Least-squares quadratic in t through q (n, 2): coefficients (3, 2) of 1, t, t^2."""
    A = np.stack([np.ones_like(t), t, t * t], axis=1)
    return np.linalg.lstsq(A, q, rcond=None)[0]


def _image_bounces(t: FloatArray, q: FloatArray, every_gap: bool = False,
                   min_side: int = MIN_SIDE_FRAMES) -> list[tuple]:
    """Candidate bounces in an image track, in time order: (index of the last frame before, time
    [s], image point (2,) [px]) (step 1).

    At each gap between frames k and k+1, quadratics in time fitted to the `m` frames on each
    side (those within `SIDE_SPAN_S`, at least `min_side` + 1) give the image velocity at
    the gap's middle; a bounce is a jump in it. A candidate is a gap whose jump is the largest
    within m / 2 frames and over `JUMP_OVER_MEDIAN` times the track's median jump; its time and
    image point are where the two quadratics meet. `every_gap`: every gap, largest jump first
    (sparse frames, where the jump of four-frame quadratics is lost in their noise). A gap has
    `min_side` frames on each side at least."""
    n = t.shape[0]
    if n < 2 * min_side:
        return []
    dt = float(np.median(np.diff(t)))
    m = max(min_side + 1, round(SIDE_SPAN_S / dt) if dt > 0 else 0)
    jump = np.zeros(n)
    fits: dict[int, tuple[FloatArray, FloatArray, float]] = {}
    for k in range(min_side - 1, n - min_side):
        t_mid = 0.5 * (t[k] + t[k + 1])
        c1 = _quadratic(t[max(0, k + 1 - m):k + 1] - t_mid, q[max(0, k + 1 - m):k + 1])
        c2 = _quadratic(t[k + 1:k + 1 + m] - t_mid, q[k + 1:k + 1 + m])
        jump[k] = float(np.linalg.norm(c1[1] - c2[1]))
        fits[k] = (c1, c2, t_mid)
    floor = JUMP_OVER_MEDIAN * float(np.median(jump[list(fits)]))
    out = []
    near = max(1, m // 2)                                 # a candidate is the largest jump this close
    gaps = sorted(fits, key=lambda k: -jump[k]) if every_gap else list(fits)
    for k in gaps:
        if every_gap or (jump[k] > floor and jump[k] >= jump[max(0, k - near):k + near + 1].max()):
            c1, c2, t_mid = fits[k]
            grid = np.linspace(t[k] - t_mid, t[k + 1] - t_mid, 41)
            A = np.stack([np.ones_like(grid), grid, grid * grid], axis=1)
            i = int(np.argmin(((A @ c1 - A @ c2) ** 2).sum(axis=1)))
            out.append((k, float(grid[i] + t_mid), 0.5 * (A[i] @ c1 + A[i] @ c2), c1, c2, t_mid))
    return out


def _side_fit(frames: list[Frame], cam: object, cam_index: int, p_b: FloatArray, t_b: float,
              accel: FloatArray | None = None) -> tuple[FloatArray, FloatArray] | None:
    """Eq. (1) over one side's frames: (v, a) (3,) each at the bounce, or None. With `accel` the
    acceleration is that one, and only v is fitted."""
    A, b = [], []
    c = np.asarray(cam.c_world, dtype=np.float64)
    for f in frames:
        q = f.z.reshape(-1, 2)[cam_index]
        if not np.isfinite(q).all():
            continue
        tau = f.t_s - t_b
        for e in ray_normals(cam, q):
            if accel is None:
                A.append(np.concatenate([tau * e, 0.5 * tau * tau * e]))
                b.append(e @ (c - p_b))
            else:
                A.append(tau * e)
                b.append(e @ (c - p_b) - 0.5 * tau * tau * (e @ accel))
    unknowns = 6 if accel is None else 3
    if len(A) < unknowns:
        return None
    sol, *_ = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)
    if not np.isfinite(sol).all():
        return None
    return (sol[:3], sol[3:]) if accel is None else (sol, accel)


def _weakest_velocity(frames: list[Frame], cam: object, cam_index: int, t_b: float) -> FloatArray:
    """The unit velocity direction eq. (1) pins down least over these frames (along the rays,
    for a ball flying towards or away from the camera)."""
    A = []
    for f in frames:
        q = f.z.reshape(-1, 2)[cam_index]
        if not np.isfinite(q).all():
            continue
        A += [(f.t_s - t_b) * e for e in ray_normals(cam, q)]
    return np.linalg.svd(np.array(A))[2][-1]


def thinned(frames: list[Frame], max_step_s: float) -> list[Frame]:
    """A batch's frames for its start through the bounce: at dense rates every k-th one (and the
    last), k the most frames within one RK4 step `max_step_s`, so each span between them is one
    step. The start needs the basin, not the optimum (the graph over every frame finds that),
    and each evaluation of the flight costs a step per span: at 250 Hz a third of the cost."""
    if len(frames) < 3:
        return frames
    dt = float(np.median(np.diff([f.t_s for f in frames])))
    k = max(1, int(max_step_s / dt)) if dt > 0.0 else 1
    return frames if k == 1 else frames[::k] + ([frames[-1]] if (len(frames) - 1) % k else [])


def bounce_start(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                 prior: ParamPrior | None, min_side_frames: int = MIN_SIDE_FRAMES) -> InitResult | None:
    """Steps 1-5 of the module docstring for a `PixelModel` and a model with a table, on the
    camera that saw the most frames (the fit of step 5 uses every camera's rows). A candidate
    bounce has `min_side_frames` frames on each side at least (`RESCUE_SIDE_FRAMES`: the retry of
    a batch that did not converge or fit inconsistently, whose track may end a frame or two after
    its bounce).

    Gross outliers: the search runs first without the frames of that camera's image track that no
    stretch of their neighbours agrees with (`image_outliers.suspect_frames`); the start it gives
    is then fitted again to every frame it explains (`_with_explained`), the rest counted in
    `n_outliers` and left out of `inlier_times_s`. Of several suspects, each alone is then left
    out; when no cleaned track gives a start, or none is suspect, the whole track is searched."""
    if model.table is None:
        return None
    prior = prior or DEFAULT_PRIOR
    n_cams = sensor.rig.n_cameras
    counts = [sum(bool(np.isfinite(f.z.reshape(n_cams, 2)[c]).all()) for f in frames) for c in range(n_cams)]
    c_best = int(np.argmax(counts))
    seen = [f for f in frames if np.isfinite(f.z.reshape(n_cams, 2)[c_best]).all()]
    if len(seen) < 2 * min_side_frames:
        return None
    q = np.array([f.z.reshape(n_cams, 2)[c_best] for f in seen])
    suspect = suspect_frames(np.array([f.t_s for f in seen]), q, sensor.noise_scale())
    suspects = [f.t_s for f, s in zip(seen, suspect) if s]
    # without every suspect; then, of several, without each one alone (a frame just after the bounce
    # next to a false detection has only it for a neighbour on its side, and is suspect too)
    for dropped in ([set(suspects)] if suspects else []) + ([{t_s} for t_s in suspects] if len(suspects) > 1 else []):
        clean = [f for f in frames if f.t_s not in dropped]
        result = _search(sensor, clean, model, layout, prior, min_side_frames, c_best)
        # (without the frames after its bounce, a track fits a flight that misses the table, at a
        # depth from gravity alone: no start through a bounce)
        if result is not None and _bounces_within(model, layout, result, clean[-1].t_s):
            return _with_explained(sensor, frames, model, layout, prior, result)
    return _search(sensor, frames, model, layout, prior, min_side_frames, c_best)


def _with_explained(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                    prior: ParamPrior, result: InitResult) -> InitResult:
    """The start `result` of a track without its suspect frames, fitted again (step 5) to every
    frame whose reprojection chi-square at it is within the gate (`gating.DEFAULT_GATE_PROBABILITY`);
    `result` itself when that fit does not pass."""
    r = _residuals(sensor, frames, model, layout, result.x, result.t_ref_s)
    if r is None:                                        # (a flight the frames' span cannot carry)
        return result
    d2 = (r * r).sum(axis=1)
    n_rows = [int(sensor.rows(f).sum()) for f in frames]
    gates = chi2_gates(DEFAULT_GATE_PROBABILITY, range(0, r.shape[1] + 1))
    explained = [f for f, d, m in zip(frames, d2, n_rows) if np.isfinite(d) and d <= gates[m]]
    n_out = len(frames) - len(explained)
    refit = _refine_layout(sensor, explained, model, layout, prior, result.x, result.t_ref_s)
    if refit is None or not _passes(sensor, explained, refit.chi2_fit):
        refit, n_out = result, len(frames) - len(result.inlier_times_s)
    out = InitResult(refit.x, refit.P, refit.t_ref_s, refit.inlier_times_s, n_out, refit.chi2_fit)
    object.__setattr__(out, "whole_track", True)
    return out


def _search(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout, prior: ParamPrior,
            min_side_frames: int, c_best: int) -> InitResult | None:
    """Steps 1-5 over `frames`, the bounce found in camera `c_best`'s image track (`bounce_start`)."""
    table = model.table
    n_cams = sensor.rig.n_cameras
    cam = sensor.rig.cameras[c_best]
    seen = [f for f in frames if np.isfinite(f.z.reshape(n_cams, 2)[c_best]).all()]
    if len(seen) < 2 * min_side_frames:
        return None
    t = np.array([f.t_s for f in seen])
    q = np.array([f.z.reshape(n_cams, 2)[c_best] for f in seen])
    tried = set()
    # the first candidate that passes the gate may be a wrong bounce that a short track cannot refuse:
    # the candidates are tried until one fits within GOOD_FIT_SIGMAS, and the best fit is kept
    found_best: InitResult | None = None
    grazing: InitResult | None = None         # the best fit that meets the table before the second frame
    sparse_track = float(np.median(np.diff(t))) > DENSE_GAP_S
    # the candidates, then (should none fit) the other gaps by their jump: every one at a sparse
    # rate, the largest `FALLBACK_GAPS` at a dense one
    fallback = _image_bounces(t, q, every_gap=True, min_side=min_side_frames)
    candidates = _image_bounces(t, q, min_side=min_side_frames)
    for k, t_b, q_b, c1, c2, t_mid in candidates + (fallback if sparse_track else fallback[:FALLBACK_GAPS]):
        if k in tried:
            continue
        tried.add(k)
        # where the two image curves meet is the bounce only roughly (at 25 Hz a quadratic in time
        # over four frames is a poor image path): the contact times across the frame gap, each
        # with its image point on the incoming curve, are scored by the whole track's fit
        best = None
        sparse = t[k + 1] - t[k] > DENSE_GAP_S
        times = np.unique(np.r_[t_b, np.linspace(t[k], t[k + 1], CONTACT_SEARCH_STEPS)]) if sparse else [t_b]
        near = [f for f in frames if t_b - SCORE_SPAN_S <= f.t_s <= max(t_b + SCORE_SPAN_S, t[min(k + 4, len(t) - 1)])]
        for t_c in times:
            tc = float(t_c) - t_mid
            q_c = q_b if t_c == t_b else np.array([1.0, tc, tc * tc]) @ c1
            found = _start_at(sensor, near, seen, cam, c_best, model, layout, prior, k, float(t_c), q_c,
                              min_side_frames)
            if found is not None and (best is None or found[0] < best[0]):
                best = found
        if best is not None:
            result = refine_through_bounce(sensor, frames, model, layout, prior, best[1], best[2],
                                           min_side_frames=min_side_frames)
            if result is None:
                continue
            before = _first_bounce_before(model, layout, result, frames[0].t_s)
            if before is not None:
                if before < frames[1].t_s and (grazing is None or result.chi2_fit < grazing.chi2_fit):
                    grazing = result
                continue
            if found_best is None or result.chi2_fit < found_best.chi2_fit:
                found_best = result
                # a fit the noise explains ends the search (no later candidate can beat it much), unless
                # it leaves the table altogether: a short track may fit a free flight at another depth
                # (at 25 Hz, 8 frames from the side: 3.3 m off at chi-square 16; the true bounce, next
                # in line, 6)
                if _passes(sensor, frames, result.chi2_fit, GOOD_FIT_SIGMAS) and \
                        _bounces_within(model, layout, result, frames[-1].t_s):
                    break
    # a track whose first frame is close to the table: a fit carried back may graze it before the
    # second frame (one camera's depth is loose at the far end); no better start than that one
    # (a free flight from gravity alone lands metres off)
    if found_best is None and grazing is not None:
        object.__setattr__(grazing, "grazes_table", True)     # (read by the batch: `smoother._rescued`)
        return grazing
    return found_best


def _bounces_within(model: BallisticModel, layout: ParamLayout, result: InitResult, t_last_s: float) -> bool:
    """Whether the fitted flight bounces on the table between its reference and `t_last_s`."""
    with np.errstate(all="ignore"):
        return bool(model.bounce_events(result.x, t_last_s - result.t_ref_s, layout))


def _first_bounce_before(model: BallisticModel, layout: ParamLayout, result: InitResult,
                         t_first_s: float) -> float | None:
    """The time [s] of the first bounce of the fitted flight, carried back to the first frame and
    forward again, before its reference, or None. Such a fit went past an earlier bounce (a later
    candidate, the first one missed) on a path that meets the table one way and not the other (at
    its edge, or through a rolling bounce's inverse), and a batch graph started from it does not
    converge; or, met before the second frame, the fit grazes the table at a track's start close
    to it (`_search`)."""
    span = t_first_s - result.t_ref_s
    if span >= -BOUNCE_BEFORE_TOL_S:
        return None
    x_first = model.trajectory(result.x, np.array([span]), layout, jacobian=False)[0][0]
    # (the reference sits a frame before its bounce: a bounce met carrying forward within
    # BOUNCE_BEFORE_TOL_S of it is that bounce, reached a step sooner)
    events = model.bounce_events(x_first, -span - BOUNCE_BEFORE_TOL_S, layout)
    return t_first_s + float(events[0].t_rel_s) if events else None


def _start_at(sensor: object, frames: list[Frame], seen: list[Frame], cam: object, cam_index: int,
              model: BallisticModel,
              layout: ParamLayout, prior: ParamPrior, k: int, t_b: float,
              q_b: FloatArray, min_side: int = MIN_SIDE_FRAMES) -> tuple[float, FloatArray, float] | None:
    """Steps 2-4 for one candidate bounce at `t_b` and image point `q_b`: (the whole track's
    chi-square, the start state, its time), or None when the point is not on the table."""
    table = model.table
    d = np.asarray(cam.ray_world(q_b), dtype=np.float64).reshape(3)
    c = np.asarray(cam.c_world, dtype=np.float64)
    nd = float(table.normal @ d)
    if abs(nd) < 1e-9:
        return None
    lam = (table.contact_offset_m - float(table.normal @ c)) / nd
    p_b = c + lam * d                                                     # step 2
    if not (lam > 0.0 and table.on_table(p_b, START_MARGIN_M)):
        return None                                       # (far views place it along the ray only roughly)
    # step 3, on the frames within SIDE_SPAN_S before the bounce (a constant acceleration over them)
    before = [f for f in seen[:k + 1] if f.t_s >= t_b - SIDE_SPAN_S]
    if len(before) < min_side + 1:
        before = seen[max(0, k - min_side):k + 1]
    k_drag = max(prior.drag_mean_per_m, 0.0) if layout.drag else model.drag_k_per_m
    gravity = np.array([0.0, 0.0, -model.g])
    incoming = _side_fit(before, cam, cam_index, p_b, t_b, gravity)
    if incoming is None:
        return None
    for _ in range(2):                      # drag at its prior mean, at the velocity found
        v = incoming[0]
        incoming = _side_fit(before, cam, cam_index, p_b, t_b, gravity - k_drag * float(np.linalg.norm(v)) * v)
        if incoming is None:
            return None
    # the reference: the frame before the last one before the bounce (a state at or just inside the
    # contact plane bounces at once carried forward and not carried back, and a fit moves it there)
    t_ref = seen[max(k - 1, 0)].t_s
    free = model.with_table(None)
    params = np.concatenate([[k_drag] if layout.drag else [], prior.spin_mean_radps if layout.spin else []])

    def start(v: FloatArray) -> FloatArray:
        return free.propagate_state(np.concatenate([p_b + 1e-9 * table.normal, v, params]), t_ref - t_b, layout)

    # The velocity along the rays is what one camera sees least (a ball flying away from it):
    # search it on a line, by the whole track's fit through the bounce
    w = _weakest_velocity(before, cam, cam_index, t_b)
    best = None
    # the line's stretch where the ball is no faster than MAX_SPEED_MPS (|v + s w| = V at two s)
    v0 = incoming[0]
    vw = float(v0 @ w)
    disc = vw * vw - float(v0 @ v0) + MAX_SPEED_MPS**2
    centre, half = (-vw, math.sqrt(disc)) if disc > 0.0 else (-vw, SPEED_SEARCH_MPS)
    for _ in range(2):                                    # a coarse line, then a finer one around its best
        for s in np.linspace(centre - half, centre + half, SPEED_SEARCH_STEPS):
            v = incoming[0] + s * w
            if float(table.normal @ v) >= 0.0:
                continue                                  # the ball must meet the table moving into it
            x = start(v)
            c = _cost(sensor, frames, model, layout, prior, x, t_ref)
            if math.isfinite(c) and (best is None or c < best[0]):
                best = (c, x, s)
        if best is None:
            return None
        centre, half = best[2], 2.0 * half / (SPEED_SEARCH_STEPS - 1)
    return best[0], best[1], t_ref


def _residuals(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
               x: FloatArray, t_ref_s: float) -> FloatArray | None:
    """The whitened reprojection residuals (N, dim) of the state `x` at `t_ref_s` on `frames`, 0
    where a frame has no measurement; None when the flight cannot be evaluated."""
    tau = np.array([f.t_s for f in frames]) - t_ref_s
    z = np.array([sensor.flat(f) for f in frames])
    try:
        with np.errstate(all="ignore"):
            states = model.trajectory(x, tau, layout, jacobian=False)[0]
            h = sensor.h_and_jacobian_batch(states[:, :3])[0]
    except (np.linalg.LinAlgError, ValueError):
        return None
    return np.where(np.isfinite(z), z - h, 0.0) / sensor.noise_scale()


def _cost(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout, prior: ParamPrior,
          x: FloatArray, t_ref_s: float) -> float:
    """The reprojection chi-square (with the priors) of the state `x` at `t_ref_s` on `frames` (inf
    when the flight cannot be evaluated)."""
    r = _residuals(sensor, frames, model, layout, x, t_ref_s)
    if r is None:
        return math.inf
    cost = float((r * r).sum())
    if layout.dim > 6:
        dp = x[6:] - prior.mean(layout)
        cost += float(dp @ np.linalg.solve(prior.cov(layout), dp))
    return cost if math.isfinite(cost) else math.inf


def refine_through_bounce(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                          prior: ParamPrior, x: FloatArray, t_ref_s: float, *,
                          spin_starts: bool = True, min_side_frames: int = MIN_SIDE_FRAMES) -> InitResult | None:
    """Step 5: Levenberg-damped Gauss-Newton of the state at `t_ref_s` (just before the bounce),
    with the priors, on growing windows of frames: those up to `REFINE_WINDOWS_S` after the
    bounce, each fit gated (a wrong candidate bounce fails early), then the whole track.

    The outgoing flight shows the spin (a bounce turns r omega, metres per second at
    table-tennis spins, into velocity), but a few frames of it fit more than one spin, and a fit
    that took the wrong one drifts off as the window grows. So the spin starts from
    `SPIN_STARTS` hypotheses (the given one, top- and backspin, and sidespin either way, at
    twice the prior's spread), each carried through the windows while it passes the gate;
    the one that fits the whole track best is kept (the search ends at a fit within
    `GOOD_FIT_SIGMAS` of its degrees of freedom) (`spin_starts` False: `x`'s spin only, for a
    start that has seen the bounce, a filter's)."""
    best: InitResult | None = None
    for x0 in (_spin_starts(x, layout, prior, model.table.normal) if spin_starts else [x]):
        result = _windows(sensor, frames, model, layout, prior, x0, t_ref_s, min_side_frames)
        if result is not None and (best is None or result.chi2_fit < best.chi2_fit):
            best = result
            if _passes(sensor, frames, result.chi2_fit, GOOD_FIT_SIGMAS):
                break                      # a fit the noise explains: the other hypotheses cannot beat it much
    return best


def _spin_starts(x: FloatArray, layout: ParamLayout, prior: ParamPrior, normal: FloatArray) -> list[FloatArray]:
    """The start `x` and its spin hypotheses (`refine_through_bounce`)."""
    if not layout.spin:
        return [x]
    v = x[3:6]
    across = np.cross(normal, v)
    if float(np.linalg.norm(across)) < 1e-9:
        return [x]
    across /= np.linalg.norm(across)
    size = 2.0 * float(np.sqrt(np.max(np.diag(prior.cov(ParamLayout(False, True))))))
    out = [x]
    for axis in (across, -across, normal, -normal):
        y = x.copy()
        y[layout.spin_slice] = np.asarray(prior.spin_mean_radps) + size * axis
        out.append(y)
    return out


def _windows(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout, prior: ParamPrior,
             x: FloatArray, t_ref_s: float, min_side: int = MIN_SIDE_FRAMES) -> InitResult | None:
    """The growing windows of `refine_through_bounce` from one start (each with `min_side`
    frames after the bounce at least)."""
    result = None
    after = [f.t_s for f in frames if f.t_s > t_ref_s]
    for span in REFINE_WINDOWS_S:
        # at least min_side frames after the bounce in a window
        end = max(t_ref_s + span, after[min(min_side, len(after)) - 1] if after else t_ref_s)
        window = [f for f in frames if f.t_s <= end]
        result = _refine_layout(sensor, window, model, layout, prior, x, t_ref_s)
        if result is None or not _passes(sensor, window, result.chi2_fit):
            return None
        x = result.x
        if len(window) == len(frames):
            return result
    result = _refine_layout(sensor, frames, model, layout, prior, x, t_ref_s)
    return result if result is not None and _passes(sensor, frames, result.chi2_fit) else None


def _passes(sensor: object, frames: list[Frame], chi2: float,
            sigmas: float = CHI2_SIGMAS) -> bool:
    """The fit's chi-square within `sigmas` standard deviations of its degrees of freedom.

    The chi-square holds the priors' terms (`_cost`): each estimated parameter brings a prior row
    as well as an unknown, so the degrees of freedom are the observations less the 6 of [p, v]
    (counting only the observations, a short track's fit through the bounce with a spin far from
    the prior's mean was refused: 14 rows (7 frames at 25 Hz) gated at 4 dof instead of 8)."""
    n_obs = int(np.isfinite(np.array([sensor.flat(f) for f in frames])).sum())
    dof = max(n_obs - STATE_DOF, 1)
    return math.isfinite(chi2) and chi2 <= dof + sigmas * math.sqrt(2.0 * dof)


def _refine_layout(sensor: object, frames: list[Frame], model: BallisticModel, layout: ParamLayout,
                   prior: ParamPrior, x: FloatArray, t_ref_s: float) -> InitResult | None:
    """Levenberg-damped Gauss-Newton of the state `x` (layout) at `t_ref_s` on every frame, with the priors."""
    tau = np.array([f.t_s for f in frames]) - t_ref_s
    z = np.array([sensor.flat(f) for f in frames])
    used = np.isfinite(z)
    sigma = sensor.noise_scale()
    dim = layout.dim
    mean_p, cov_p = prior.mean(layout), prior.cov(layout)
    W_p = np.linalg.inv(cov_p) if dim > 6 else np.zeros((0, 0))

    def whitened(h: FloatArray) -> FloatArray:
        return (np.where(used, z - h, 0.0) / sigma).reshape(-1)

    def residual_cost(x: FloatArray, r: FloatArray) -> float:
        cost = float(r @ r)
        if dim > 6:
            dp = x[6:] - mean_p
            cost += float(dp @ W_p @ dp)
        return cost

    def cost_only(x: FloatArray) -> float:
        # the same states and cost as `cost_and_jacobian`, bit for bit (the Jacobian-free RK4 is the
        # same map, `motion.rk4`; tested), at a fifth of its price: a refused trial step needs no more
        states = model.trajectory(x, tau, layout, jacobian=False)[0]
        h = sensor.h_and_jacobian_batch(states[:, :3])[0]
        return residual_cost(x, whitened(h))

    def cost_and_jacobian(x: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        states, Phi = model.trajectory(x, tau, layout)
        h, H = sensor.h_and_jacobian_batch(states[:, :3])
        r = whitened(h)
        J = (H @ Phi[:, :3, :]) / sigma                                  # (N, m, dim)
        J = np.where(used[:, :, None], J, 0.0).reshape(-1, dim)
        g = J.T @ r
        A = J.T @ J
        if dim > 6:
            A[6:, 6:] += W_p
            g[6:] -= W_p @ (x[6:] - mean_p)
        return residual_cost(x, r), A, g

    def guarded(f, x: FloatArray):
        try:
            return f(x)
        except (np.linalg.LinAlgError, ValueError):      # a trial state the flight cannot carry
            return None

    with np.errstate(all="ignore"):           # a wild trial step may overflow: it is refused below
        return _levenberg(lambda x: guarded(cost_only, x), lambda x: guarded(cost_and_jacobian, x),
                          x, frames, t_ref_s)


def _levenberg(cost_only, cost_and_jacobian, x: FloatArray, frames: list[Frame],
               t_ref_s: float) -> InitResult | None:
    """Levenberg-damped Gauss-Newton from `x`: `cost_only(x)` -> cost, `cost_and_jacobian(x)` ->
    (cost, J^T J with the priors, the gradient); either None where the flight cannot be carried.
    A trial step is scored by its cost alone; J^T J and the gradient are computed at the steps
    taken (about half the trials)."""
    first = cost_and_jacobian(x)
    if first is None or not math.isfinite(first[0]):
        return None
    cost, A, g = first
    damping = 1e-3
    for _ in range(LM_ITERATIONS):
        try:
            step = np.linalg.solve(A + damping * np.diag(np.diag(A) + 1e-12), g)
        except np.linalg.LinAlgError:
            return None
        trial = x + step
        c_new = cost_only(trial)
        # a step that lowers the cost is evaluated again (the same cost) with J^T J and the gradient
        full = cost_and_jacobian(trial) if c_new is not None and c_new < cost else None
        if full is not None and math.isfinite(full[0]) and full[0] < cost:
            c_new = full[0]
            converged = cost - c_new < 1e-9 * cost
            x, cost, A, g = trial, c_new, full[1], full[2]
            damping = max(damping / 10.0, 1e-9)
            if converged:
                break
        else:
            damping *= 10.0
            if damping > 1e8:
                break
    try:
        P = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return None
    if not (np.isfinite(x).all() and np.isfinite(P).all()):
        return None
    result = InitResult(x, 0.5 * (P + P.T), t_ref_s, tuple(float(f.t_s) for f in frames), 0, cost)
    object.__setattr__(result, "whole_track", True)    # fitted to the whole track through the table
    return result
