"""The table surface the ball bounces on, fitted from measured bounces.

The data's table frame is not level with the table: bounces found by intersecting the
flights before and after them lie on a tilted plane (the corner ``top_left`` of the
data's ``table_corners.csv`` is 58 mm below the others). `TableSurface` is the plane on
which the **ball centre** sits at contact, z = c0 + c1 x + c2 y (so the ball radius is
inside c0), fitted by least squares to the training shots' bounce points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, readonly_copy


@dataclass(frozen=True, eq=False)
class TableSurface:
    """Contact plane of the ball centre: z = coef[0] + coef[1] x + coef[2] y [m].

    Attributes
    ----------
    coef : (3,) [m, -, -]
    rms_m : float
        RMS height residual of the bounces it was fitted to [m] (0 when set by hand).
    """

    coef: FloatArray
    rms_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "coef", readonly_copy(as_float_array(self.coef, "coef", (3,))))

    @classmethod
    def level(cls, z_m: float = BALL_RADIUS_M) -> TableSurface:
        """A level table whose contact plane is at height `z_m` (no fit)."""
        return cls(np.array([z_m, 0.0, 0.0]))

    @classmethod
    def fit(cls, p_bounce_m: ArrayLike) -> TableSurface:
        """Least-squares plane through ball centres at contact, (N, 3) [m], N >= 3."""
        p = as_float_array(p_bounce_m, "p_bounce_m", (None, 3))
        if p.shape[0] < 3:
            raise InsufficientDataError(f"p_bounce_m has {p.shape[0]} bounces; a plane needs 3")
        a = np.c_[np.ones(p.shape[0]), p[:, :2]]
        coef, *_ = np.linalg.lstsq(a, p[:, 2], rcond=None)
        return cls(coef, float(np.sqrt(np.mean((p[:, 2] - a @ coef) ** 2))))

    def height(self, xy_m: FloatArray) -> FloatArray:
        """Contact height [m] at (..., 2) points [m]."""
        xy = np.asarray(xy_m, dtype=np.float64)
        if xy.shape[-1] != 2:
            raise InvalidInputError(f"xy_m must end in 2 coordinates, got shape {xy.shape}")
        return self.coef[0] + xy[..., 0] * self.coef[1] + xy[..., 1] * self.coef[2]

    def gap(self, p_m: FloatArray) -> FloatArray:
        """Signed height [m] of ball centres (..., 3) above the contact plane (0 at contact)."""
        return p_m[..., 2] - self.height(p_m[..., :2])

    @property
    def normal(self) -> FloatArray:
        """Unit upward normal of the plane, (3,)."""
        n = np.array([-self.coef[1], -self.coef[2], 1.0])
        return n / np.linalg.norm(n)
