"""The constraints of a rig design, as signed margins (>= 0: satisfied; < 0: violated by that much).

Per camera, each the worst case over every frame of every sampled throw:

- ``image_px``: how far the ball's image disc stays inside the image beyond the
  required margin [px] (edges at -0.5 and size - 0.5, pixel centres at integers;
  disc radius f r / z); a ball behind the camera counts as `BEHIND_PX` outside;
- ``clearance_m``: the camera centre's distance to every flight (sampled every
  `estim.design.problem.FLIGHT_SAMPLE_S`) and to every crossing point, beyond the
  required clearance [m];
- ``region_m``: the camera centre's distance inside the mounting region [m]
  (the box's faces and the walls').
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

__all__ = ["BEHIND_PX", "CONSTRAINTS", "InfeasibleDesignError", "Margins", "Region", "infeasible_message", "margins"]

BEHIND_PX = 1000.0  # [px] how far outside the image a ball behind the camera counts
CONSTRAINTS = {
    "image_px": "the ball's image keeps the pixel margin inside every image",
    "clearance_m": "every camera keeps its clearance from every flight and catch point",
    "region_m": "every camera is inside the mounting region",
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
    """Signed margins (P, N) of P candidate rigs of N cameras (module docstring)."""

    image_px: FloatArray
    clearance_m: FloatArray
    region_m: FloatArray

    def violation(self, min_margin_px: float) -> FloatArray:
        """A sum of the violations (P,), each scaled to its requirement (pixels by the pixel
        margin, metres by 1 m): 0 for a feasible rig."""
        scale = max(min_margin_px, 1.0)
        return (np.clip(-self.image_px / scale, 0, None).sum(axis=1) + np.clip(-self.clearance_m, 0, None).sum(axis=1)
                + np.clip(-self.region_m, 0, None).sum(axis=1))

    def worst(self, index: int, min_margin_px: float) -> tuple[str, int, float]:
        """(constraint name, camera, margin) of the most violated constraint of candidate `index`."""
        scale = max(min_margin_px, 1.0)
        rows = [(name, getattr(self, name)[index] / (scale if name == "image_px" else 1.0)) for name in CONSTRAINTS]
        name, scaled = min(rows, key=lambda r: float(r[1].min()))
        cam = int(np.argmin(scaled))
        return name, cam, float(getattr(self, name)[index, cam])

    def of(self, index: int) -> dict[str, list[float]]:
        """The margins of candidate `index`, per camera, by constraint name."""
        return {name: [float(v) for v in getattr(self, name)[index]] for name in CONSTRAINTS}


def margins(problem: DesignProblem, geometry: RigGeometry, centres_m: FloatArray, region: Region, *,
            min_margin_px: float, min_distance_m: float) -> Margins:
    """The signed margins of P candidate rigs; `centres_m` (P, N, 3) [m]."""
    size = np.array([c.size_px for c in problem.intrinsics], dtype=float)
    u, v = geometry.uv_px[..., 0], geometry.uv_px[..., 1]
    edge = np.minimum(np.minimum(u + 0.5, size[:, 0] - 0.5 - u), np.minimum(v + 0.5, size[:, 1] - 0.5 - v))
    f = np.array([max(c.K[0, 0], c.K[1, 1]) for c in problem.intrinsics])
    radius_px = f * problem.ball_radius_m / np.where(geometry.in_front, geometry.depth_m, 1.0)
    inside = np.where(geometry.in_front, edge - radius_px, -BEHIND_PX) - min_margin_px
    image = inside.min(axis=(1, 2))
    d = np.linalg.norm(centres_m[:, :, None, :] - problem.flight_samples[None, None], axis=-1).min(axis=-1)
    return Margins(image, d - min_distance_m, region.inside_m(centres_m))


def infeasible_message(m: Margins, index: int, min_margin_px: float, min_distance_m: float,
                       names: Sequence[str], tol: float = 0.0) -> str:
    """Why candidate `index` is infeasible: each violated constraint (beyond `tol` times its requirement),
    the most violated first, with its worst camera and by how much."""
    scale = {"image_px": max(min_margin_px, 1.0), "clearance_m": 1.0, "region_m": 1.0}
    failing = []
    for name in CONSTRAINTS:
        values = getattr(m, name)[index]
        cam = int(np.argmin(values))
        if values[cam] / scale[name] < -tol:
            failing.append((values[cam] / scale[name], name, cam, float(values[cam])))
    parts = []
    for _, name, cam, value in sorted(failing):
        what = {"image_px": f"keep the ball >= {min_margin_px:g} px inside its image (short by {-value:.1f} px)",
                "clearance_m": f"stay >= {min_distance_m:g} m from every flight and catch point "
                               f"(short by {-value:.3f} m)",
                "region_m": f"stay inside the mounting region (outside by {-value:.3f} m)"}[name]
        parts.append(f"camera {names[cam]!r} cannot {what}: constraint {name!r} ({CONSTRAINTS[name]})")
    return "no feasible rig: in the best pose found, " + "; ".join(parts)
