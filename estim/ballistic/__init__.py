"""Ballistic state estimation, composed: sensors x motion models x backends.

Rooms by role:

- `sensors/` -- measurement models, each written once and free of any backend:
  `PixelModel` (n cameras), `PointModel` (3-D points): h, H, R, observation groups,
  a frame's 3-D point; any object with the documented protocol works too;
- `motion/` -- the one flight physics (gravity, drag, Magnus spin, RK4 with exact Jacobians)
  and the bounce on a `Table` (`PhysicalBounce`, `LinearBounce`, the bounce as an event);
  `models` -- the estimators' `BallisticModel` over it and augmented parameter layouts; `priors` -- priors of estimated parameters;
- `parts` -- the parts a `Tracker` is assembled from (`Motion`, the `Backend`,
  `Initiator`, `Gater` and `Restarts` protocols); `tracker` -- the `Tracker`;
  `init` -- the shipped initiator; `gating` -- the shipped gate and outlier policy;
- `backends/` -- filterpy filters (`kalman`, `filter_backend`), GTSAM smoothing
  (`factor_graph`, `gtsam_sensors`, `smoother`, `online_smoother`); `baselines` --
  the thesis's method and "lsq";
- `capabilities` -- the one table of what each backend can do;
- `estimate` (the `BallisticEstimate` value), `crossing` (plane crossings with
  covariance), `crlb` (the Cramér-Rao bound);
- `api` (`estimate_ballistic`, `OnlineTracker`: the short forms), `registry`
  (estimators by name, the `CausalEstimator` protocol).
"""

from estim.ballistic.api import BATCH_METHODS, ONLINE_METHODS, OnlineTracker, estimate_ballistic
from estim.ballistic.clock import TimeOffsets
from estim.ballistic.crlb import TrackBound, crlb_crossing, crlb_time_offsets, crlb_track
from estim.ballistic.crossing import Crossing
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.motion import DEFAULT_G
from estim.ballistic.motion.bounce import BounceModel, LinearBounce, PhysicalBounce
from estim.ballistic.motion.table import Table
from estim.ballistic.parts import Backend, Gater, Initiator, Motion, RestartPolicy, Restarts
from estim.ballistic.priors import ParamPrior
from estim.ballistic.registry import BatchTracker, CausalEstimator, EstimatorSpec
from estim.ballistic.sensors import PixelModel, PointModel
from estim.ballistic.tracker import Tracker

__all__ = [
    "TimeOffsets",
    "BATCH_METHODS",
    "ONLINE_METHODS",
    "Backend",
    "BallisticEstimate",
    "BallisticModel",
    "BatchTracker",
    "BounceModel",
    "DEFAULT_G",
    "CausalEstimator",
    "Crossing",
    "EstimatorSpec",
    "Gater",
    "Initiator",
    "LinearBounce",
    "Motion",
    "OnlineTracker",
    "OutlierPolicy",
    "ParamLayout",
    "ParamPrior",
    "PhysicalBounce",
    "PixelModel",
    "PointModel",
    "RestartPolicy",
    "Restarts",
    "Table",
    "TrackBound",
    "Tracker",
    "crlb_crossing",
    "crlb_time_offsets",
    "crlb_track",
    "estimate_ballistic",
]
