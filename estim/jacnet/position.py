"""Visual positioning with a network of Jacobians: open loop, then modified Newton.

Valencia 1996, section 3 (docs/sources.md): find the node 0 nearest to the
visual target c*, move open-loop to ``q = q0 + J0 (c* - c0)`` (eq. 13, sign
corrected), measure c, then repeat the modified Newton correction with the FIXED
Jacobian J0 of that node,

    q <- q + J0 (c* - c_measured)

until ``|c* - c| < tol_px`` or `max_cycles` corrections. ``cycles`` counts the
corrections after the open-loop move, as the paper's Table I does (0: the
open-loop move was already within tolerance).

Targets outside the measured region
    If the target is farther from its nearest node than `max_extrapolation_px`
    (default: that node's `JacobianNetwork.local_radius_px`, about one grid step),
    the result carries the flag ``"outside_region"``. The positioning is still
    attempted (feedback often converges a little outside the grid, and a caller
    may want the best effort), but never silently: check ``result.outside_region``.

Plant failures
    The plant is any callable ``q (dm,) -> c (dv,)``. A measurement with NaN (the
    LED not visible) ends the run with the flag ``"not_visible"``, ``converged``
    False, the q that was commanded and ``c_px`` NaN; a wrong-shaped or infinite
    measurement raises `InvalidInputError`.

Flags: ``"outside_region"``, ``"not_visible"``, ``"max_cycles"`` (stopped by the
cycle limit), ``"diverging"`` (the last correction increased the error).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.jacnet.network import JacobianNetwork, check_visual_range
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, as_int, as_positive

__all__ = ["PositioningResult", "measure", "position"]

Plant = Callable[[FloatArray], ArrayLike]


@dataclass(frozen=True, eq=False)
class PositioningResult:
    """Outcome of `position`.

    Attributes
    ----------
    q : array, shape (dm,)
        The last motor command [motor units].
    c_px : array, shape (dv,)
        The visual coordinates measured there [px] (NaN if not visible).
    cycles : int
        Feedback corrections after the open-loop move.
    errors_px : array, shape (cycles + 1,)
        ``|c* - c|`` [px] after each measurement, the open-loop one first.
    converged : bool
        The last error is below `tol_px`.
    node_index : int
        The nearest node whose (q0, J0) were used.
    distance_to_node_px : float
        Distance from the target to that node [px].
    flags : frozenset of str
        See the module docstring.
    """

    q: FloatArray
    c_px: FloatArray
    cycles: int
    errors_px: FloatArray
    converged: bool
    node_index: int
    distance_to_node_px: float
    flags: frozenset[str]

    @property
    def outside_region(self) -> bool:
        """The target was farther from its nearest node than the extrapolation limit."""
        return "outside_region" in self.flags

    @property
    def final_error_px(self) -> float:
        """The last visual error [px]."""
        return float(self.errors_px[-1])


def measure(plant: Plant, q: FloatArray, dv: int) -> FloatArray:
    """Ask `plant` for the visual coordinates (dv,) [px] at motor coordinates `q` (a copy is passed).

    NaN (not seen) passes through; anything that is not a finite-or-NaN float vector of
    shape (dv,) raises `InvalidInputError` naming what the plant returned.
    """
    out = plant(q.copy())
    try:
        c = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"plant must return numeric visual coordinates, got {type(out).__name__} "
                                f"{str(out)[:60]!r} for q = {q.tolist()}") from None
    if c.shape != (dv,):
        raise InvalidInputError(f"plant must return visual coordinates of shape ({dv},), got {c.shape}")
    if np.isinf(c).any():
        raise InvalidInputError(f"plant returned inf visual coordinates {c.tolist()} for q = {q.tolist()}")
    return c


def position(
    net: JacobianNetwork,
    target_c_px: ArrayLike,
    plant: Plant,
    tol_px: float = 1.0,
    max_cycles: int = 10,
    *,
    max_extrapolation_px: float | None = None,
) -> PositioningResult:
    """Move the arm until the cameras see it at `target_c_px`.

    Parameters
    ----------
    net : JacobianNetwork
    target_c_px : array, shape (dv,)
        Desired visual coordinates c* [px].
    plant : callable
        ``plant(q) -> c``: command motor coordinates (dm,) [motor units], return
        the measured visual coordinates (dv,) [px], NaN when not visible.
    tol_px : float
        Precision: stop when ``|c* - c| < tol_px`` [px] (Euclidean in visual space).
    max_cycles : int
        Most feedback corrections after the open-loop move (>= 0).
    max_extrapolation_px : float, optional
        Distance to the nearest node beyond which the target is flagged
        ``"outside_region"`` [px]; default: the node's local grid radius.

    Returns
    -------
    PositioningResult
    """
    if not isinstance(net, JacobianNetwork):
        raise InvalidInputError(f"net must be a JacobianNetwork, got {type(net).__name__}")
    if not callable(plant):
        raise InvalidInputError(f"plant must be callable q -> c, got {type(plant).__name__}")
    target = as_float_array(target_c_px, "target_c_px", (net.dim_visual,))
    check_visual_range(target, "target_c_px")
    tol = as_positive(tol_px, "tol_px")
    max_cycles = as_int(max_cycles, "max_cycles", min=0)
    q, node = net.motor_for_point(target)  # eq. 13 (Valencia 1996), sign corrected
    dist = float(np.linalg.norm(target - net.node_c_px[node]))
    limit = float(net.local_radius_px[node]) if max_extrapolation_px is None else as_positive(
        max_extrapolation_px, "max_extrapolation_px")
    flags: set[str] = {"outside_region"} if dist > limit else set()

    c = measure(plant, q, net.dim_visual)
    errors = [float(np.linalg.norm(target - c))]
    cycles = 0
    while not np.isnan(errors[-1]) and errors[-1] >= tol and cycles < int(max_cycles):
        q = net.newton_step(q, node, target, c)  # modified Newton, q + J0 (c* - c), fixed J0 (section 3)
        c = measure(plant, q, net.dim_visual)
        errors.append(float(np.linalg.norm(target - c)))
        cycles += 1
    if np.isnan(errors[-1]):
        flags.add("not_visible")
    converged = bool(errors[-1] < tol)
    if not converged and not np.isnan(errors[-1]) and cycles == int(max_cycles):
        flags.add("max_cycles")
    if len(errors) >= 2 and errors[-1] > errors[-2]:
        flags.add("diverging")
    q.setflags(write=False)
    c.setflags(write=False)
    errors_px = np.asarray(errors)
    errors_px.setflags(write=False)
    return PositioningResult(
        q=q, c_px=c, cycles=cycles, errors_px=errors_px, converged=converged, node_index=node,
        distance_to_node_px=dist, flags=frozenset(flags))
