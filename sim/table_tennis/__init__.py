"""Table tennis in the simulator: an ITTF table with its net, a spinning 40 mm ball that
bounces by `estim.PhysicalBounce`, strokes aimed at the far half (sim/table_tennis/*.py)."""

from sim.table_tennis.spec import (BALL_RGB, ITTF_HEIGHT_M, ITTF_NET_HEIGHT_M, ITTF_SIZE_M, TT_MAGNUS_K, TableSpec,
                                   table_tennis_ball)
from sim.table_tennis.world import Bounce, TableTennisFlight, TableTennisWorld

__all__ = ["BALL_RGB", "ITTF_HEIGHT_M", "ITTF_NET_HEIGHT_M", "ITTF_SIZE_M", "TT_MAGNUS_K", "Bounce", "TableSpec",
           "TableTennisFlight", "TableTennisWorld", "table_tennis_ball"]
