"""Levenberg-Marquardt for many independent small least-squares problems at once.

Member b minimises ||r_b(x_b)||^2 over its own parameters x_b; the normal equations are
block diagonal, so all members are solved together with batched `numpy.linalg.solve`
(Nocedal & Wright 2006, alg. 10.1, with Marquardt's diagonal scaling). Used for the
training shots' whole-flight fits and the window fits, where the per-shot problems share
nothing.

Why not a library solver: `scipy.optimize.least_squares` solves one problem per call, and
GTSAM's optimisers one graph with one damping and one stopping rule (so independent shots
in one graph would change each other's iterates). Here one call integrates every shot's
flight in one vectorised RK4 pass; solved one shot at a time, the per-call cost of the
integration dominates. Each member keeps its own damping and stops on its own, so the
solutions are those of the per-shot problems (`scipy.optimize.least_squares(method="lm")`
reaches the same optima).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from estim.typing import FloatArray

ResidualFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class BatchLMResult:
    """x : (B, P) solutions;  cost : (B,) final 0.5 ||r||^2;  jacobian : (B, M, P) at x;
    iterations : the number of LM iterations run."""

    x: FloatArray
    cost: FloatArray
    jacobian: FloatArray
    iterations: int


def batch_lm(fun: ResidualFn, x0: FloatArray, *, max_iterations: int = 30, tol: float = 1e-10,
             lambda0: float = 1e-3) -> BatchLMResult:
    """Solve B problems min 0.5 ||r_b(x_b)||^2 together.

    Parameters
    ----------
    fun : x (B, P) -> (r (B, M), J (B, M, P)), whitened residuals and their Jacobian.
    x0 : (B, P) starting points.
    max_iterations, tol : stop when every member's relative cost decrease is below `tol`.
    """
    x = np.array(x0, dtype=np.float64)
    r, jac = fun(x)
    cost = 0.5 * np.einsum("bm,bm->b", r, r)
    lam = np.full(x.shape[0], lambda0)
    # a member that has converged is frozen: its iterates never depend on the other members
    active = np.ones(x.shape[0], dtype=bool)
    it = 0
    for it in range(1, max_iterations + 1):
        jtj = np.einsum("bmi,bmj->bij", jac, jac)
        jtr = np.einsum("bmi,bm->bi", jac, r)
        diag = np.einsum("bii->bi", jtj)
        a = jtj + lam[:, None, None] * (np.eye(x.shape[1]) * np.maximum(diag, 1e-12)[:, None, :])
        dx = -_solve(a, jtr)
        with np.errstate(over="ignore", invalid="ignore"):  # a wild trial step is rejected below
            r_new, jac_new = fun(x + dx)
        cost_new = 0.5 * np.einsum("bm,bm->b", r_new, r_new)
        better = active & np.isfinite(cost_new) & (cost_new < cost)
        gain = np.where(better, (cost - cost_new) / np.maximum(cost, 1e-300), 0.0)
        x = np.where(better[:, None], x + dx, x)
        r = np.where(better[:, None], r_new, r)
        jac = np.where(better[:, None, None], jac_new, jac)
        cost = np.where(better, cost_new, cost)
        lam = np.where(active, np.where(better, lam / 3.0, lam * 4.0), lam)
        active &= ~((better & (gain < tol)) | (lam > 1e8))
        if not active.any():
            break
    return BatchLMResult(x, cost, jac, it)


def _solve(a: FloatArray, b: FloatArray) -> FloatArray:
    """x (B, P) of a (B, P, P) x = b (B, P); a member whose system is singular or not finite gets
    NaN (its trial step is then rejected, and it stops), never an exception for the batch."""
    try:
        return np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full(b.shape, np.nan)
        for i in range(a.shape[0]):
            if np.isfinite(a[i]).all() and np.isfinite(b[i]).all():
                try:
                    out[i] = np.linalg.solve(a[i], b[i])
                except np.linalg.LinAlgError:
                    pass  # singular: NaN, rejected as a step
        return out
