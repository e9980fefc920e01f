"""What a causal estimator predicts after each frame, from the frames seen so far.

The thesis judges its method by the crossing predicted after every sample
(Lund 2002, Fig. 9.6-9.7); this runs any `CausalEstimator` the same way and times it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from estim.ballistic.crossing import Crossing
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.registry import CausalEstimator
from estim.errors import GeometryError, InvalidInputError
from estim.geometry.plane import Plane
from estim.typing import FloatArray
from estim.validation import to_float


@dataclass(frozen=True)
class Prediction:
    """What an estimator knew after one frame: its estimate and the crossing it predicts
    (None when the predicted path never reaches the plane)."""

    estimate: BallisticEstimate
    crossing: Crossing | None


@dataclass(frozen=True)
class CausalRun:
    """One tracker fed one track frame by frame.

    Attributes
    ----------
    predictions : tuple of (Prediction or None), length N
        After frame k; None while the tracker had too few frames.
    update_s : array, shape (N,)
        Wall time of each `update` [s].
    """

    predictions: tuple[Prediction | None, ...]
    update_s: FloatArray


def predict(est: BallisticEstimate | None, plane: Plane) -> Prediction | None:
    """The prediction of an estimate (None for no estimate)."""
    if est is None:
        return None
    try:
        return Prediction(est, est.crossing(plane))
    except GeometryError:  # the predicted path never reaches the plane
        return Prediction(est, None)


def run_causally(tracker: CausalEstimator, t_s: FloatArray, z: FloatArray, plane: Plane) -> CausalRun:
    """Feed frames (t_s[k], z[k]) to `tracker` in order; predict the crossing of `plane` after each.

    An update that returns the very estimate of the frame before (a batch method
    on a frame with no detection) reuses that frame's prediction.
    """
    if not callable(getattr(tracker, "update", None)):
        raise InvalidInputError(f"tracker must have an update(t_s, z) method (an estim.OnlineTracker), got "
                                f"{type(tracker).__name__}")
    if not isinstance(plane, Plane):
        raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
    t = to_float(t_s, "t_s")
    if t.ndim != 1:
        raise InvalidInputError(f"t_s must be (N,) [s], got shape {t.shape}")
    if len(z) != t.size:
        raise InvalidInputError(f"z must hold one measurement per time, got {len(z)} for {t.size} times")
    t_s = t
    n = len(t_s)
    out: list[Prediction | None] = [None] * n
    cost = np.zeros(n)
    last: Prediction | None = None
    for k in range(n):
        t0 = time.perf_counter()
        est = tracker.update(float(t_s[k]), z[k])
        cost[k] = time.perf_counter() - t0
        if est is None:
            last = None
        elif last is None or est is not last.estimate:
            last = predict(est, plane)
        out[k] = last
    return CausalRun(tuple(out), cost)
