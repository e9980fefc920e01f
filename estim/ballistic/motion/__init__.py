"""The one flight physics of estim: gravity, quadratic drag and Magnus spin, integrated by RK4.

- `dynamics`: the acceleration a = -k |v| v + k_M (omega x v) - g e_z and its derivatives; `DEFAULT_G`,
  the gravity every model and command uses unless given `g`;
- `rk4`: one classical RK4 on the full state [p, v, k, omega] with the exact Jacobian of the
  discrete map, batched in numpy (`rk4_step`, `propagate`) and for one state compiled by numba
  (`rk4_one`, `rk4_one_jacobian`).

`estim.ballistic.models.BallisticModel` (the estimators' motion model) and `estim.flights`
(measured table-tennis flights, per-shot k and omega as batched parameters) both use it.
"""

from estim.ballistic.motion.dynamics import DEFAULT_G, PARAM_DIM, acceleration, acceleration_jacobians
from estim.ballistic.motion.rk4 import (
    FULL_DIM,
    STATE_DIM,
    full_jacobian,
    initial_phi,
    propagate,
    rk4_one,
    rk4_one_jacobian,
    rk4_step,
    step_count,
)

__all__ = [
    "DEFAULT_G", "FULL_DIM", "PARAM_DIM", "STATE_DIM", "acceleration", "acceleration_jacobians", "full_jacobian",
    "initial_phi", "propagate", "rk4_one", "rk4_one_jacobian", "rk4_step", "step_count",
]
