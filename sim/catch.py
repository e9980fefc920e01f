"""The closed loop from pixels to gripper: catch a thrown ball with the 6-DOF arm.

At every camera frame (Lund 2002, section 5.2, with our estimators):

1. render both cameras (or, in analytic mode, project with seeded noise) and
   detect the ball;
2. update the online estimator with the detection;
3. predict where the ball crosses the catch plane, with covariance;
4. re-plan: inverse kinematics of the arm to put its capture point there with
   the cup's opening facing the incoming ball (axis along -v at the crossing),
   seeded with the current joints; an unreachable prediction is reported and
   the arm keeps its last reachable target (it is never forced);
5. command the joints through pybullet's motor control (POSITION_CONTROL at the
   URDF's speed and torque limits): the arm moves under real dynamics while the
   world steps the ball and the arm together (no teleporting).

**Catch criterion.** The throw counts as caught when, at some physics step
(1 kHz), the ball's centre comes within `capture_radius_m` of the cup's capture
point (on the cup axis at mid-depth). The default radius is the cup's inner
radius minus the ball's (6 cm - 3 cm = 30 mm for the thesis ball, 26.5 mm for a
tennis ball): a ball whose centre passes that close has gone through the cup's
opening without touching the rim, so the cup was there when the ball arrived.
The contact that follows (the ball hits the cup's bottom and stays or bounces)
is simulated too, but not needed for the verdict. Outcomes: "caught"; "missed" (the closest
approach stayed outside the radius); "unreachable" (the predicted crossing was
outside the arm's reach when the ball arrived); "lost" (the cameras never gave
the estimator enough frames to predict anything).

**Table tennis.** On a scenario with a table (`sim.catch_table`) the world is the
`TableTennisWorld` (table, net, the ball's bounce), the strokes come from
`sample_release`, the arm stands behind the hitting plane (`sim.robot.table_tennis`),
the estimators track through the bounce (``*_bounce``) and the crossing they predict,
and the true one, is the one after the bounce. The loop ends at the true crossing plus
`EXTRA_TIME_S` (not at the last camera frame): nothing after it matters to the catch.
A contact of the arm with the table or the net is flagged.

One idea, so one module despite its length: the closed catch loop.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import estim
from estim.ballistic import registry
from estim.ballistic.crossing import Crossing, crossing_of_state
from estim.errors import GeometryError, InvalidInputError
from estim.evaluation import crossing_error_m, predict
from estim.typing import FloatArray
from sim import catch_table
from sim.analytic import analytic_track, track_from_images
from sim.generate import throw_rngs
from sim.robot.arm import CatchingArm
from sim.robot.model import ArmParameters
from sim.scenario import Scenario
from sim.world import ThrowWorld

EXTRA_TIME_S = 0.15  # keep simulating this long after the last frame or the crossing


PATH_POINTS = 30  # samples of each frame's predicted path (kept for a recording: `run_catch(record_paths=True)`)


def best_estimator(scenario: Scenario) -> str:
    """The default estimator of the loop (`estim.ballistic.registry.best_estimator`): the
    UKF estimating the drag (and the spin, when the ball spins), ISAM2 without either;
    on a table, the UKF estimating drag and spin through the bounce (``ukf_drag_spin_bounce``)."""
    if catch_table.has_table(scenario):
        return catch_table.BEST_TABLE_ESTIMATOR
    spins = scenario.throw.has_spin and scenario.ball.magnus_k > 0
    return registry.best_estimator(has_drag=scenario.ball.drag_k_per_m > 0, has_spin=spins).name


def catch_estimators(scenario: Scenario | None = None) -> tuple[str, ...]:
    """Every registered estimator: online ones run as trackers, batch ones (the thesis's
    method, gtsam, ...) are re-run on the frames so far (`registry.BatchTracker`); on a
    scenario with a table, those that track through the bounce (``*_bounce``)."""
    if scenario is not None and catch_table.has_table(scenario):
        return catch_table.table_estimators()
    return registry.names()


@dataclass(frozen=True)
class FrameRecord:
    """What happened at one camera frame.

    Distances in [m]; NaN where there was nothing yet (no estimate, no target).
    """

    frame: int
    t_s: float
    uv_px: FloatArray                   # (n_cameras, 2) detections, NaN = missed
    predicted_crossing: FloatArray      # (3,) [m]
    predicted_cov: FloatArray           # (3, 3) [m^2]
    crossing_error_m: float
    thesis_error_m: float               # the thesis baseline on the same frames
    reachable: bool
    target_world: FloatArray            # (3,) the arm's current target [m]
    capture_world: FloatArray           # (3,) where the capture point is [m]
    arm_to_target_m: float
    ball_world: FloatArray              # (3,) true ball centre [m]
    link_world: FloatArray              # (L, 3) arm link origins, for the recording
    # with run_catch(record_paths=True), where there is an estimate: its predicted path from
    # now to the predicted crossing, through the bounce, and the next bounce
    path_t_s: FloatArray | None = None              # (PATH_POINTS,) [s]
    path_world: FloatArray | None = None            # (PATH_POINTS, 3) [m]
    path_cov: FloatArray | None = None              # (PATH_POINTS, 3, 3) [m^2]
    bounce_world: FloatArray | None = None          # (3,) the first bounce of the estimate [m]
    bounce_cov: FloatArray | None = None            # (3, 3) [m^2]


@dataclass(frozen=True)
class CatchResult:
    """One throw's outcome (see the module docstring for the criterion)."""

    estimator: str
    seed: int
    throw_index: int
    outcome: str
    caught: bool
    closest_approach_m: float
    t_closest_s: float
    capture_radius_m: float
    true_crossing: FloatArray
    t_true_crossing_s: float
    first_frame_within_radius: int | None   # first frame whose predicted crossing is within the radius
    frames: tuple[FrameRecord, ...]
    max_joint_limit_excess: float            # > 0 means a limit was exceeded [rad or rad/s]
    flight_time_s: float
    wall_time_s: float
    flags: tuple[str, ...] = ()
    images: Any = field(default=None, repr=False)   # (N, 2, H, W, 3) when rendered and kept

    def as_dict(self) -> dict[str, Any]:
        return {"estimator": self.estimator, "seed": self.seed, "throw": self.throw_index, "caught": self.caught,
                "outcome": self.outcome, "closest_approach_m": self.closest_approach_m,
                "first_frame_within_radius": self.first_frame_within_radius,
                "true_crossing_m": self.true_crossing.tolist(), "flight_time_s": self.flight_time_s,
                "wall_time_s": self.wall_time_s, "flags": list(self.flags)}


