"""The ITTF table and the table-tennis ball of the table-tennis world.

Dimensions (ITTF Handbook, rule 2.1 and 2.2): playing surface 2.74 x 1.525 m, 0.76 m above
the floor; the net 15.25 cm high along its whole length, its supports 15.25 cm outside the
side lines. The ball (rule 2.3): 40 mm, 2.7 g.

The table frame is `estim.Table`'s (docs/conventions.md): origin at the centre of the
playing surface, y along the length (end line to end line, through the net), x across
(along the net), z up. In the world the table stands centred over the origin with its
length along world y, so its frame is the world frame lifted by `height_m`, and
``estim.Table.level(height_m)`` describes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from estim.ballistic.motion.bounce import PhysicalBounce
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from sim.world import BallSpec, check_rgb

ITTF_SIZE_M = (2.74, 1.525)
ITTF_HEIGHT_M = 0.76
ITTF_NET_HEIGHT_M = 0.1525
ITTF_NET_OVERHANG_M = 0.1525
TABLE_RGB = (0, 61, 125)          # ITTF blue: hue 211 deg, far from the orange ball's 28 deg
NET_RGB = (235, 235, 235)         # white-grey: no hue (saturation ~0), rejected by the detector
BALL_RGB = (255, 120, 0)          # orange

# Drag and Magnus of a 40 mm, 2.7 g ball in air of 1.2 kg/m^3 (datasets/scenarios/table_tennis.toml):
#   k = rho Cd A / (2 m) = 1.2 * 0.5 * pi 0.02^2 / (2 * 0.0027) = 0.140 1/m
#   k_M = rho A r / (2 m) = 1.2 * pi 0.02^2 * 0.02 / (2 * 0.0027) = 5.59e-3
TT_DRAG_COEFFICIENT = 0.5
TT_MAGNUS_K = 1.2 * math.pi * 0.02**2 * 0.02 / (2.0 * 0.0027)


def table_tennis_ball(rgb: tuple[int, int, int] = BALL_RGB) -> BallSpec:
    """A 40 mm, 2.7 g ball with Cd 0.5 (k = 0.140 1/m) and k_M = rho A r / (2 m) = 5.59e-3."""
    return BallSpec(diameter_m=0.04, mass_kg=0.0027, rgb=rgb, drag_coefficient=TT_DRAG_COEFFICIENT,
                    air_density_kgpm3=1.2, magnus_k=TT_MAGNUS_K)


@dataclass(frozen=True)
class TableSpec:
    """A level table-tennis table centred over the world origin, its length along world y.

    Parameters
    ----------
    height_m : float
        Playing surface above the floor [m] (ITTF 0.76).
    size_m : (length, width) [m]
        Playing surface (ITTF 2.74 x 1.525).
    net_height_m : float
        Net top above the playing surface [m] (ITTF 0.1525); 0: no net.
    net_overhang_m : float
        How far the net reaches beyond each side line [m] (ITTF 0.1525).
    restitution, friction : float
        The bounce's normal restitution e and Coulomb friction mu (`PhysicalBounce`).
    rgb, net_rgb : (int, int, int)
        Colours of the top and of the net.
    top_thickness_m : float
        Thickness of the top [m] (a box whose upper face is the playing surface).
    """

    height_m: float = ITTF_HEIGHT_M
    size_m: tuple[float, float] = ITTF_SIZE_M
    net_height_m: float = ITTF_NET_HEIGHT_M
    net_overhang_m: float = ITTF_NET_OVERHANG_M
    restitution: float = 0.89
    friction: float = 0.25
    rgb: tuple[int, int, int] = TABLE_RGB
    net_rgb: tuple[int, int, int] = NET_RGB
    top_thickness_m: float = 0.03

    def __post_init__(self) -> None:
        length, width = (float(s) for s in self.size_m)
        for name, value in (("height_m", self.height_m), ("size_m[0]", length), ("size_m[1]", width),
                            ("top_thickness_m", self.top_thickness_m)):
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInputError(f"TableSpec.{name} must be finite and > 0, got {value!r}")
        for name, value in (("net_height_m", self.net_height_m), ("net_overhang_m", self.net_overhang_m)):
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidInputError(f"TableSpec.{name} must be finite and >= 0, got {value!r}")
        if self.top_thickness_m >= self.height_m:
            raise InvalidInputError("TableSpec.top_thickness_m must be less than height_m")
        object.__setattr__(self, "size_m", (length, width))
        object.__setattr__(self, "rgb", check_rgb(self.rgb, "TableSpec.rgb"))
        object.__setattr__(self, "net_rgb", check_rgb(self.net_rgb, "TableSpec.net_rgb"))
        self.bounce  # validates restitution and friction  # noqa: B018

    @property
    def bounce(self) -> PhysicalBounce:
        """The bounce model: restitution and Coulomb friction of this table."""
        return PhysicalBounce(restitution=self.restitution, friction=self.friction)

    def table(self, ball_radius_m: float) -> Table:
        """This table as an `estim.Table` (its bounce model included) for a ball of `ball_radius_m` [m]."""
        return Table.level(self.height_m, self.size_m, bounce=self.bounce, ball_radius_m=ball_radius_m)
