"""The constraints of a rig design, as signed margins (>= 0: satisfied; < 0: violated by that much).

Per camera, each the worst case over every frame of every sampled throw:

- ``image_px``: how far the ball's image disc stays inside the image beyond the
  required margin [px] (edges at -0.5 and size - 0.5, pixel centres at integers;
  disc radius f r / z); a ball behind the camera counts as `BEHIND_PX` outside;
- ``clearance_m``: the camera centre's distance to every flight (sampled every
  `estim.design.problem.FLIGHT_SAMPLE_S`) and to every crossing point, beyond the
  required clearance [m];
- ``region_m``: the camera centre's distance inside the mounting region [m]
  (the box's faces and the walls');

and per rig:

- ``angle_deg``: in every frame of every throw, the widest angle between two
  cameras' rays to the ball (among those that see it), beyond the required
  angle [deg]. The bound alone would put two cameras side by side, facing the
  throw (the crossing is then read off the image directly), but the estimators
  start from triangulated points, and a pair of nearly parallel rays gives them
  a start far off in depth (GTSAM then fails on some throws).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.design.objective import RigGeometry
from estim.design.problem import DesignProblem
from estim.errors import GeometryError, InvalidInputError
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array

__all__ = ["BEHIND_PX", "CONSTRAINTS", "InfeasibleDesignError", "Margins", "Region", "infeasible_message", "margins", "ray_angle_deg"]

BEHIND_PX = 1000.0  # [px] how far outside the image a ball behind the camera counts
CONSTRAINTS = {
    "image_px": "the ball's image keeps the pixel margin inside every image",
    "clearance_m": "every camera keeps its clearance from every flight and catch point",
    "region_m": "every camera is inside the mounting region",
    "angle_deg": "two cameras see the ball from directions far enough apart to triangulate it in every frame",
}


class InfeasibleDesignError(GeometryError):
    """The constraints leave no feasible pose; the message names the constraint that fails."""


@dataclass(frozen=True)
class Region:
    """Where camera centres may go: a box, optionally cut by walls.

    Parameters
    ----------
    lo_m, hi_m : array, shape (3,)
        Opposite corners of the box [m] in world (``lo_m <= hi_m``); the optimiser searches it.
    walls : sequence of Plane
        Further half-spaces: a centre must lie on the side each normal points to.
    """

    lo_m: FloatArray
    hi_m: FloatArray
    walls: tuple[Plane, ...] = ()

    def __post_init__(self) -> None:
        lo = as_float_array(self.lo_m, "region lo_m", (3,))
        hi = as_float_array(self.hi_m, "region hi_m", (3,))
        if (lo > hi).any():
            axis = "xyz"[int(np.flatnonzero(lo > hi)[0])]
            raise InvalidInputError(f"the mounting region is empty: its {axis} range runs from "
                                    f"{lo['xyz'.index(axis)]:g} to {hi['xyz'.index(axis)]:g} m")
        walls = tuple(self.walls)
        for i, w in enumerate(walls):
            if not isinstance(w, Plane):
                raise InvalidInputError(f"region wall {i} must be an estim.Plane, got {type(w).__name__}")
        object.__setattr__(self, "lo_m", lo)
        object.__setattr__(self, "hi_m", hi)
        object.__setattr__(self, "walls", walls)

    @classmethod
    def around(cls, points_m: ArrayLike, grow_m: float, *, floor_z_m: float | None = None) -> Region:
        """The bounding box of `points_m` (M, 3) grown by `grow_m` [m] on every side (its bottom at
        `floor_z_m` when given)."""
        pts = as_float_array(points_m, "points_m", (None, 3))
        lo, hi = pts.min(axis=0) - grow_m, pts.max(axis=0) + grow_m
        if floor_z_m is not None:
            lo[2] = floor_z_m
        return cls(lo, hi)

    def inside_m(self, centres_m: FloatArray) -> FloatArray:
        """Signed distance inside the region [m] of centres (..., 3): the smallest over its faces."""
        d = np.minimum(centres_m - self.lo_m, self.hi_m - centres_m).min(axis=-1)
        for w in self.walls:
            d = np.minimum(d, (centres_m - w.point) @ w.normal)
        return d

    def as_dict(self) -> dict[str, object]:
        return {"lo_m": self.lo_m.tolist(), "hi_m": self.hi_m.tolist(),
                "walls": [{"point": w.point.tolist(), "normal": w.normal.tolist()} for w in self.walls]}


@dataclass(frozen=True)
class Margins:
    """Signed margins of P candidate rigs of N cameras (module docstring).

    ``image_px``, ``clearance_m`` and ``region_m`` are (P, N), one per camera; ``angle_deg``
    is (P, 1), one per rig. ``scales`` holds each constraint's requirement (the margins are
    divided by it where they are added up or compared).
    """

    image_px: FloatArray
    clearance_m: FloatArray
    region_m: FloatArray
    angle_deg: FloatArray
    scales: dict[str, float]

    def scaled(self) -> FloatArray:
        """Every margin (P, 3 N + 1), each divided by its requirement: >= 0 where satisfied."""
        return np.concatenate([getattr(self, name) / self.scales[name] for name in CONSTRAINTS], axis=1)

    def violation(self) -> FloatArray:
        """The sum of the scaled violations (P,): 0 for a feasible rig."""
        return np.clip(-self.scaled(), 0.0, None).sum(axis=1)

    def of(self, index: int) -> dict[str, list[float]]:
        """The margins of candidate `index`, by constraint name (per camera; one value for the angle)."""
        return {name: [float(v) for v in getattr(self, name)[index]] for name in CONSTRAINTS}

    @staticmethod
    def concatenate(parts: Sequence[Margins]) -> Margins:
        """The margins of several batches of candidates, in order."""
        return Margins(*(np.concatenate([getattr(m, name) for m in parts]) for name in CONSTRAINTS),
                       scales=parts[0].scales)


def ray_angle_deg(problem: DesignProblem, geometry: RigGeometry, centres_m: FloatArray) -> FloatArray:
    """The widest angle [deg] between two cameras' rays to the ball that both see it (P, T, F) (0 where
    fewer than two see it): how well each frame can be triangulated, which the estimators' start needs."""
    d = problem.p_world[None, :, :, None, :] - centres_m[:, None, None, :, :]              # (P, T, F, N, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    cos = np.einsum("ptfic,ptfjc->ptfij", d, d)
    both = geometry.seen[..., :, None] & geometry.seen[..., None, :]
    n = centres_m.shape[1]
    both &= ~np.eye(n, dtype=bool)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.where(both, angle, 0.0).max(axis=(-1, -2))


