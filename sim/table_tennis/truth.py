"""`TableTennisThrow`: a dataset `Throw` with the table-tennis ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estim.io import Throw
from estim.typing import FloatArray
from sim.table_tennis.world import Bounce


@dataclass(frozen=True, eq=False)
class TableTennisThrow(Throw):
    """A `Throw` (its `spin_radps` is the spin at release) plus the truth of a table-tennis flight.

    Attributes (beyond Throw's)
    ---------------------------
    spin_world_true : (N, 3)
        The ball's angular velocity at the frames [rad/s] (it changes at a bounce); NaN after the floor.
    bounces : tuple of sim.table_tennis.Bounce
        Every bounce on the table: time, contact point, velocity and spin just before and after.
    t_plane_s : float
        When the ball crossed the hitting (catch) plane [s]; NaN if it did not.
    p_plane_world : (3,)
        Where [m].
    hit_net : bool
        Whether the ball touched the net.
    floor_bounces : tuple of sim.table_tennis.Bounce
        Bounces on the floor (after the hitting plane), apart from `bounces`.
    """

    spin_world_true: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    bounces: tuple[Bounce, ...] = ()
    t_plane_s: float = math.nan
    p_plane_world: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    hit_net: bool = False
    floor_bounces: tuple[Bounce, ...] = ()

    @property
    def t_bounce_s(self) -> float:
        """Time of the first bounce [s] (NaN without one)."""
        return self.bounces[0].t_s if self.bounces else math.nan

    @property
    def p_bounce_world(self) -> FloatArray:
        """Ball centre at the first bounce [m] (NaN without one)."""
        return self.bounces[0].p_world.copy() if self.bounces else np.full(3, np.nan)

    def truth_dict(self) -> dict[str, object]:
        """The ground truth beyond the arrays of a dataset file, as plain JSON numbers (NaN as None)."""
        def num(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {"bounces": [b.to_dict() for b in self.bounces], "t_plane_s": num(self.t_plane_s),
                "p_plane_world": [num(float(x)) for x in self.p_plane_world], "hit_net": bool(self.hit_net),
                "floor_bounces": [b.to_dict() for b in self.floor_bounces]}
