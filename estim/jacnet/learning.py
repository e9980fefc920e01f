"""A network of Jacobians that learns while it works (the future work of Valencia 1996, sections 4 and 6).

The paper's network is measured once and then fixed: feedback corrects every
positioning with the nearest node's J0, but nothing it measures is kept. Here
every positioning also teaches the network (`LearningNetwork.position`):

Secant updates of the Jacobian (Broyden)
    Each feedback move commands ``dq = q_{k+1} - q_k`` and sees
    ``dc = c_{k+1} - c_k``: a measured secant of the map c -> q near the node in
    use. The node's J (dq/dc, dm x dv) gets Broyden's rank-1 update
    (Broyden 1965; Dennis & Schnabel, Numerical Methods for Unconstrained
    Optimization, section 8.1)::

        J <- J + (dq - J dc) dc^T / (dc^T dc)

    the smallest change of J, in the Frobenius norm, that satisfies the secant
    equation ``J dc = dq``. Why Broyden and not a recursive least-squares
    estimate with a covariance: what changes J here is a systematic change of
    the plant (a camera bump, wear), not noise to be averaged away; one secant
    per move fixes J along the direction that was just moved, at the cost of one
    outer product, without a per-node covariance (9 x 9 per node) nor a
    forgetting factor to tune. Noise is kept out by using only secants with
    ``|dc| >= min_secant_px`` (default 6 px, 12 times the default 0.5 px pixel
    noise), i.e. the large corrections right after an open-loop miss.
Node insertion
    A positioning that needed more than `insert_after_cycles` (default 2)
    feedback corrections and converged leaves a new node where it ended: its
    measured ``(c, q)`` and the (updated) Jacobian of the node it used, unless
    another node is closer than `min_node_distance_px`.
Bump detection and local re-learning
    The open-loop miss ``|c* - c_0|`` (after the move of eq. 13) is the
    network's visual residual. Its recent typical size is the median of the last
    `bump_window` misses; a miss larger than ``max(bump_factor x median,
    median + bump_floor_px)`` twice in a row is a jump: the cameras moved
    (`bump_detected`). From then on, until the misses are back to their old
    size, each converged positioning re-anchors the nodes around it: a camera
    bump changes what the cameras see at a fixed motor point, so node j keeps
    its motor coordinates q_j and gets the visual coordinates that the new
    measurement (c_end, q_end) and its Jacobian predict,
    ``c_j' = c_end + J_j^+ (q_j - q_end)``, blended with weight
    ``w_j = exp(-d_j^2 / (2 R^2))``, with d_j = |J_j^+ (q_j - q_end)| [px] the
    node's distance to the measurement and R = `relearn_radius_px`; the same
    weights spread the Broyden corrections to the neighbours. No grid is
    re-measured: the network re-learns from the positionings it does anyway.

The network is mutable on purpose (it learns); `snapshot` gives the fixed,
read-only `JacobianNetwork` of the moment, which saves and loads as any other.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import InvalidInputError
from estim.jacnet.network import JacobianNetwork, check_visual_range
from estim.jacnet.position import PositioningResult, measure
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_bool, as_float_array, as_int, as_positive

__all__ = ["LearningEvents", "LearningNetwork", "LearningOptions", "broyden_update"]

Plant = Callable[[FloatArray], ArrayLike]


def broyden_update(J: FloatArray, dc: FloatArray, dq: FloatArray) -> FloatArray:
    """Broyden's rank-1 update of an inverse Jacobian J (dm, dv) from one secant (dc (dv,), dq (dm,)).

    Returns ``J + (dq - J dc) dc^T / (dc^T dc)`` (module docstring): afterwards
    ``J dc = dq`` exactly, and J is unchanged on directions orthogonal to dc.
    """
    dc2 = float(dc @ dc)
    if not dc2 > 0:
        raise InvalidInputError("broyden_update needs a non-zero visual step dc")
    return J + np.outer(dq - J @ dc, dc) / dc2


@dataclass(frozen=True)
class LearningOptions:
    """How `LearningNetwork` learns (module docstring for each rule).

    Parameters
    ----------
    min_secant_px : float
        Smallest visual step used for a Broyden update [px] (default 6).
    insert_after_cycles : int
        Insert a node after a positioning that needed more corrections than this (default 2).
    min_node_distance_px : float
        No insertion closer than this to an existing node [px] (default 4).
    bump_window : int
        Open-loop misses whose median is the residual's typical size (default 10).
    bump_factor, bump_floor_px : float
        A miss above ``max(bump_factor x median, median + bump_floor_px)`` is a jump
        (defaults 3 and 10 px); two in a row are a bump.
    relearn_radius_px : float
        Radius R of the re-anchoring and of spreading the updates after a bump [px] (default 80).
    """

    min_secant_px: float = 6.0
    insert_after_cycles: int = 2
    min_node_distance_px: float = 4.0
    bump_window: int = 10
    bump_factor: float = 3.0
    bump_floor_px: float = 10.0
    relearn_radius_px: float = 80.0

    def __post_init__(self) -> None:
        for name in ("min_secant_px", "min_node_distance_px", "bump_factor", "bump_floor_px", "relearn_radius_px"):
            object.__setattr__(self, name, as_positive(getattr(self, name), f"LearningOptions.{name}"))
        object.__setattr__(self, "insert_after_cycles", as_int(self.insert_after_cycles,
                                                                "LearningOptions.insert_after_cycles", min=0))
        object.__setattr__(self, "bump_window", as_int(self.bump_window, "LearningOptions.bump_window", min=2))


@dataclass(frozen=True)
class LearningEvents:
    """What one positioning taught the network.

    Attributes
    ----------
    open_loop_error_px : float
        The miss after the open-loop move, ``|c* - c_0|`` [px].
    n_broyden : int
        Broyden updates applied (secants of at least ``min_secant_px``).
    inserted : int
        Index of the node inserted, or -1.
    n_reanchored : int
        Nodes re-anchored after a bump.
    bump_detected : bool
        This positioning completed a detected jump of the residuals.
    relearning : bool
        The network was in its after-bump re-learning state at the end.
    """

    open_loop_error_px: float
    n_broyden: int
    inserted: int
    n_reanchored: int
    bump_detected: bool
    relearning: bool


class LearningNetwork:
    """A `JacobianNetwork` that refines itself with every positioning (module docstring).

    Parameters
    ----------
    network : JacobianNetwork
        The measured network it starts from (not modified).
    options : LearningOptions, optional
    learn : bool
        False: position exactly as `estim.jacnet.position` (the fixed network),
        for comparisons; nothing is updated.
    """

    def __init__(self, network: JacobianNetwork, options: LearningOptions | None = None, *, learn: bool = True):
        if not isinstance(network, JacobianNetwork):
            raise InvalidInputError(f"network must be a JacobianNetwork, got {type(network).__name__}")
        self.options = LearningOptions() if options is None else options
        if not isinstance(self.options, LearningOptions):
            raise InvalidInputError(f"options must be LearningOptions, got {type(self.options).__name__}")
        self.learn = as_bool(learn, "learn")
        self._c = np.array(network.node_c_px)
        self._q = np.array(network.node_q)
        self._J = np.array(network.node_J)
        self._J_pinv = np.linalg.pinv(self._J)  # (N, dv, dm): c offsets of motor offsets
        self._tree = cKDTree(self._c)
        self._radius = np.array(network.local_radius_px)
        self._misses: list[float] = []
        self._baseline_px: float | None = None
        self._jumps_in_row = 0
        self.relearning = False
        self.n_inserted = 0
        self.n_bumps = 0

    # ------------------------------------------------------------------ state
    @property
    def n_nodes(self) -> int:
        return self._c.shape[0]

    @property
    def dim_visual(self) -> int:
        return self._c.shape[1]

    def snapshot(self) -> JacobianNetwork:
        """The network as it is now: a read-only `JacobianNetwork` (save it with `JacobianNetwork.save`)."""
        return JacobianNetwork(self._c, self._q, self._J)

    # ------------------------------------------------------------------ positioning
    def position(self, target_c_px: ArrayLike, plant: Plant, tol_px: float = 1.0,
                 max_cycles: int = 10) -> tuple[PositioningResult, LearningEvents]:
        """Position as `estim.jacnet.position` (open loop, eq. 13, then modified Newton), and learn.

        Parameters
        ----------
        target_c_px : array, shape (dv,)
        plant : callable q (dm,) -> c (dv,), NaN when not visible
        tol_px : float
        max_cycles : int

        Returns
        -------
        PositioningResult, LearningEvents
        """
        if not callable(plant):
            raise InvalidInputError(f"plant must be callable q -> c, got {type(plant).__name__}")
        target = as_float_array(target_c_px, "target_c_px", (self.dim_visual,))
        check_visual_range(target, "target_c_px")
        tol = as_positive(tol_px, "tol_px")
        max_cycles = as_int(max_cycles, "max_cycles", min=0)
        dist, node = self._tree.query(target)
        node = int(node)
        flags: set[str] = {"outside_region"} if dist > self._radius[min(node, self._radius.size - 1)] else set()
        J0 = self._J[node].copy()
        q = self._q[node] + J0 @ (target - self._c[node])  # eq. 13 (Valencia 1996), sign corrected
        c = measure(plant, q, self.dim_visual)
        errors = [float(np.linalg.norm(target - c))]
        n_broyden, cycles = 0, 0
        while not math.isnan(errors[-1]) and errors[-1] >= tol and cycles < max_cycles:
            q_new = q + J0 @ (target - c)  # modified Newton with the node's J0 (section 3)
            c_new = measure(plant, q_new, self.dim_visual)
            if self.learn and np.isfinite(c_new).all():
                dc = c_new - c
                if float(np.linalg.norm(dc)) >= self.options.min_secant_px:
                    J0 = broyden_update(J0, dc, q_new - q)
                    n_broyden += 1
            q, c = q_new, c_new
            errors.append(float(np.linalg.norm(target - c)))
            cycles += 1
        if math.isnan(errors[-1]):
            flags.add("not_visible")
        converged = bool(errors[-1] < tol)
        if not converged and not math.isnan(errors[-1]) and cycles == max_cycles:
            flags.add("max_cycles")
        if len(errors) >= 2 and errors[-1] > errors[-2]:
            flags.add("diverging")
        events = self._learn(node, J0, n_broyden, target, q, c, cycles, converged, errors[0])
        for a in (q, c):
            a.setflags(write=False)
        errors_px = np.asarray(errors)
        errors_px.setflags(write=False)
        result = PositioningResult(q=q, c_px=c, cycles=cycles, errors_px=errors_px, converged=converged,
                                   node_index=node, distance_to_node_px=float(dist), flags=frozenset(flags))
        return result, events

    # ------------------------------------------------------------------ learning
    def _weights(self, q_end: FloatArray) -> FloatArray:
        """exp(-(d_j / R)^4 / 2), d_j = |J_j^+ (q_j - q_end)| [px] (module docstring)."""
        d = np.einsum("nvm,nm->nv", self._J_pinv, self._q - q_end)
        r = self.options.relearn_radius_px
        return np.exp(-0.5 * (np.einsum("nv,nv->n", d, d) / r**2) ** 2)

    def _bump_check(self, miss: float) -> bool:
        o = self.options
        detected = False
        if self._baseline_px is not None and not math.isnan(miss):
            limit = max(o.bump_factor * self._baseline_px, self._baseline_px + o.bump_floor_px)
            if miss > limit:
                self._jumps_in_row += 1
                if self._jumps_in_row >= 2 and not self.relearning:
                    self.relearning, detected = True, True
                    self.n_bumps += 1
            else:
                self._jumps_in_row = 0
        if not math.isnan(miss):
            self._misses.append(miss)
            self._misses = self._misses[-o.bump_window:]
        if self.relearning:
            recent = self._misses[-min(5, len(self._misses)):]
            if self._baseline_px is not None and len(recent) >= 5 and np.median(recent) <= max(
                    o.bump_factor * self._baseline_px, self._baseline_px + o.bump_floor_px) / 2:
                self.relearning = False  # the misses are back to their old size
        elif len(self._misses) >= o.bump_window // 2:
            self._baseline_px = float(np.median(self._misses))
        return detected

    def _learn(self, node: int, J_new: FloatArray, n_broyden: int, target: FloatArray, q_end: FloatArray,
               c_end: FloatArray, cycles: int, converged: bool, miss: float) -> LearningEvents:
        if not self.learn:
            return LearningEvents(miss, 0, -1, 0, False, False)
        bump = self._bump_check(miss)
        changed = False
        n_re = 0
        dJ = J_new - self._J[node]
        if self.relearning and converged:
            w = self._weights(q_end)
            near = w > 0.02
            if n_broyden:
                self._J[near] += w[near, None, None] * dJ
            self._J[node] = J_new
            self._J_pinv[near] = np.linalg.pinv(self._J[near])
            # re-anchor: keep q_j, predict c_j from the new measurement (module docstring)
            c_pred = c_end + np.einsum("nvm,nm->nv", self._J_pinv[near], self._q[near] - q_end)
            self._c[near] = (1.0 - w[near, None]) * self._c[near] + w[near, None] * c_pred
            n_re = int(near.sum())
            changed = True
        elif n_broyden:
            self._J[node] = J_new
            self._J_pinv[node] = np.linalg.pinv(J_new)
        inserted = -1
        if converged and cycles > self.options.insert_after_cycles:
            d, _ = self._tree.query(c_end) if not changed else cKDTree(self._c).query(c_end)
            if d >= self.options.min_node_distance_px:
                inserted = self._insert(c_end, q_end, self._J[node])
                changed = False  # _insert rebuilt the tree
        if changed:
            self._tree = cKDTree(self._c)
        return LearningEvents(miss, n_broyden, inserted, n_re, bump, self.relearning)

    def _insert(self, c: FloatArray, q: FloatArray, J: FloatArray) -> int:
        self._c = np.vstack([self._c, c])
        self._q = np.vstack([self._q, q])
        self._J = np.concatenate([self._J, J[None]])
        self._J_pinv = np.concatenate([self._J_pinv, np.linalg.pinv(J)[None]])
        # the new node's extrapolation radius: that of its neighbourhood
        _, nn = self._tree.query(c)
        self._radius = np.append(self._radius, self._radius[int(nn)])
        self._tree = cKDTree(self._c)
        self.n_inserted += 1
        return self.n_nodes - 1

    def __repr__(self) -> str:
        return (f"LearningNetwork(n_nodes={self.n_nodes}, inserted={self.n_inserted}, bumps={self.n_bumps}, "
                f"relearning={self.relearning}, learn={self.learn})")