def margins(problem: DesignProblem, geometry: RigGeometry, centres_m: FloatArray, region: Region, *,
            min_margin_px: float, min_distance_m: float, min_angle_deg: float = 0.0) -> Margins:
    """The signed margins of P candidate rigs; `centres_m` (P, N, 3) [m]. The ray angle counts only
    for rigs of two or more cameras and a positive `min_angle_deg`."""
    size = np.array([c.size_px for c in problem.intrinsics], dtype=float)
    u, v = geometry.uv_px[..., 0], geometry.uv_px[..., 1]
    edge = np.minimum(np.minimum(u + 0.5, size[:, 0] - 0.5 - u), np.minimum(v + 0.5, size[:, 1] - 0.5 - v))
    f = np.array([max(c.K[0, 0], c.K[1, 1]) for c in problem.intrinsics])
    radius_px = f * problem.ball_radius_m / np.where(geometry.in_front, geometry.depth_m, 1.0)
    inside = np.where(geometry.in_front, edge - radius_px, -BEHIND_PX) - min_margin_px
    image = inside.min(axis=(1, 2))
    d = np.linalg.norm(centres_m[:, :, None, :] - problem.flight_samples[None, None], axis=-1).min(axis=-1)
    if centres_m.shape[1] >= 2 and min_angle_deg > 0.0:
        angle = ray_angle_deg(problem, geometry, centres_m).min(axis=(1, 2))[:, None] - min_angle_deg
    else:
        angle = np.zeros((centres_m.shape[0], 1))
    scales = {"image_px": max(min_margin_px, 1.0), "clearance_m": 1.0, "region_m": 1.0,
              "angle_deg": max(min_angle_deg, 1.0)}
    return Margins(image, d - min_distance_m, region.inside_m(centres_m), angle, scales)


def infeasible_message(m: Margins, index: int, requirements: dict[str, float], names: Sequence[str],
                       tol: float = 0.0) -> str:
    """Why candidate `index` is infeasible: each violated constraint (beyond `tol` times its requirement),
    the most violated first, with its worst camera and by how much. `requirements`: min_margin_px,
    min_distance_m, min_angle_deg."""
    failing = []
    for name in CONSTRAINTS:
        values = getattr(m, name)[index]
        cam = int(np.argmin(values))
        if values[cam] / m.scales[name] < -tol:
            failing.append((values[cam] / m.scales[name], name, cam, float(values[cam])))
    parts = []
    for _, name, cam, value in sorted(failing):
        who = "the cameras" if name == "angle_deg" else f"camera {names[cam]!r}"
        what = {"image_px": f"keep the ball >= {requirements['min_margin_px']:g} px inside its image "
                            f"(short by {-value:.1f} px)",
                "clearance_m": f"stay >= {requirements['min_distance_m']:g} m from every flight and catch point "
                               f"(short by {-value:.3f} m)",
                "region_m": f"stay inside the mounting region (outside by {-value:.3f} m)",
                "angle_deg": f"see every frame from two directions >= {requirements['min_angle_deg']:g} deg "
                             f"apart (short by {-value:.2f} deg)"}[name]
        parts.append(f"{who} cannot {what}: constraint {name!r} ({CONSTRAINTS[name]})")
    return "no feasible rig: in the best pose found, " + "; ".join(parts)
