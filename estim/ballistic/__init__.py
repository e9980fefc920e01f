"""Ballistic state estimation, composed: sensors x motion models x backends.

Rooms by role:

- `sensors/` -- measurement models, each written once: `PixelModel` (n cameras),
  `PointModel` (3-D points): h, H, R, gtsam factors;
- `models` -- the motion model (gravity, drag, Magnus spin) and augmented
  parameter layouts; `priors` -- priors of estimated parameters;
- `init` -- the one consensus initialiser; `gating` -- the one outlier policy;
  `tracking` -- the causal driver every online backend shares;
- `backends/` -- filterpy filters (`kalman`, `filter_tracker`), GTSAM smoothing
  (`factor_graph`, `smoother`); `baselines` -- the thesis's method and "lsq";
- `estimate` (the `BallisticEstimate` value), `crossing` (plane crossings with
  covariance), `crlb` (the Cramér-Rao bound);
- `api` (`estimate_ballistic`, `OnlineTracker`), `registry` (estimators by
  name, the `Tracker` protocol).
"""

from estim.ballistic.api import BATCH_METHODS, ONLINE_METHODS, OnlineTracker, estimate_ballistic
from estim.ballistic.crlb import crlb_crossing
from estim.ballistic.crossing import Crossing
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import ParamPrior
from estim.ballistic.registry import BatchTracker, EstimatorSpec, Tracker
from estim.ballistic.sensors import PixelModel, PointModel

__all__ = [
    "BATCH_METHODS",
    "ONLINE_METHODS",
    "BallisticEstimate",
    "BallisticModel",
    "BatchTracker",
    "Crossing",
    "EstimatorSpec",
    "OnlineTracker",
    "OutlierPolicy",
    "ParamLayout",
    "ParamPrior",
    "PixelModel",
    "PointModel",
    "Tracker",
    "crlb_crossing",
    "estimate_ballistic",
]
