"""Planes in world, such as the catch plane x = -3 m of the thesis (section 8.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, to_float


@dataclass(frozen=True, eq=False)
class Plane:
    """The plane through `point` [m] with unit `normal` (any non-zero finite vector,
    normalised on construction).

    The ball "crosses" it when its signed distance changes sign; the side the
    normal points to is positive.
    """

    point: FloatArray
    normal: FloatArray

    def __post_init__(self) -> None:
        point = as_float_array(self.point, "point", (3,))
        normal = as_float_array(self.normal, "normal", (3,))
        scale = float(np.abs(normal).max())
        if not scale > 0.0:
            raise InvalidInputError("Plane.normal must be non-zero")
        # scaled to max |n_i| = 1 before normalising: the norm of (1e200, 1e200, 0)
        # overflows and that of (1e-200, 0, 0) underflows
        normal = normal / scale
        point, normal = point.copy(), normal / np.linalg.norm(normal)
        point.setflags(write=False)
        normal.setflags(write=False)
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "normal", normal)

    @classmethod
    def x_equals(cls, x_m: float) -> Plane:
        """The plane x = `x_m`, normal +x (the thesis's catch plane is x = -3 m)."""
        return cls((as_float(x_m, "x_m"), 0.0, 0.0), (1.0, 0.0, 0.0))

    def basis(self) -> FloatArray:
        """Two orthonormal in-plane directions, shape (3, 2) (columns), right-handed with the normal.

        For the plane x = const with normal +x they are (+y, +z), the thesis's
        (Y_p, Z_p) coordinates of the crossing.
        """
        n = self.normal
        helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e2 = helper - (helper @ n) * n
        e2 /= np.linalg.norm(e2)
        e1 = np.cross(e2, n)
        return np.column_stack([e1, e2])

    def signed_distance(self, p_world: ArrayLike) -> FloatArray:
        """Signed distance [m] of points (N, 3) or (3,) to the plane; NaN for NaN points."""
        p = to_float(p_world, "p_world")
        if p.ndim not in (1, 2) or p.shape[-1] != 3:
            raise InvalidInputError(f"p_world must have shape (3,) or (N, 3), got {p.shape}")
        return (p - self.point) @ self.normal
