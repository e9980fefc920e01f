"""`Table`: the plane a ball bounces on, its extent, and the bounce model it applies.

The table frame (docs/conventions.md): origin at the centre of the playing surface, z along
the upward normal, y along the table's length (end line to end line, through the net) and
x across it (along the net). `size_m` is (length, width) [m]: an ITTF table is
2.74 x 1.525 m. The ball's centre touches the table when it is `ball_radius_m` above the
playing surface: the **contact plane** is the playing surface lifted by the radius, and
`gap` is the ball centre's height above it (0 at contact).

A ball bounces when its centre meets the contact plane moving down and its contact point
(the foot of the centre on the playing surface) lies on the table; elsewhere it falls past
the edge (`estim.ballistic.motion.events`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from estim.errors import InsufficientDataError, InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, to_float

if TYPE_CHECKING:
    from estim.ballistic.motion.bounce import BounceModel

ITTF_SIZE_M = (2.74, 1.525)      # (length, width) of an ITTF table [m]
ITTF_HEIGHT_M = 0.76             # playing surface above the floor [m]
ITTF_NET_HEIGHT_M = 0.1525       # net above the playing surface [m]
BALL_RADIUS_M = 0.02             # a 40 mm table-tennis ball [m]


def _unit(vector: object, name: str) -> FloatArray:
    v = to_float(vector, name)        # text, booleans and complex values are not numbers
    if v.shape != (3,):
        raise InvalidInputError(f"{name} must be 3 numbers, got {vector!r}")
    n = float(np.linalg.norm(v))
    if not (np.isfinite(v).all() and math.isfinite(n)) or n < 1e-12:
        raise InvalidInputError(f"{name} must be finite and non-zero, got {vector!r}")
    return v / n


def _points(p: ArrayLike, name: str) -> FloatArray:
    """Points (..., 3) as float64 (NaN passes: a missing point stays missing), or `InvalidInputError`."""
    arr = to_float(p, name)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise InvalidInputError(f"{name} must be a point (3,) or points (..., 3) [m], got shape {arr.shape}")
    return arr


def _size(size_m: object) -> tuple[float, float]:
    try:
        length, width = size_m  # type: ignore[misc]
    except (TypeError, ValueError):
        raise InvalidInputError(f"size_m must be (length, width) [m], got {size_m!r}") from None
    out = (as_float(length, "size_m[0] (length) [m]", finite=False), as_float(width, "size_m[1] (width) [m]",
                                                                              finite=False))
    if not all(s > 0.0 and not math.isnan(s) for s in out):
        raise InvalidInputError(f"size_m must be two lengths > 0 [m] (inf for an unbounded plane), got {size_m!r}")
    return out


@dataclass(frozen=True, eq=False)
class Table:
    """A flat table: a point of its playing surface, its upward normal, its size and its bounce.

    Parameters
    ----------
    point_m : (3,)
        The centre of the playing surface in world [m].
    normal : (3,)
        Upward normal in world (normalised here; a zero or non-finite normal is refused).
    size_m : (length, width) [m]
        Extent along the table's y (length) and x (width) axes; ``inf`` for an unbounded plane.
    length_axis : (3,), optional
        The direction of the table's length in world (projected onto the plane); default:
        world y, or world x when the normal is near world y.
    bounce : BounceModel, optional
        What a bounce does to the ball's velocity and spin; default the physical model
        (`PhysicalBounce()`: restitution and Coulomb friction with the measured constants of
        docs/sources.md).
    ball_radius_m : float
        The ball's radius [m]: its centre touches the table this far above the surface.
    """

    point_m: FloatArray
    normal: FloatArray
    size_m: tuple[float, float] = ITTF_SIZE_M
    length_axis: FloatArray | None = None
    bounce: BounceModel | None = None
    ball_radius_m: float = BALL_RADIUS_M
    axes: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from estim.ballistic.motion.bounce import BounceModel, PhysicalBounce

        p = as_float_array(self.point_m, "point_m [m]", (3,))
        n = _unit(self.normal, "normal")
        size = _size(self.size_m)
        r = as_float(self.ball_radius_m, "ball_radius_m [m]")
        if not r > 0.0:
            raise InvalidInputError(f"ball_radius_m must be > 0 [m], got {self.ball_radius_m!r}")
        if self.length_axis is None:
            guess = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        else:
            guess = _unit(self.length_axis, "length_axis")
        e_y = guess - (guess @ n) * n
        if np.linalg.norm(e_y) < 1e-6:
            raise InvalidInputError("length_axis must not be parallel to the normal")
        e_y /= np.linalg.norm(e_y)
        e_x = np.cross(e_y, n)
        axes = np.stack([e_x, e_y, n], axis=1)                   # columns: the table's x, y, z in world
        bounce = PhysicalBounce() if self.bounce is None else self.bounce
        if not isinstance(bounce, BounceModel):
            raise InvalidInputError(f"bounce must be a bounce model (PhysicalBounce, LinearBounce), got "
                                    f"{type(bounce).__name__}")
        for name, value in (("point_m", p), ("normal", n), ("length_axis", e_y), ("axes", axes)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "size_m", size)
        object.__setattr__(self, "bounce", bounce)
        object.__setattr__(self, "ball_radius_m", r)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def level(cls, z_m: float = 0.0, size_m: tuple[float, float] = ITTF_SIZE_M,
              center_xy: tuple[float, float] = (0.0, 0.0), *, bounce: BounceModel | None = None,
              ball_radius_m: float = BALL_RADIUS_M) -> Table:
        """A level table whose playing surface is at height `z_m` [m], centred at `center_xy` [m],
        its length along world y."""
        z = as_float(z_m, "z_m [m]")
        try:
            cx, cy = (as_float(c, "center_xy [m]") for c in center_xy)
        except (TypeError, ValueError):
            raise InvalidInputError(f"center_xy must be (x, y) [m], got {center_xy!r}") from None
        return cls(np.array([cx, cy, z]), np.array([0.0, 0.0, 1.0]), size_m, None, bounce, ball_radius_m)

    @classmethod
    def fit(cls, points_m: ArrayLike, size_m: tuple[float, float] | None = ITTF_SIZE_M, *,
            bounce: BounceModel | None = None, ball_radius_m: float = BALL_RADIUS_M,
            ball_centres: bool = False) -> Table:
        """The least-squares plane through points (N, 3) [m] of the playing surface (N >= 3),
        centred at their centroid.

        `ball_centres`: the points are ball centres at contact (bounces found in data), a
        radius above the surface. `size_m` None: an unbounded plane (every contact counts).
        The normal points up (world +z side).
        """
        p = as_float_array(points_m, "points_m [m]", (None, 3))
        if p.shape[0] < 3:
            raise InsufficientDataError(f"points_m has {p.shape[0]} points; a plane needs 3")
        c = p.mean(axis=0)
        _, s, vt = np.linalg.svd(p - c)
        if s[1] < 1e-9 * max(s[0], 1e-300):
            raise InsufficientDataError("points_m are collinear: they do not fix a plane")
        n = vt[2] if vt[2, 2] >= 0.0 else -vt[2]
        if ball_centres:
            c = c - as_float(ball_radius_m, "ball_radius_m [m]") * n
        size = (math.inf, math.inf) if size_m is None else size_m
        return cls(c, n, size, None, bounce, ball_radius_m)

    def with_bounce(self, bounce: BounceModel) -> Table:
        """This table with another bounce model."""
        return Table(self.point_m, self.normal, self.size_m, self.length_axis, bounce, self.ball_radius_m)

    # ------------------------------------------------------------------ geometry
    @property
    def bounded(self) -> bool:
        return math.isfinite(self.size_m[0]) or math.isfinite(self.size_m[1])

    @functools.cached_property
    def contact_offset_m(self) -> float:
        """n . p of a ball centre at contact: the contact plane is n . p = this. (Cached: the
        table is immutable, and every propagation step through it reads this.)"""
        return float(self.normal @ self.point_m) + self.ball_radius_m

    def gap(self, p_world: ArrayLike) -> FloatArray:
        """The ball centre's signed height above the contact plane [m] for points (..., 3) (0 at contact)."""
        return _points(p_world, "p_world") @ self.normal - self.contact_offset_m

    def bounced_between(self, v_before: ArrayLike, v_after: ArrayLike) -> bool:
        """Whether a ball with velocity `v_before` [m/s] and later `v_after` bounced in between: its
        velocity along the normal turned from into the table to away from it (no free flight does)."""
        return float(self.normal @ np.asarray(v_before)) < 0.0 < float(self.normal @ np.asarray(v_after))

    def to_table(self, p_world: ArrayLike) -> FloatArray:
        """Points (..., 3) in the table frame [m]."""
        return (_points(p_world, "p_world") - self.point_m) @ self.axes

    def to_world(self, p_table: ArrayLike) -> FloatArray:
        """Points (..., 3) of the table frame in world [m]."""
        return _points(p_table, "p_table") @ self.axes.T + self.point_m

    def on_table(self, p_world: ArrayLike, margin_m: float = 0.0) -> bool | np.ndarray:
        """Whether the foot of each point (..., 3) on the playing surface lies on the table
        (grown by `margin_m` [m] >= 0 on every side)."""
        margin = as_float(margin_m, "margin_m [m]", min=0.0)
        q = self.to_table(p_world)
        inside = (np.abs(q[..., 1]) <= 0.5 * self.size_m[0] + margin) & \
            (np.abs(q[..., 0]) <= 0.5 * self.size_m[1] + margin)
        return bool(inside) if np.ndim(inside) == 0 else inside

    def corners_world(self) -> FloatArray:
        """(4, 3) corners of the playing surface in world [m] (a bounded table only)."""
        if not self.bounded:
            raise InvalidInputError("an unbounded table has no corners")
        hl, hw = 0.5 * self.size_m[0], 0.5 * self.size_m[1]
        return self.to_world(np.array([[-hw, -hl, 0.0], [hw, -hl, 0.0], [hw, hl, 0.0], [-hw, hl, 0.0]]))

    def __repr__(self) -> str:
        p, n = self.point_m, self.normal
        return (f"Table(point_m=({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}), normal=({n[0]:.3f}, {n[1]:.3f}, {n[2]:.3f}), "
                f"size_m={self.size_m}, bounce={self.bounce!r}, ball_radius_m={self.ball_radius_m})")
