"""What a rig design is asked: the cameras' intrinsics, the sampled throws, the catch and the noise.

`DesignProblem` holds the plain, checked inputs and everything about the throws
that does not depend on where the cameras go, computed once:

- the ball's true position p_k (T, F, 3) [m] at every frame of every throw, and
  dp_k/dx0 (T, F, 3, 6), from `estim.ballistic.BallisticModel`'s exact
  propagation (the same map `crlb_crossing` differentiates);
- each throw's true crossing of the catch plane and the in-plane crossing
  Jacobian ``B J`` (T, 2, 6), with J = d p_c/d x0 by the implicit function
  theorem (as `estim.ballistic.crossing_of_state`) and B (2, 3) the plane's in-plane
  unit vectors (`Plane.basis`), so that the in-plane crossing bound of any rig is ``B J I^-1 J^T B^T``;
- which frames the estimate may use for the decision (``t_k <= t_cross - reaction_s``)
  and for the final bound (every frame);
- dense samples of every flight (for the camera-to-flight clearance).

Frames: world, z up (docs/conventions.md); states are [p_world, v_world] at ``t_s[0]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.ballistic.crossing import crossing_of_state
from estim.ballistic.models import DEFAULT_G, BallisticModel
from estim.errors import GeometryError, InvalidInputError
from estim.geometry.camera import Camera
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, as_int

__all__ = ["FLIGHT_SAMPLE_S", "CameraIntrinsics", "DesignProblem", "intrinsics_of"]

FLIGHT_SAMPLE_S = 0.01  # [s] spacing of the flight samples the clearance is checked on


@dataclass(frozen=True)
class CameraIntrinsics:
    """What a designed camera keeps: its calibration matrix and image size.

    Parameters
    ----------
    K : array, shape (3, 3)
        Calibration matrix [px] (fx, skew, cx / 0, fy, cy / 0, 0, 1).
    size_px : (int, int)
        Image width and height [px].
    name : str
    """

    K: FloatArray
    size_px: tuple[int, int]
    name: str = "cam"

    def __post_init__(self) -> None:
        K = as_float_array(self.K, f"K of camera {self.name!r}", (3, 3))
        if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0):
            raise InvalidInputError(f"K of camera {self.name!r} must be upper triangular with fx, fy > 0 "
                                    f"and K[2, 2] = 1, got {K.tolist()}")
        try:
            size = tuple(as_int(v, f"size_px of camera {self.name!r}", min=1) for v in self.size_px)
        except TypeError:
            raise InvalidInputError(f"size_px of camera {self.name!r} must be (width, height), "
                                    f"got {self.size_px!r}") from None
        if len(size) != 2:
            raise InvalidInputError(f"size_px of camera {self.name!r} must be (width, height), got {self.size_px!r}")
        K.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "size_px", size)

    def camera(self, position_m: ArrayLike, target_m: ArrayLike) -> Camera:
        """The `estim.Camera` at `position_m` looking at `target_m` (image up towards world +z)."""
        return Camera.look_at(self.K, position_m, target_m, self.size_px, name=self.name)


def intrinsics_of(cameras: Sequence[Camera], n: int) -> tuple[CameraIntrinsics, ...]:
    """`n` intrinsics taken from `cameras` in turn (camera i keeps those of ``cameras[i % len]``),
    named ``cam0``, ``cam1``, ... unless `n` equals ``len(cameras)`` (then their own names)."""
    n = as_int(n, "the number of cameras", min=1)
    if not cameras:
        raise InvalidInputError("intrinsics_of needs at least one camera to copy the intrinsics of")
    same = n == len(cameras)
    return tuple(CameraIntrinsics(cameras[i % len(cameras)].K, cameras[i % len(cameras)].size_px,
                                  cameras[i].name if same else f"cam{i}") for i in range(n))


class DesignProblem:
    """The checked inputs of a rig design and the camera-independent parts of its bound.

    Parameters
    ----------
    intrinsics : sequence of CameraIntrinsics, length N >= 1
    t_s : array, shape (F,)
        Frame times [s], strictly increasing; every throw is seen at these times.
    states : array, shape (T, 6) or (6,)
        True [p_world, v_world] of each sampled throw at ``t_s[0]`` [m, m/s].
    plane : Plane
        The catch plane.
    sigma_px : float
        Pixel noise standard deviation [px] (> 0).
    g, drag_k_per_m : float
        The motion model (gravity [m/s^2], quadratic drag constant [1/m], known to the estimator).
    reaction_s : float
        How long before its crossing the estimate of a throw must be ready [s]: the
        decision uses the frames with ``t_k <= t_cross - reaction_s``.
    ball_radius_m : float
        The ball's radius [m]: its image disc, not only its centre, must keep the margin.

    Raises
    ------
    InvalidInputError
        No camera, a bad shape, a non-positive noise, unordered frame times.
    GeometryError
        A throw that never crosses the plane, or has no frame before the decision.
    """

    def __init__(self, intrinsics: Sequence[CameraIntrinsics], t_s: ArrayLike, states: ArrayLike, plane: Plane, *,
                 sigma_px: float, g: float = DEFAULT_G, drag_k_per_m: float = 0.0, reaction_s: float = 0.0,
                 ball_radius_m: float = 0.0) -> None:
        intrinsics = tuple(intrinsics)
        if not intrinsics:
            raise InvalidInputError("a rig design needs at least one camera (got N = 0)")
        for i, cam in enumerate(intrinsics):
            if not isinstance(cam, CameraIntrinsics):
                raise InvalidInputError(f"intrinsics[{i}] must be an estim.design.CameraIntrinsics, "
                                        f"got {type(cam).__name__}")
        if not isinstance(plane, Plane):
            raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
        t = as_float_array(t_s, "t_s", (None,))
        if t.size < 2 or not (np.diff(t) > 0).all():
            raise InvalidInputError("t_s must hold at least two strictly increasing frame times [s]")
        x0 = as_float_array(states, "states", (None, 6) if np.ndim(states) == 2 else (6,))
        x0 = np.atleast_2d(x0)
        if x0.shape[0] == 0:
            raise InvalidInputError("states must hold at least one throw")
        self.intrinsics = intrinsics
        self.t_s = t
        self.states = x0
        self.plane = plane
        self.sigma_px = as_float(sigma_px, "sigma_px", positive=True)
        self.model = BallisticModel(as_float(g, "g", min=0.0), as_float(drag_k_per_m, "drag_k_per_m",
                                                                                   min=0.0))
        self.reaction_s = as_float(reaction_s, "reaction_s", min=0.0)
        self.ball_radius_m = as_float(ball_radius_m, "ball_radius_m", min=0.0)
        self._precompute()

    def first_throws(self, n: int) -> DesignProblem:
        """The same problem with only its first `n` sampled throws (all of them when `n` is larger)."""
        n = as_int(n, "the number of throws", min=1)
        if n >= self.n_throws:
            return self
        return DesignProblem(self.intrinsics, self.t_s, self.states[:n], self.plane, sigma_px=self.sigma_px,
                             g=self.model.g, drag_k_per_m=self.model.drag_k_per_m,
                             reaction_s=self.reaction_s, ball_radius_m=self.ball_radius_m)

    @property
    def n_cameras(self) -> int:
        return len(self.intrinsics)

    @property
    def n_throws(self) -> int:
        return self.states.shape[0]

    def _precompute(self) -> None:
        """Positions, their state Jacobians, crossings and the frames of the decision (module docstring)."""
        model, t0 = self.model, float(self.t_s[0])
        n_t, n_f = self.n_throws, self.t_s.size
        dt = np.tile(self.t_s - t0, n_t)
        x_rep = np.repeat(self.states, n_f, axis=0)
        if model.is_linear:
            pairs = [model.propagate_state_jacobian(x, float(d)) for x, d in zip(x_rep, dt)]
            x_k = np.array([p[0] for p in pairs])
            Phi = np.array([p[1] for p in pairs])
        else:
            x_k, Phi = model.propagate_state_jacobian_batch(x_rep, dt)
        self.p_world = x_k[:, :3].reshape(n_t, n_f, 3)
        self.dp_dx0 = Phi[:, :3, :6].reshape(n_t, n_f, 3, 6)
        n = self.plane.normal
        basis = self.plane.basis().T                      # the plane's two in-plane unit vectors, (2, 3)
        self.crossing_t_s = np.empty(n_t)
        self.crossing_p_world = np.empty((n_t, 3))
        self.crossing_jacobian_in_plane = np.empty((n_t, 2, 6))
        for i, x in enumerate(self.states):
            try:
                c = crossing_of_state(model, t0, x, np.zeros((6, 6)), self.plane)
            except GeometryError as exc:
                raise GeometryError(f"sampled throw {i} does not cross the catch plane: {exc}") from None
            x_c, Phi_c = model.propagate_state_jacobian(x, c.t_s - t0)
            dp = Phi_c[:3]
            dtau = -(n @ dp) / float(n @ x_c[3:6])        # implicit function theorem (crossing_of_state)
            J = dp + np.outer(x_c[3:6], dtau)             # d p_c / d x0, (3, 6)
            self.crossing_t_s[i] = c.t_s
            self.crossing_p_world[i] = c.p_world
            self.crossing_jacobian_in_plane[i] = basis @ J
        self.decision_frames = self.t_s[None, :] <= (self.crossing_t_s[:, None] - self.reaction_s + 1e-9)
        short = np.flatnonzero(self.decision_frames.sum(axis=1) < 2)
        if short.size:
            raise GeometryError(f"sampled throw {int(short[0])} has fewer than two frames before its decision time "
                                f"(crossing at {self.crossing_t_s[short[0]]:.3f} s, reaction {self.reaction_s:.3f} s)")
        t_dense = np.arange(0.0, self.t_s[-1] - t0 + 1e-12, FLIGHT_SAMPLE_S)
        if model.is_linear:  # p(t) = p0 + v0 t - g t^2 / 2 e_z
            tt = t_dense[None, :, None]
            dense = self.states[:, None, :3] + self.states[:, None, 3:] * tt + 0.5 * model.gravity_world * tt ** 2
            dense = dense.reshape(-1, 3)
        else:
            xs, _ = model.propagate_state_jacobian_batch(np.repeat(self.states, t_dense.size, axis=0),
                                                         np.tile(t_dense, n_t))
            dense = xs[:, :3]
        self.flight_samples = np.vstack([dense, self.crossing_p_world])
