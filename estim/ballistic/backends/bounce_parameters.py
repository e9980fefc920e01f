"""The table's restitution estimated with the flight: ``PhysicalBounce(restitution="estimate")``.

The restitution e enters only at the bounce, and a batch solve with e known is already the
whole smoother. So e is estimated by its profile: each trial e is one batch solve, scored by
its cost (gtsam's error, half the whitened squared residuals) plus the prior's,

    J(e) = E_graph(e) + (e - e_0)^2 / (2 s_0^2)                                        (1)

minimised by golden-section search on [e_0 - 4 s_0, e_0 + 4 s_0] (within [0.3, 1]); the MAP
e* has the variance 1 / J''(e*) (a second difference at the minimum; the Laplace
approximation). The returned estimate is the solve at e*, with ``info["restitution"]`` and
``info["restitution_std"]``; its covariance is conditional on e* (the profile does not carry
e's uncertainty into the state's). A dozen solves: a batch option only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.motion.bounce import PhysicalBounce
from estim.ballistic.motion.table import Table
from estim.errors import ConvergenceError, InvalidInputError

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
TOLERANCE = 1e-3         # [-] on e
SECOND_DIFFERENCE = 5e-3  # [-] the step of J''


def estimate_restitution(solve: Callable[[Table], BallisticEstimate], table: Table) -> BallisticEstimate:
    """Eq. (1) over `solve(table with a known e)` (a batch estimate); the estimate at e*."""
    bounce = table.bounce
    if not (isinstance(bounce, PhysicalBounce) and bounce.estimates_restitution):
        raise InvalidInputError("estimate_restitution needs a table whose PhysicalBounce has restitution='estimate'")
    e0, s0 = bounce.restitution_mean, bounce.restitution_std
    memo: dict[float, tuple[float, BallisticEstimate]] = {}

    def J(e: float) -> float:
        key = round(e, 9)
        if key not in memo:
            est = solve(table.with_bounce(bounce.with_restitution(e)))
            memo[key] = (float(est.info["final_error"]) + 0.5 * ((e - e0) / s0) ** 2, est)
        return memo[key][0]

    lo, hi = max(0.3, e0 - 4.0 * s0), min(1.0, e0 + 4.0 * s0)
    a, b = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fa, fb = J(a), J(b)
    while hi - lo > TOLERANCE:
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - GOLDEN * (hi - lo)
            fa = J(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + GOLDEN * (hi - lo)
            fb = J(b)
    e_star = a if fa < fb else b
    h = SECOND_DIFFERENCE
    curvature = (J(min(e_star + h, 1.0)) - 2.0 * J(e_star) + J(max(e_star - h, 0.0))) / (h * h)
    if not math.isfinite(curvature) or curvature <= 0.0:
        raise ConvergenceError("the restitution's profile has no minimum: the track does not show the bounce")
    est = memo[round(e_star, 9)][1]
    info = dict(est.info) | {"restitution": e_star, "restitution_std": 1.0 / math.sqrt(curvature),
                             "restitution_solves": len(memo)}
    return replace(est, info=info, model=replace(est.model, table=table.with_bounce(bounce.with_restitution(e_star))))
