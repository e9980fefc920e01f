"""The pybullet throw world: a ball in flight over a ground plane, seen by cameras.

One `ThrowWorld` owns one pybullet physics client (DIRECT mode, no GUI, no
global pybullet state), so several worlds can live side by side. The client is
public (`world.client`) so that later additions (a robot arm) load into the
same world.

Integration (docs/libraries.md)
-------------------------------
Bullet integrates semi-implicit (symplectic) Euler, ``v += a dt; p += v dt``.
Started with the true release velocity this shifts a parabola by
``g dt t / 2`` (12 mm at 0.6 s for 240 Hz). We start it instead with the
*staggered* velocity of the leapfrog scheme, ``w_0 = v(0) - a(0) dt / 2``:
Bullet then stores ``w_n = v(t_n - dt/2)`` and its update *is* the kick-drift
leapfrog, which is exact for constant acceleration (gravity alone: errors are
at the 1e-14 m level whatever dt) and second-order accurate with drag. The
drag force depends on the velocity at the step's start, ``v(t_n)``, which
Bullet does not hold; it is extrapolated as ``v_n ~ w_n + a_{n-1} dt / 2``
(an O(dt^2) error, like the scheme itself). The velocity reported at a frame is
``w_n + a_n dt / 2``. On top of that every camera frame is split into
``substeps`` physics steps (at least `min_physics_hz`), so the drag error stays
orders of magnitude below the 0.1 mm budget (the tests check it against
scipy's ``solve_ivp`` at rtol 1e-10).

Spin (Magnus force)
-------------------
A ball spinning at omega [rad/s] (world frame, constant over the flight: the
spin decays over seconds, a flight lasts < 1 s) feels the Magnus force
``F_M = m k_M (omega x v)`` with the dimensionless ball constant k_M
(`BallSpec.magnus_k`; the model of `estim.BallisticModel`, docs/sources.md).
It is applied like the drag, with `applyExternalForce` before every physics
step at the extrapolated velocity ``v_n``; the ball's own rotation in Bullet is
left at zero (a smooth sphere in free flight: the rotation changes nothing but
this force, which Bullet does not model).

Ground contact
--------------
The flight ends at the first physics step after which the ball's lowest point
is at or below the ground (z <= radius). `Flight.t_ground_s` records that
step's time; every later frame has NaN position and velocity (the ballistic
ground truth no longer exists) and is rendered without the ball (it is moved
beyond the cameras' far plane), so detections there are NaN too.

One idea, so one module despite its length: the pybullet throw world.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient

from estim import Camera, Rig
from estim.errors import InvalidInputError
from estim.typing import ArrayLike, BoolArray, FloatArray, NDArray
from estim.validation import as_float_array, as_positive
from sim.render import CameraView, Lighting, render

_UNIT_QUATERNION = (0.0, 0.0, 0.0, 1.0)
# Where a ball that has landed is parked: far beyond any camera's far plane.
_PARKED_WORLD = (0.0, 0.0, -1.0e4)
_GROUND_HALF_EXTENT_M = 50.0
_GROUND_THICKNESS_M = 0.01
_GROUND_RGBA = (0.5, 0.5, 0.5, 1.0)  # grey: renders (127, 127, 127) in flat light


def check_rgb(rgb: object, name: str) -> tuple[int, int, int]:
    """Three integers in 0..255."""
    try:
        values = tuple(rgb)  # type: ignore[call-overload]
    except TypeError:
        raise InvalidInputError(f"{name} must be three integers in 0..255, got {rgb!r}") from None
    if len(values) != 3 or not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) for c in values):
        raise InvalidInputError(f"{name} must be three integers in 0..255, got {rgb!r}")
    if not all(0 <= int(c) <= 255 for c in values):
        raise InvalidInputError(f"{name} must be three integers in 0..255, got {rgb!r}")
    return (int(values[0]), int(values[1]), int(values[2]))


def substeps_per_frame(min_physics_hz: float, frame_period_s: float) -> int:
    """Physics steps per frame of `frame_period_s` [s] for a world stepping at `min_physics_hz` at
    least: the one rule of every world and of the metadata that records it."""
    period = as_positive(frame_period_s, "frame_period_s")
    return max(1, math.ceil(min_physics_hz * period - 1e-9))


@dataclass(frozen=True)
class BallSpec:
    """A ball: size, mass, colour, quadratic air drag and the Magnus constant.

    Parameters
    ----------
    diameter_m : float
        Diameter [m], > 0.
    mass_kg : float
        Mass [kg], > 0.
    rgb : (int, int, int)
        Surface colour, 0..255 per channel. The thesis ball is (0, 127, 0).
    drag_coefficient : float
        Drag coefficient Cd [-], >= 0; 0 means no drag (the thesis).
    air_density_kgpm3 : float
        Air density rho [kg/m^3], > 0.
    magnus_k : float
        Magnus constant k_M [-], >= 0: a ball spinning at omega [rad/s] feels the
        acceleration ``k_M (omega x v)``, i.e. ``F_M = m k_M (omega x v)``; 0 means
        spin has no effect. About 1.2e-3 for a tennis ball
        (``datasets/scenarios/tennis_topspin.toml`` derives it).
    """

    diameter_m: float
    mass_kg: float
    rgb: tuple[int, int, int] = (0, 127, 0)
    drag_coefficient: float = 0.0
    air_density_kgpm3: float = 1.2
    magnus_k: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "diameter_m", as_positive(self.diameter_m, "BallSpec.diameter_m"))
        object.__setattr__(self, "mass_kg", as_positive(self.mass_kg, "BallSpec.mass_kg"))
        object.__setattr__(self, "rgb", check_rgb(self.rgb, "BallSpec.rgb"))
        object.__setattr__(self, "air_density_kgpm3", as_positive(self.air_density_kgpm3, "BallSpec.air_density_kgpm3"))
        cd = float(self.drag_coefficient)
        if not math.isfinite(cd) or cd < 0.0:
            raise InvalidInputError(f"BallSpec.drag_coefficient must be finite and >= 0, got {self.drag_coefficient!r}")
        object.__setattr__(self, "drag_coefficient", cd)
        km = float(self.magnus_k)
        if not math.isfinite(km) or km < 0.0:
            raise InvalidInputError(f"BallSpec.magnus_k must be finite and >= 0, got {self.magnus_k!r}")
        object.__setattr__(self, "magnus_k", km)

    @classmethod
    def lund2002(cls) -> BallSpec:
        """The thesis ball: 6 cm, pure green (0, 127, 0), no drag (docs/sources.md, Lund 2002).

        The thesis gives no mass; 57 g is used, and without drag it does not matter.
        """
        return cls(diameter_m=0.06, mass_kg=0.057, rgb=(0, 127, 0), drag_coefficient=0.0)

    @classmethod
    def tennis(cls) -> BallSpec:
        """A tennis ball: 6.7 cm, 57 g, optic yellow, Cd 0.55 in air of 1.2 kg/m^3 (the tennis scenario)."""
        return cls(diameter_m=0.067, mass_kg=0.057, rgb=(204, 255, 0), drag_coefficient=0.55, air_density_kgpm3=1.2)

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m

    @property
    def area_m2(self) -> float:
        """Cross-section A = pi r^2 [m^2]."""
        return math.pi * self.radius_m**2

    @property
    def drag_k_per_m(self) -> float:
        """k = rho Cd A / (2 m) [1/m]: the drag acceleration is -k |v| v."""
        return self.air_density_kgpm3 * self.drag_coefficient * self.area_m2 / (2.0 * self.mass_kg)

    def drag_force_n(self, v_world: FloatArray) -> FloatArray:
        """Quadratic drag F = -1/2 rho Cd A |v| v [N] for a velocity (3,) [m/s] in world."""
        return -0.5 * self.air_density_kgpm3 * self.drag_coefficient * self.area_m2 * np.linalg.norm(v_world) * v_world

    def magnus_force_n(self, spin_radps: FloatArray, v_world: FloatArray) -> FloatArray:
        """Magnus force F_M = m k_M (omega x v) [N] for a spin omega (3,) [rad/s] and velocity (3,) [m/s] in world."""
        return self.mass_kg * self.magnus_k * np.cross(spin_radps, v_world)


@dataclass(frozen=True, eq=False)
class BallState:
    """The ball at one camera frame of a throw stepped with `ThrowWorld.advance_frame`.

    `p_world` [m] and `v_world` [m/s] are NaN once the ball has reached the ground.
    """

    frame: int
    t_s: float
    p_world: FloatArray
    v_world: FloatArray
    in_flight: bool


@dataclass(frozen=True, eq=False)
class Flight:
    """One simulated throw sampled at the camera frames.

    Attributes
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release.
    p_world : array, shape (N, 3)
        Ball centre in world [m]; NaN for frames after the ball reached the ground.
    v_world : array, shape (N, 3)
        Ball velocity in world [m/s]; NaN after the ground, as `p_world`.
    in_flight : array of bool, shape (N,)
        True for frames before the ball reached the ground.
    t_ground_s : float
        Time [s] of the first physics step that ended with the ball on or in the
        ground (z <= radius); NaN if it stayed in the air over the frames simulated.
    images : array of uint8, shape (N, n_cameras, H, W, 3), or None
        Rendered RGB images, camera order as given to the world; None when not rendered.
    substeps : int
        Physics steps per camera frame.
    dt_physics_s : float
        Physics step [s] = frame period / substeps.
    """

    t_s: FloatArray
    p_world: FloatArray
    v_world: FloatArray
    in_flight: BoolArray
    t_ground_s: float
    images: NDArray[np.uint8] | None
    substeps: int
    dt_physics_s: float

    def __post_init__(self) -> None:
        for name in ("t_s", "p_world", "v_world", "in_flight", "images"):
            value = getattr(self, name)
            if value is not None:
                value.setflags(write=False)

    @property
    def hit_ground(self) -> bool:
        return bool(math.isfinite(self.t_ground_s))

    def __len__(self) -> int:
        return self.t_s.shape[0]


def _camera_views(
    cameras: Rig | Camera | CameraView | Sequence[Camera | CameraView] | None, near_m: float, far_m: float
) -> tuple[CameraView, ...]:
    """One `CameraView` per camera (Cameras get the default rendering set-up)."""
    if cameras is None:
        return ()
    if isinstance(cameras, Rig):
        items: tuple[object, ...] = cameras.cameras
    elif isinstance(cameras, (Camera, CameraView)):
        items = (cameras,)
    else:
        items = tuple(cameras)
    views = []
    for i, item in enumerate(items):
        if isinstance(item, Camera):
            views.append(CameraView.for_camera(item, near_m=near_m, far_m=far_m))
        elif isinstance(item, CameraView):
            views.append(item)
        else:
            raise InvalidInputError(f"cameras[{i}] must be an estim.Camera or a sim.render.CameraView, "
                                    f"got {type(item).__name__}")
    if len({v.camera.size_px for v in views}) > 1:
        raise InvalidInputError(f"cameras must share one image size to stack their images, "
                                f"got {[v.camera.size_px for v in views]}")
    return tuple(views)


class ThrowWorld:
    """A pybullet world for throws: ground plane, one ball, gravity, optional drag and spin, cameras.

    Parameters
    ----------
    ball : BallSpec
        The ball to throw (a scenario's `ball` is one).
    cameras : Rig (StereoRig), Camera, CameraView or a sequence of Camera / CameraView, optional
        Cameras that render each frame (all of one image size). Pass a
        `sim.render.CameraView` to choose how a distorted camera is rendered.
    g : float
        Gravity magnitude [m/s^2]; gravity is (0, 0, -g) in world.
    min_physics_hz : float
        Lowest physics rate [Hz]; each frame gets ``ceil(min_physics_hz * period)``
        substeps.
    lighting : Lighting or "flat" | "lit"
        How the cameras render (see `sim.render.Lighting`).
    near_m, far_m : float
        Clipping planes [m] for the cameras given as `Camera`.

    Use it as a context manager (or call `close`) to free the physics client.
    """

    def __init__(
        self,
        ball: BallSpec | object,
        cameras: Rig | Camera | CameraView | Sequence[Camera | CameraView] | None = None,
        *,
        g: float = 9.82,
        min_physics_hz: float = 1000.0,
        lighting: Lighting | str = "flat",
        near_m: float = 0.01,
        far_m: float = 100.0,
    ) -> None:
        if not isinstance(ball, BallSpec):
            raise InvalidInputError(f"ball must be a sim.world.BallSpec, got {type(ball).__name__}")
        self.ball = ball
        self.g = as_positive(g, "g")
        self.min_physics_hz = as_positive(min_physics_hz, "min_physics_hz")
        self.lighting = Lighting.named(lighting) if isinstance(lighting, str) else lighting
        self.views = _camera_views(cameras, near_m, far_m)
        self.cameras = tuple(view.camera for view in self.views)
        with c_output_silenced():
            self.client: BulletClient | None = BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setGravity(0.0, 0.0, -self.g)
        self.ground_id = self._add_ground()
        self.ball_id = self._add_ball()
        self._spin = np.zeros(3)
        self._spinning = False

    # ------------------------------------------------------------------ set-up
    def _add_ground(self) -> int:
        """A collision plane at z = 0 with a thin grey box as its visual (top face at z = 0)."""
        c = self._client()
        col = c.createCollisionShape(pybullet.GEOM_PLANE)
        half = (_GROUND_HALF_EXTENT_M, _GROUND_HALF_EXTENT_M, 0.5 * _GROUND_THICKNESS_M)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=_GROUND_RGBA,
                                  visualFramePosition=(0.0, 0.0, -0.5 * _GROUND_THICKNESS_M))
        return c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis)

    def _add_ball(self) -> int:
        c = self._client()
        r = self.ball.radius_m
        col = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=r)
        # The colour reaches TinyRenderer as float and comes back as exactly
        # these bytes in flat light (checked by the tests).
        rgba = [ch / 255.0 for ch in self.ball.rgb] + [1.0]
        vis = c.createVisualShape(pybullet.GEOM_SPHERE, radius=r, rgbaColor=rgba)
        body = c.createMultiBody(baseMass=self.ball.mass_kg, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=_PARKED_WORLD)
        # Bullet's default damping (0.04) is a speed-dependent velocity loss: off.
        c.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0)
        return body

    def _client(self) -> BulletClient:
        if self.client is None:
            raise InvalidInputError("this ThrowWorld is closed")
        return self.client

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Disconnect the physics client (idempotent). A world that is never
        closed is disconnected when the BulletClient is garbage-collected."""
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> ThrowWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ physics
    def substeps_for(self, frame_period_s: float) -> int:
        """Physics steps per frame of `frame_period_s` [s]: at least `min_physics_hz`."""
        return substeps_per_frame(self.min_physics_hz, frame_period_s)

    def _air_force_n(self, v_world: FloatArray) -> FloatArray:
        """Drag plus Magnus force [N] at velocity `v_world` [m/s] (zero in still air without spin)."""
        force = self.ball.drag_force_n(v_world) if self.ball.drag_coefficient > 0.0 else np.zeros(3)
        if self._spinning:
            force = force + self.ball.magnus_force_n(self._spin, v_world)
        return force

    def _acceleration(self, v_world: FloatArray) -> FloatArray:
        """Gravity plus drag and Magnus acceleration [m/s^2] at velocity `v_world` [m/s]."""
        return np.array([0.0, 0.0, -self.g]) + self._air_force_n(v_world) / self.ball.mass_kg

    def throw(
        self,
        p0_world: ArrayLike,
        v0_world: ArrayLike,
        frame_period_s: float,
        n_frames: int,
        *,
        render: bool = True,
        spin_radps: ArrayLike | None = None,
    ) -> Flight:
        """Release the ball at t = 0 and sample it at frames t_k = k * `frame_period_s`.

        Parameters
        ----------
        p0_world : array, shape (3,)
            Ball centre at release [m], above the ground (z > radius).
        v0_world : array, shape (3,)
            Release velocity [m/s] in world.
        frame_period_s : float
            Camera frame period [s] (0.03 in the thesis).
        n_frames : int
            Number of frames, the first at release (t = 0).
        render : bool
            Render every frame with the world's cameras (ignored without cameras).
        spin_radps : array, shape (3,), optional
            The ball's spin omega [rad/s] in world, constant over the flight (the
            Magnus force ``m k_M (omega x v)``, module docstring); None: no spin.

        Returns
        -------
        Flight
            Ground truth (the simulated state) and images at the frame times.
        """
        if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
            raise InvalidInputError(f"n_frames must be a positive integer, got {n_frames!r}")
        state = self.release(p0_world, v0_world, frame_period_s, spin_radps=spin_radps)
        n = int(n_frames)
        p_out = np.full((n, 3), np.nan)
        v_out = np.full((n, 3), np.nan)
        images = self._empty_images(n) if render and self.cameras else None
        p_out[0], v_out[0] = state.p_world, state.v_world
        for k in range(n):
            if k > 0:
                state = self.advance_frame()
                p_out[k], v_out[k] = state.p_world, state.v_world
            if images is not None:
                images[k] = self.render_frame()
        t_s = np.arange(n) * float(frame_period_s)
        return Flight(t_s=t_s, p_world=p_out, v_world=v_out, in_flight=np.isfinite(p_out[:, 0]),
                      t_ground_s=self._t_ground, images=images, substeps=self._substeps, dt_physics_s=self._dt)

    # ------------------------------------------------------------------ frame-by-frame stepping
    def release(self, p0_world: ArrayLike, v0_world: ArrayLike, frame_period_s: float, *,
                spin_radps: ArrayLike | None = None) -> BallState:
        """Put the ball at its release state (t = 0) for `advance_frame` to step it frame by frame.

        `throw` is release + advance_frame; closed loops (a robot acting between
        frames, `sim.catch`) call the two themselves. `spin_radps` (3,) [rad/s] in
        world is the ball's spin over this flight (None: none), as in `throw`.
        """
        p0 = as_float_array(p0_world, "p0_world", (3,))
        v0 = as_float_array(v0_world, "v0_world", (3,))
        spin = np.zeros(3) if spin_radps is None else as_float_array(spin_radps, "spin_radps", (3,))
        if p0[2] <= self.ball.radius_m:
            raise InvalidInputError(f"p0_world must be above the ground (z > radius {self.ball.radius_m} m), "
                                    f"got z = {p0[2]}")
        self._substeps = self.substeps_for(frame_period_s)
        self._dt = frame_period_s / self._substeps
        self._frame = 0
        self._t_ground = math.nan
        self._spin = spin
        self._spinning = bool(self.ball.magnus_k > 0.0 and spin.any())
        c = self._client()
        c.setPhysicsEngineParameter(fixedTimeStep=self._dt, numSubSteps=0)
        # Leapfrog start: Bullet holds the staggered velocity w_0 = v(0) - a(0) dt/2.
        self._a_prev = self._acceleration(v0)
        c.resetBasePositionAndOrientation(self.ball_id, p0.tolist(), _UNIT_QUATERNION)
        c.resetBaseVelocity(self.ball_id, (v0 - 0.5 * self._dt * self._a_prev).tolist(), [0.0, 0.0, 0.0])
        return BallState(0, 0.0, p0.copy(), v0.copy(), True)

    def advance_frame(self, on_substep: Callable[[float], None] | None = None) -> BallState:
        """Step the physics by one camera frame and return the ball's state at the new frame.

        Parameters
        ----------
        on_substep : callable(t_s), optional
            Called after every physics step with its time [s] (e.g. to watch the
            ball and a robot's cup between frames).

        After the ball reached the ground the state is NaN and `in_flight` False
        (the module docstring); everything else in the world keeps moving.
        """
        if not hasattr(self, "_dt"):
            raise InvalidInputError("call release(p0_world, v0_world, frame_period_s) before advance_frame()")
        c = self._client()
        self._frame += 1
        if math.isnan(self._t_ground):
            landed_at, self._a_prev = self._step_frame(self._substeps, self._dt, self._a_prev, on_substep)
            if landed_at is None:
                p, v = self._sampled_state(self._dt, self._a_prev)
                return BallState(self._frame, self._frame * self._substeps * self._dt, p, v, True)
            self._t_ground = ((self._frame - 1) * self._substeps + landed_at) * self._dt
            c.resetBasePositionAndOrientation(self.ball_id, _PARKED_WORLD, _UNIT_QUATERNION)
            c.resetBaseVelocity(self.ball_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        else:
            for i in range(1, self._substeps + 1):  # the rest of the world (a robot) keeps moving
                c.stepSimulation()
                if on_substep is not None:
                    on_substep(((self._frame - 1) * self._substeps + i) * self._dt)
        nan = np.full(3, np.nan)
        return BallState(self._frame, self._frame * self._substeps * self._dt, nan, nan.copy(), False)

    @property
    def dt_physics_s(self) -> float:
        """The physics step of the current throw [s] (set by `release`)."""
        if not hasattr(self, "_dt"):
            raise InvalidInputError("call release(...) first: the physics step depends on the frame period")
        return self._dt

    @property
    def t_ground_s(self) -> float:
        """When the current throw's ball reached the ground [s] (NaN while it flies)."""
        return getattr(self, "_t_ground", math.nan)

    def _step_frame(self, substeps: int, dt: float, a_prev: FloatArray,
                    on_substep: Callable[[float], None] | None = None) -> tuple[int | None, FloatArray]:
        """Advance one frame; return (1-based substep that reached the ground or None, last acceleration)."""
        c = self._client()
        t_frame_start = (self._frame - 1) * substeps * dt
        air = self.ball.drag_coefficient > 0.0 or self._spinning
        for i in range(1, substeps + 1):
            if air:
                w = np.asarray(c.getBaseVelocity(self.ball_id)[0])
                # Drag and Magnus at the step's start v(t_n) ~ w_n + a_{n-1} dt/2 (O(dt^2), module docstring).
                force = self._air_force_n(w + 0.5 * dt * a_prev)
                c.applyExternalForce(self.ball_id, -1, force.tolist(), c.getBasePositionAndOrientation(self.ball_id)[0],
                                     pybullet.WORLD_FRAME)
                a_prev = np.array([0.0, 0.0, -self.g]) + force / self.ball.mass_kg
            c.stepSimulation()
            if on_substep is not None:
                on_substep(t_frame_start + i * dt)
            if c.getBasePositionAndOrientation(self.ball_id)[0][2] <= self.ball.radius_m:
                return i, a_prev
        return None, a_prev

    def _sampled_state(self, dt: float, a_prev: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The ball's (p(t_n), v(t_n)) at a frame: Bullet's position and w_n + a_n dt/2."""
        c = self._client()
        p = np.asarray(c.getBasePositionAndOrientation(self.ball_id)[0], dtype=np.float64)
        w = np.asarray(c.getBaseVelocity(self.ball_id)[0], dtype=np.float64)
        a_now = self._acceleration(w + 0.5 * dt * a_prev)
        return p, w + 0.5 * dt * a_now

    # ------------------------------------------------------------------ rendering
    def _empty_images(self, n: int) -> NDArray[np.uint8]:
        w, h = self.cameras[0].size_px
        return np.zeros((n, len(self.cameras), h, w, 3), dtype=np.uint8)

    def render_frame(self, lighting: Lighting | str | None = None) -> NDArray[np.uint8]:
        """Render the current scene with every camera: (n_cameras, H, W, 3) uint8 RGB."""
        if not self.cameras:
            raise InvalidInputError("this ThrowWorld has no cameras to render with")
        light = self.lighting if lighting is None else lighting
        light = Lighting.named(light) if isinstance(light, str) else light
        return np.stack([render(self._client(), view, light) for view in self.views])

    def place_ball(self, p_world: ArrayLike) -> None:
        """Put the ball (at rest) at `p_world` (3,) [m], e.g. to render a still scene."""
        p = as_float_array(p_world, "p_world", (3,))
        c = self._client()
        c.resetBasePositionAndOrientation(self.ball_id, p.tolist(), _UNIT_QUATERNION)
        c.resetBaseVelocity(self.ball_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def __repr__(self) -> str:
        state = "closed" if self.client is None else "open"
        return (f"ThrowWorld({state}, ball {self.ball.diameter_m * 100:.1f} cm rgb {self.ball.rgb}, "
                f"Cd {self.ball.drag_coefficient}, g {self.g} m/s^2, {len(self.cameras)} cameras)")