def _links_world(arm: CatchingArm) -> FloatArray:
    c = arm.client
    pts = [np.asarray(c.getBasePositionAndOrientation(arm.body_id)[0])]  # type: ignore[attr-defined]
    for j in range(c.getNumJoints(arm.body_id)):  # type: ignore[attr-defined]
        pts.append(np.asarray(c.getLinkState(arm.body_id, j, computeForwardKinematics=True)[4]))  # type: ignore[attr-defined]
    return np.array(pts)


@dataclass(frozen=True, eq=False)
class _Throw:
    """One throw: its release state, spin, detection noise and true crossing of the catch plane.

    `truth` is None when the true flight never reaches the plane; `t_end_s` is when the
    simulation stops (the last camera frame or the true crossing, plus `EXTRA_TIME_S`).
    """

    p0_world: FloatArray
    v0_world: FloatArray
    spin_radps: FloatArray
    rng_detections: np.random.Generator
    truth: Crossing | None
    t_end_s: float
    uv_px: FloatArray | None = None   # (n, n_cameras, 2) detections rendered once (`with_detections`), or None

    def with_detections(self, uv_px: FloatArray) -> _Throw:
        """This throw with its detections given (rendered once for several estimators): the
        loop replays them instead of rendering."""
        return _Throw(self.p0_world, self.v0_world, self.spin_radps, self.rng_detections, self.truth, self.t_end_s,
                      np.asarray(uv_px, dtype=float))

    @classmethod
    def draw(cls, scenario: Scenario, seed: int, throw_index: int,
             release: tuple[FloatArray, FloatArray] | None) -> _Throw:
        """Throw `throw_index` of the seeded sequence (`sim.generate.throw_rngs`), or the given `release`."""
        rngs = throw_rngs(seed, throw_index + 1)[throw_index]
        if catch_table.has_table(scenario):
            return cls._draw_stroke(scenario, rngs, release)
        p0, v0 = scenario.throw.sample(rngs.release) if release is None else (np.asarray(release[0], float),
                                                                              np.asarray(release[1], float))
        spin = scenario.throw.sample_spin(rngs.release) if release is None else scenario.throw.spin_radps.copy()
        true_model = estim.BallisticModel(scenario.g, scenario.ball.drag_k_per_m,
                                          magnus_k=scenario.ball.magnus_k,
                                          spin_radps=tuple(float(c) for c in spin))  # type: ignore[arg-type]
        try:
            truth = crossing_of_state(true_model, 0.0, np.concatenate([p0, v0]), np.zeros((6, 6)),
                                      scenario.catch_plane)
        except GeometryError:  # the throw never reaches the plane
            truth = None
        t_end = (scenario.n_frames - 1) * scenario.frame_period_s
        if truth is not None:
            t_end = max(t_end, truth.t_s)
        return cls(p0, v0, spin, rngs.detections, truth, t_end + EXTRA_TIME_S)

    @classmethod
    def _draw_stroke(cls, scenario: Scenario, rngs: Any, release: tuple[FloatArray, FloatArray] | None) -> _Throw:
        """A table-tennis stroke (`sample_release`) and the world's crossing after the bounce; the
        loop ends at that crossing plus `EXTRA_TIME_S` (the last frame's time without one)."""
        if release is None:
            p0, v0, spin = scenario.throw.sample_release(rngs.release)
        else:
            p0, v0 = np.asarray(release[0], float), np.asarray(release[1], float)
            spin = np.asarray(scenario.throw.spin_radps, dtype=float).copy()
        truth, _ = catch_table.true_flight(scenario, p0, v0, spin)
        t_end = (scenario.n_frames - 1) * scenario.frame_period_s if truth is None else truth.t_s
        return cls(np.asarray(p0, float), np.asarray(v0, float), np.asarray(spin, float), rngs.detections, truth,
                   t_end + EXTRA_TIME_S)


