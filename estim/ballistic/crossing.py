"""Where and when a ballistic state crosses a plane, with first-order (delta-method) covariance.

For a state x at time t0 the crossing time tau solves
``f(tau, x) = n . (p(t0 + tau; x) - point) = 0``. By the implicit-function
theorem ``dtau/dx = -(n . dp/dx) / (n . v(tau))`` and the crossing point
``p_c = p(tau; x)`` has ``dp_c/dx = dp/dx + v(tau) dtau/dx``. The covariance of
(p_c, t_c) is ``J Sigma J^T`` with J stacked from these; when the drag constant k
is part of the state, ``dp/dk`` enters the same way.

Without drag the crossing solves a quadratic (for the thesis's plane x = X_p it is
linear: eq. 8.15, Lund 2002); with drag the trajectory is integrated (RK4) and the
root refined by Brent's method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from estim.ballistic.models import BallisticModel, ParamLayout
from estim.errors import GeometryError
from estim.geometry.plane import Plane
from estim.typing import FloatArray

MAX_HORIZON_S = 10.0
ON_PLANE_TOL_M = 1e-4     # the crossing point carried from the state must lie this close to the plane


@dataclass(frozen=True, eq=False)
class Crossing:
    """A predicted plane crossing.

    Attributes
    ----------
    t_s : float
        Crossing time [s] on the track's clock.
    p_world : array, shape (3,)
        Crossing point [m].
    v_world : array, shape (3,)
        Velocity at the crossing [m/s].
    cov_p : array, shape (3, 3)
        Covariance of the point [m^2] (rank 2: the point lies in the plane).
    var_t_s : float
        Variance of the crossing time [s^2].
    cov_pt : array, shape (4, 4)
        Joint covariance of (p_world, t_s).
    """

    t_s: float
    p_world: FloatArray
    v_world: FloatArray
    cov_p: FloatArray
    var_t_s: float
    cov_pt: FloatArray

    @property
    def std_p_m(self) -> FloatArray:
        """Standard deviations of the point along world axes [m]."""
        return np.sqrt(np.clip(np.diag(self.cov_p), 0.0, None))

    def __repr__(self) -> str:
        p, s = self.p_world, self.std_p_m
        return (f"Crossing(t = {self.t_s:.4f} s +- {math.sqrt(max(self.var_t_s, 0.0)) * 1e3:.2f} ms, "
                f"p = ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, std = ({s[0] * 1e3:.2f}, {s[1] * 1e3:.2f}, "
                f"{s[2] * 1e3:.2f}) mm)")


def _first_root_gravity(x: FloatArray, plane: Plane, g: float, tau_min: float) -> float:
    """Smallest tau > tau_min of d0 + d1 tau + d2 tau^2 = 0 (the drag-free trajectory)."""
    n = plane.normal
    d0 = float(n @ (x[:3] - plane.point))
    d1 = float(n @ x[3:6])
    d2 = float(-0.5 * g * n[2])
    if abs(d2) < 1e-15:
        roots = [] if abs(d1) < 1e-15 else [-d0 / d1]
    else:
        disc = d1 * d1 - 4.0 * d2 * d0
        if disc < 0.0:
            roots = []
        else:
            sq = math.sqrt(disc)
            # numerically stable pair of roots
            q = -0.5 * (d1 + math.copysign(sq, d1))
            roots = [q / d2] + ([d0 / q] if q != 0.0 else [])
    roots = sorted(r for r in roots if r > tau_min)
    if not roots or roots[0] > MAX_HORIZON_S:
        raise GeometryError("the predicted trajectory never crosses the plane "
                            f"(point {plane.point.tolist()}, normal {plane.normal.tolist()}) after the given time")
    return roots[0]


def _first_root_numeric(x_aug: FloatArray, plane: Plane, model: BallisticModel, layout: ParamLayout,
                        tau_min: float) -> float:
    """First sign change of the signed distance along the RK4 trajectory, refined by Brent
    (each trial propagates from the start of the bracket, not from tau = 0: a few RK4 steps
    instead of all of them, on the same trajectory)."""
    step = 0.02
    a = tau_min
    xa = model.propagate_state(x_aug, a, layout) if a != 0.0 else np.array(x_aug, float)
    fa = float(plane.signed_distance(xa[:3]))
    while a < MAX_HORIZON_S:
        xb = model.propagate_state(xa, step, layout)
        fb = float(plane.signed_distance(xb[:3]))
        if fa == 0.0:
            return a
        if fa * fb <= 0.0:
            x0 = xa

            def dist(s: float) -> float:
                return float(plane.signed_distance(model.propagate_state(x0, s, layout)[:3]))

            return a + brentq(dist, 0.0, step, xtol=1e-13, rtol=1e-13)
        a, xa, fa = a + step, xb, fb
    raise GeometryError("the predicted trajectory never crosses the plane within "
                        f"{MAX_HORIZON_S:g} s (point {plane.point.tolist()}, normal {plane.normal.tolist()})")


def crossing_of_state(
    model: BallisticModel,
    t0_s: float,
    mean: FloatArray,
    cov: FloatArray,
    plane: Plane,
    *,
    after_t_s: float | None = None,
) -> Crossing:
    """The first crossing of `plane` after `after_t_s` by the state at `t0_s`.

    Parameters
    ----------
    model : BallisticModel
        Gravity, drag and spin. An augmented `mean` (7, 9 or 10 entries,
        `ParamLayout`) holds estimated k and/or omega, which then replace the
        model's; an estimated k is clipped at 0 for the prediction.
    t0_s : float
        Time of the state [s].
    mean : array, shape (6,), (7,), (9,) or (10,)
        [p_world, v_world(, k)(, omega)].
    cov : array, shape matching `mean`
        Its covariance.
    plane : Plane
    after_t_s : float, optional
        Look for crossings after this time [s] (default: `t0_s`, i.e. ahead only;
        pass an earlier time to also find a crossing the state has passed).

    Raises
    ------
    GeometryError
        If the trajectory does not cross the plane, or only grazes it.
    """
    mean = np.array(mean, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    layout = ParamLayout.of_dim(mean.shape[0])
    if layout.drag:
        mean[6] = max(mean[6], 0.0)
    tau_min = (t0_s if after_t_s is None else after_t_s) - t0_s
    if layout.dim == 6 and model.is_linear:
        tau = _first_root_gravity(mean, plane, model.g, tau_min - 1e-12)
    else:
        tau = _first_root_numeric(mean, plane, model, layout, tau_min)
    x_c, Phi = model.propagate_state_jacobian(mean, tau, layout)
    off_m = float(plane.signed_distance(x_c[:3]))
    if not abs(off_m) <= ON_PLANE_TOL_M:
        # The root was found carrying the state from the bracket's start, the point carrying it
        # from the state itself; the two paths differ only when carrying it back in time met a
        # bounce the forward flight does not retrace (the table's impact is not invertible
        # everywhere: a wild state that meets it sliding).
        raise GeometryError(f"the crossing {tau:+.3f} s from the state cannot be placed: carried back in time the "
                            f"trajectory meets a bounce that the forward flight does not retrace (the point "
                            f"found lies {off_m:.3g} m off the plane); look ahead only (after_t_s = the "
                            "state's time) or check the estimate's flags")
    n = plane.normal
    n_v = float(n @ x_c[3:6])
    if abs(n_v) < 1e-9:
        raise GeometryError("the trajectory only grazes the plane (velocity parallel to it): "
                            "the crossing is ill-defined")
    dp = Phi[0:3]                                   # dp(tau)/dx_aug, (3, dim)
    dtau = -(n @ dp) / n_v                          # implicit function theorem
    dpc = dp + np.outer(x_c[3:6], dtau)             # dp_c/dx
    J = np.vstack([dpc, dtau[None, :]])             # (4, dim)
    cov_pt = J @ cov @ J.T
    cov_pt = 0.5 * (cov_pt + cov_pt.T)
    return Crossing(t_s=t0_s + tau, p_world=x_c[0:3].copy(), v_world=x_c[3:6].copy(), cov_p=cov_pt[:3, :3].copy(),
                    var_t_s=float(cov_pt[3, 3]), cov_pt=cov_pt)
