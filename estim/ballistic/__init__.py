"""Ballistic state estimation: models, baselines, filters, smoothers, crossings and bounds.

Modules by role: `models` (dynamics), `measurement` (the stereo model h(x)),
`baselines` (the thesis's method and one linear solve), `kalman` (filterpy
filters), `smoother` (GTSAM factor graphs), `crossing` (plane crossings with
covariance), `crlb` (the Cramér-Rao bound), `estimate` (the `BallisticEstimate`
value), `api` (`estimate_ballistic`, `OnlineTracker`), `registry` (estimators by name,
the `Tracker` protocol).
"""

from estim.ballistic.api import BATCH_METHODS, ONLINE_METHODS, OnlineTracker, estimate_ballistic
from estim.ballistic.crlb import crlb_crossing
from estim.ballistic.crossing import Crossing
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.models import BallisticModel
from estim.ballistic.registry import BatchTracker, EstimatorSpec, Tracker

__all__ = [
    "BATCH_METHODS",
    "ONLINE_METHODS",
    "BallisticEstimate",
    "BallisticModel",
    "BatchTracker",
    "Crossing",
    "EstimatorSpec",
    "OnlineTracker",
    "Tracker",
    "crlb_crossing",
    "estimate_ballistic",
]