class _CatchLoop:
    """The state of one closed-loop catch, advanced frame by frame (`run`; module docstring, steps 1-5).

    Per camera frame k: `detect` (step 1), `predict_and_plan` (steps 2-4: the estimator's
    update, its predicted crossing, the arm's re-plan), `record` (a `FrameRecord`); between
    frames the world steps the physics and calls `on_substep` at every physics step (step 5:
    latent commands falling due, the arm's reference, the ball's approach to the cup, the
    joint limits).
    """

    def __init__(self, scenario: Scenario, estimator: str, throw: _Throw, world: ThrowWorld, *, mode: str,
                 blind_after_frame: int | None, keep_images: bool, latency_s: float,
                 record_paths: bool = False) -> None:
        self.scenario, self.throw, self.world = scenario, throw, world
        self.mode, self.blind_after_frame, self.keep_images, self.latency_s = (mode, blind_after_frame, keep_images,
                                                                               latency_s)
        self.record_paths = record_paths
        self.rig = rig = scenario.rig
        sigma_est = max(scenario.noise.sigma_px, 0.1)
        spec = registry.parse(estimator)
        self.on_table = catch_table.has_table(scenario)
        if self.on_table:
            self.tracker = catch_table.make_table_tracker(scenario, estimator)
        else:
            self.tracker = spec.make_tracker(rig, sigma_px=sigma_est, g=scenario.g,
                                             magnus_k=scenario.ball.magnus_k if spec.estimate_spin else None)
        # the thesis baseline is stereo only (no baseline error on other rigs) and has no bounce (none on a table)
        self.thesis = (registry.parse("thesis").make_tracker(rig, sigma_px=sigma_est, g=scenario.g)
                       if rig.n_cameras == 2 and not self.on_table else None)
        self.frames: list[FrameRecord] = []
        self.images: list[Any] = []
        self.closest_m, self.t_closest_s = math.inf, math.nan
        self.limit_excess = 0.0
        if self.on_table:
            T_world_base, q_ready = catch_table.arm_stand(scenario)
            self.arm = CatchingArm(world.client, T_world_base, q_ready_rad=q_ready)
            self.obstacles = tuple(b for b in (world.table_id, world.net_id) if b >= 0)  # type: ignore[attr-defined]
        else:
            self.arm = CatchingArm(world.client)
            self.obstacles = ()
        self.touched_table = False
        self.pending: list[tuple[float, FloatArray, FloatArray]] = []  # latent commands: (t due, q, target)
        self.applied: list[FloatArray] = []  # targets of the latent commands sent so far
        self.state = world.release(throw.p0_world, throw.v0_world, scenario.frame_period_s,
                                   spin_radps=throw.spin_radps)
        self.target = self.arm.capture_point_world()[0]
        self.reachable = True
        self.last_ik_reason = ""

    def run(self) -> None:
        """Every frame until `t_end_s` (and the ball has landed once the camera frames are over)."""
        n_frames, k = self.scenario.n_frames, 0
        while True:
            t_k = k * self.scenario.frame_period_s
            uv = self.detect(k, t_k)
            pred, cov, err, thesis_err = self.predict_and_plan(k, t_k, uv)
            self.record(k, t_k, uv, pred, cov, err, thesis_err)
            if t_k >= self.throw.t_end_s or (not self.state.in_flight and k >= n_frames):
                break
            self.state = self.world.advance_frame(on_substep=self.on_substep)
            k += 1

    def on_substep(self, t_s: float) -> None:
        """One physics step at `t_s` [s]: due commands, the arm's reference, closest approach, joint limits."""
        arm = self.arm
        while self.pending and self.pending[0][0] <= t_s + 1e-9:  # a latent command falls due
            _, q_due, target_due = self.pending.pop(0)
            arm.command(q_due)
            self.applied.append(target_due)
        arm.advance(self.world.dt_physics_s)  # the reference for the next physics step
        ball = self.world.client.getBasePositionAndOrientation(self.world.ball_id)[0]  # type: ignore[union-attr]
        cap, _ = arm.capture_point_world()
        d = float(np.linalg.norm(np.asarray(ball) - cap))
        if d < self.closest_m:
            self.closest_m, self.t_closest_s = d, t_s
        if self.obstacles and not self.touched_table:
            c = self.world.client
            self.touched_table = any(c.getContactPoints(arm.body_id, b) for b in self.obstacles)  # type: ignore[union-attr]
        chk = arm.check_limits()
        self.limit_excess = max(self.limit_excess, float(chk.position_excess_rad.max()),
                                float(chk.velocity_excess_radps.max()))

    def detect(self, k: int, t_k: float) -> FloatArray:
        """Frame k's detections (n_cameras, 2) [px], NaN where missed (or blind, or the ball has landed)."""
        scenario, world = self.scenario, self.world
        seen = k < scenario.n_frames and (self.blind_after_frame is None or k < self.blind_after_frame)
        uv = np.full((self.rig.n_cameras, 2), np.nan)
        if seen and self.state.in_flight:
            if self.throw.uv_px is not None:  # rendered once, replayed
                if k < len(self.throw.uv_px):
                    uv = self.throw.uv_px[k].copy()
            elif self.mode == "render":
                imgs = world.render_frame()
                if self.keep_images:
                    self.images.append(imgs)
                uv = track_from_images(imgs[None], np.array([t_k]), scenario.ball.rgb,
                                       mode=scenario.render.detection).uv_px[0]
            else:
                noise = scenario.noise
                uv = analytic_track(self.rig, self.state.p_world[None], np.array([t_k]), self.throw.rng_detections,
                                    sigma_px=noise.sigma_px, dropout_probability=noise.dropout_probability,
                                    outlier_probability=noise.outlier_probability).uv_px[0]
        elif self.keep_images and self.mode == "render" and self.throw.uv_px is None and k < scenario.n_frames:
            self.images.append(world.render_frame())
        return uv

    def predict_and_plan(self, k: int, t_k: float, uv: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
        """Update the estimators with frame k, predict the crossing and re-plan the arm.

        Returns the predicted crossing (3,) [m] and its covariance (3, 3) [m^2], its error and the
        thesis baseline's [m] (NaN where there is none).
        """
        pred, cov = np.full(3, np.nan), np.full((3, 3), np.nan)
        err = thesis_err = math.nan
        self.path: dict[str, FloatArray] = {}
        if k < self.scenario.n_frames:
            plane, truth = self.scenario.catch_plane, self.throw.truth
            est = self.tracker.update(t_k, uv)
            th = self.thesis.update(t_k, uv) if self.thesis is not None else None
            if th is not None and truth is not None:
                thesis_err = crossing_error_m(predict(th, plane).crossing, truth)  # NaN: its path misses the plane
            if est is not None:
                c = predict(est, plane).crossing  # None: the predicted path misses the plane
                if c is not None:
                    pred, cov = c.p_world, c.cov_p
                    err = crossing_error_m(c, truth)
                if self.record_paths:
                    self.path = _predicted_path(est, t_k, c)
                if c is not None and c.t_s > t_k:
                    # re-plan only while the crossing is ahead: once the ball is
                    # (predicted to be) at the plane the arm holds its pose
                    self.replan(c, t_k)
        if self.applied:
            self.target = self.applied[-1]
        return pred, cov, err, thesis_err

    def replan(self, c: Crossing, t_k: float) -> None:
        """Inverse kinematics to the predicted crossing `c`, the cup facing the ball; command it now, or at
        ``t_k + latency_s``; an unreachable crossing keeps the last target."""
        approach = -c.v_world / np.linalg.norm(c.v_world)
        ik = self.arm.inverse_kinematics(c.p_world, approach)
        self.reachable = ik.reachable
        if ik.reachable and self.latency_s > 0:
            self.pending.append((t_k + self.latency_s, ik.q_rad, c.p_world.copy()))
        elif ik.reachable:
            self.arm.command(ik.q_rad)
            self.target = c.p_world.copy()
        else:
            self.last_ik_reason = ik.reason

    def record(self, k: int, t_k: float, uv: FloatArray, pred: FloatArray, cov: FloatArray, err: float,
               thesis_err: float) -> None:
        """Keep frame k's `FrameRecord` (with the arm and the true ball as they are now)."""
        cap = self.arm.capture_point_world()[0]
        target = self.target
        self.frames.append(FrameRecord(
            frame=k, t_s=t_k, uv_px=uv, predicted_crossing=np.asarray(pred, float),
            predicted_cov=np.asarray(cov, float), crossing_error_m=err, thesis_error_m=thesis_err,
            reachable=self.reachable, target_world=np.asarray(target, float).copy(), capture_world=cap,
            arm_to_target_m=float(np.linalg.norm(cap - target)), ball_world=np.asarray(self.state.p_world, float),
            link_world=_links_world(self.arm), **self.path))


def _predicted_path(est: Any, t_k: float, c: Crossing | None) -> dict[str, FloatArray]:
    """The estimate's path from `t_k` to its predicted crossing `c` (or 0.5 s on without one):
    `FrameRecord` fields path_t_s, path_world, path_cov, and its first bounce's bounce_world,
    bounce_cov when it has one."""
    t_end = c.t_s if c is not None and c.t_s > t_k else t_k + 0.5
    t = np.linspace(t_k, t_end, PATH_POINTS)
    p, cov = np.full((PATH_POINTS, 3), np.nan), np.full((PATH_POINTS, 3, 3), np.nan)
    for i, ti in enumerate(t):
        try:
            x, P = est.state_at(float(ti))
        except (GeometryError, InvalidInputError, np.linalg.LinAlgError):
            continue
        p[i], cov[i] = x[:3], P[:3, :3]
    out = {"path_t_s": t, "path_world": p, "path_cov": cov}
    bounces = est.bounces
    if bounces:
        out["bounce_world"] = np.asarray(bounces[0].p_world, float)
        out["bounce_cov"] = np.asarray(bounces[0].cov_p, float)
    return out


def _outcome(loop: _CatchLoop, radius_m: float, blind_after_frame: int | None) -> tuple[str, bool, tuple[str, ...]]:
    """The verdict of a finished loop (module docstring): outcome, caught, flags."""
    frames = loop.frames
    flags: list[str] = []
    caught = loop.closest_m <= radius_m
    have_estimate = any(np.isfinite(f.predicted_crossing).all() for f in frames)
    # what the arm could do until the ball arrived (after it, the ball is in or beside the cup)
    truth = loop.throw.truth
    before = [f for f in frames if truth is None or f.t_s <= truth.t_s] or frames
    if caught:
        outcome = "caught"
    elif not have_estimate:
        outcome = "lost"
    elif not before[-1].reachable or not any(f.reachable and np.isfinite(f.predicted_crossing).all() for f in before):
        outcome = "unreachable"
        flags.append(f"ik: {loop.last_ik_reason}" if loop.last_ik_reason else "ik: unreachable")
    else:
        outcome = "missed"
    if blind_after_frame is not None:
        flags.append(f"cameras blind from frame {blind_after_frame}")
    if loop.touched_table:
        flags.append("the arm touched the table or the net")
    return outcome, caught, tuple(flags)


def run_catch(
    scenario: Scenario,
    estimator: str | None = None,
    *,
    seed: int = 0,
    throw_index: int = 0,
    mode: str = "render",
    capture_radius_m: float | None = None,
    blind_after_frame: int | None = None,
    release: tuple[FloatArray, FloatArray] | None = None,
    keep_images: bool = False,
    latency_s: float = 0.0,
    record_paths: bool = False,
    detections_px: FloatArray | None = None,
) -> CatchResult:
    """Simulate one throw of `scenario` and the arm trying to catch it.

    Parameters
    ----------
    scenario : Scenario
    estimator : str, optional
        Estimator name (`catch_estimators`: every registered name); default `best_estimator`.
    seed, throw_index : int
        Throw `throw_index` of the seeded sequence (as `estim dataset make`).
    mode : {"render", "analytic"}
        Detections from rendered images or from projection with the scenario's noise.
    capture_radius_m : float, optional
        The catch criterion's radius [m]; default: cup inner radius minus ball radius.
    blind_after_frame : int, optional
        The cameras see nothing from this frame on (an occlusion test).
    release : (p0, v0), optional
        Override the release state (e.g. an unreachable throw).
    latency_s : float
        Processing latency [s]: the joints planned from frame k's prediction are
        commanded at t_k + latency_s (at the first physics step from then on), not at t_k.
    record_paths : bool
        Keep each frame's predicted path and bounce in its `FrameRecord` (for a recording).
    detections_px : array (n, n_cameras, 2), optional
        The throw's detections [px] at frames 0 .. n-1, already rendered (once, for several
        estimators: `sim.catch_runs`); replayed instead of rendering (mode "render" only).
    """
    t_wall = time.perf_counter()
    name = estimator or best_estimator(scenario)
    if mode not in ("render", "analytic"):
        raise InvalidInputError(f"mode must be 'render' or 'analytic', got {mode!r}")
    if capture_radius_m is None:
        capture_radius_m = ArmParameters().cup_inner_radius_m - scenario.ball.radius_m
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise InvalidInputError(f"latency_s must be finite and >= 0, got {latency_s!r}")
    if not (math.isfinite(capture_radius_m) and capture_radius_m > 0):
        raise InvalidInputError(f"capture_radius_m must be > 0 (is the ball larger than the cup?), "
                                f"got {capture_radius_m!r}")
    if name not in catch_estimators(scenario):
        catch_table.check_table_estimator(scenario, name)  # the clearer error on a table
        raise InvalidInputError(f"estimator must be one of {', '.join(catch_estimators(scenario))}, got {name!r}")
    if detections_px is not None and mode != "render":
        raise InvalidInputError("detections_px are rendered detections: give them with mode='render' only")
    throw = _Throw.draw(scenario, int(seed), int(throw_index), release)
    if detections_px is not None:
        throw = throw.with_detections(detections_px)
    render = mode == "render" and detections_px is None
    if catch_table.has_table(scenario):
        world: ThrowWorld = catch_table.make_table_world(scenario, render)
    else:
        world = ThrowWorld(scenario.ball, scenario.rig if render else None, g=scenario.g,
                           lighting=scenario.render.lighting)
    with world:
        loop = _CatchLoop(scenario, name, throw, world, mode=mode, blind_after_frame=blind_after_frame,
                          keep_images=keep_images, latency_s=latency_s, record_paths=record_paths)
        loop.run()
    radius = float(capture_radius_m)
    outcome, caught, flags = _outcome(loop, radius, blind_after_frame)
    frames, truth = loop.frames, throw.truth
    first = next((f.frame for f in frames if np.isfinite(f.crossing_error_m) and f.crossing_error_m <= radius), None)
    return CatchResult(
        estimator=name, seed=int(seed), throw_index=int(throw_index), outcome=outcome, caught=caught,
        closest_approach_m=float(loop.closest_m), t_closest_s=float(loop.t_closest_s), capture_radius_m=radius,
        true_crossing=np.full(3, np.nan) if truth is None else truth.p_world,
        t_true_crossing_s=math.nan if truth is None else truth.t_s, first_frame_within_radius=first,
        frames=tuple(frames), max_joint_limit_excess=float(loop.limit_excess),
        flight_time_s=math.nan if truth is None else truth.t_s, wall_time_s=time.perf_counter() - t_wall,
        flags=flags, images=np.array(loop.images) if loop.images else None)


def render_detections_once(scenario: Scenario, seed: int, throw_index: int) -> FloatArray:
    """Throw `throw_index` rendered once, in a world without the arm, up to the loop's end
    (`_Throw.t_end_s`), and the ball detected in the frames: uv_px (n, n_cameras, 2) [px],
    NaN where missed or after the ball has landed.

    For several estimators on the same images (`run_catch(detections_px=...)`, `sim.catch_runs`
    with ``render_once``): the images do not show the arm, so the cup cannot hide the ball.
    """
    from sim.generate import make_world

    throw = _Throw.draw(scenario, int(seed), int(throw_index), None)
    n = max(1, min(scenario.n_frames, math.floor(throw.t_end_s / scenario.frame_period_s) + 1))
    kwargs = {"plane": scenario.catch_plane} if catch_table.has_table(scenario) else {}
    with make_world(scenario, render=True) as world:
        flight = world.throw(throw.p0_world, throw.v0_world, scenario.frame_period_s, n, render=True,
                             spin_radps=throw.spin_radps, **kwargs)
    uv = np.array(track_from_images(flight.images, flight.t_s, scenario.ball.rgb,
                                    mode=scenario.render.detection).uv_px, dtype=float)
    uv[~np.asarray(flight.in_flight, bool)] = np.nan
    return uv


# ---------------------------------------------------------------------- reporting (the recording: sim.catch_recording)
def _in_plane_axes(normal: FloatArray) -> tuple[int, int]:
    """The two world axes (indices) most nearly in a plane of this normal, in order."""
    i, j = sorted(np.argsort(np.abs(np.asarray(normal, float)))[:2])
    return int(i), int(j)


def frame_table(result: CatchResult, plane: Any = None) -> str:
    """The per-frame table `estim catch` prints; the crossings in the two world coordinates along
    the catch `plane` (an `estim.Plane`; default x = const: (y, z))."""
    i, j = (1, 2) if plane is None else _in_plane_axes(plane.normal)
    axes = f"({'xyz'[i]}, {'xyz'[j]})"
    lines = [f"{'frame':>5} {'t [s]':>6} {'seen':>5}  {f'predicted crossing {axes} [m]':>30} {'error':>9} "
             f"{'sigma':>8} {'thesis':>9} {'arm->target':>12}"]
    for f in result.frames:
        if not np.isfinite(f.uv_px).any() and not np.isfinite(f.predicted_crossing).all() and f.frame > 0:
            continue  # after the last camera frame
        seen = "".join(chr(ord("a") + i) if np.isfinite(f.uv_px[i]).all() else "-" for i in range(len(f.uv_px)))
        if np.isfinite(f.predicted_crossing).all():
            pc = f"({f.predicted_crossing[i]:+.4f}, {f.predicted_crossing[j]:+.4f})"
            sig = f"{1e3 * math.sqrt(max(np.trace(f.predicted_cov), 0.0)):6.2f}mm"
        else:
            pc, sig = "-", "-"
        err = f"{1e3 * f.crossing_error_m:7.2f}mm" if np.isfinite(f.crossing_error_m) else "-"
        th = f"{1e3 * f.thesis_error_m:7.2f}mm" if np.isfinite(f.thesis_error_m) else "-"
        reach = "" if f.reachable else " (unreachable)"
        if result.caught and f.t_s > result.t_closest_s:
            reach += " (ball in the cup: no longer ballistic)"
        lines.append(f"{f.frame:>5} {f.t_s:6.3f} {seen:>5}  {pc:>30} {err:>9} {sig:>8} {th:>9} "
                     f"{1e3 * f.arm_to_target_m:10.1f}mm{reach}")
    verdict = "CAUGHT" if result.caught else result.outcome.upper()
    lines.append(f"{verdict}: closest approach {1e3 * result.closest_approach_m:.1f} mm at t = {result.t_closest_s:.3f} s "
                 f"(capture radius {1e3 * result.capture_radius_m:.0f} mm); true crossing "
                 f"{axes} = ({result.true_crossing[i]:+.4f}, {result.true_crossing[j]:+.4f}) m at {result.t_true_crossing_s:.3f} s; "
                 f"first frame with the prediction inside the radius: {result.first_frame_within_radius}; "
                 f"wall time {result.wall_time_s:.2f} s = {result.wall_time_s / result.flight_time_s:.1f} x the flight"
                 + (f"; flags: {', '.join(result.flags)}" if result.flags else ""))
    return "\n".join(lines)
