"""Real ball flights: drag, Magnus spin, a bounce on a fitted table, priors learned from other shots.

The table-tennis benchmark (``estim flights table-tennis``): 167 real shots at 125 Hz
(`estim.io.flights`), predicted from their first frames past the first bounce to the rising
crossing of z = 250 mm, beside three published predictors.

The flight physics is `estim.ballistic.motion` (gravity `ModelConfig.g`, default
`estim.ballistic.motion.DEFAULT_G`); this package holds what is about measured flights.
The table and the bounce map are the library's (`estim.ballistic.motion.table.Table` fitted to
the training bounces, `estim.ballistic.motion.bounce.LinearBounce` learned from them; the
latter re-exported here). Modules, one job each: `ball` (the ball's constants, the physics
with them), `rollout` (a batch through the bounce to the crossing),
`events` (bounce and crossing of a measured flight), `batch_lm` (many small solves at once),
`whole_flight` (fits of training shots), `priors` (empirical Bayes), `calibration` (how
window fits miss), `predictor` (MAP in GTSAM / vectorised LM, the library's filterpy UKF,
unscented propagation), `benchmark` (5-fold CV, scores, JSON). Its Rerun recording is
`estim.recording.flights`.
"""

from estim.ballistic.motion.bounce import LinearBounce
from estim.flights.benchmark import (
                                     BenchmarkResult,
                                     Prepared,
                                     format_report,
                                     prepare,
                                     run_ablations,
                                     run_benchmark,
                                     to_json,
)
from estim.flights.events import CROSSING_Z_M, measured_events
from estim.flights.predictor import CrossingPrediction, predict_crossing
from estim.flights.priors import ABLATIONS, FlightPriors, ModelConfig

__all__ = [
    "ABLATIONS", "CROSSING_Z_M", "BenchmarkResult", "CrossingPrediction", "FlightPriors", "LinearBounce",
    "ModelConfig", "Prepared", "format_report", "measured_events", "predict_crossing", "prepare",
    "run_ablations", "run_benchmark", "to_json",
]
