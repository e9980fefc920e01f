"""Real ball flights: drag, Magnus spin, a bounce on a fitted table, priors learned from other shots.

The table-tennis benchmark (``estim flights table-tennis``): 167 real shots at 125 Hz
(`estim.io.flights`), predicted from their first frames past the first bounce to the rising
crossing of z = 250 mm, beside three published predictors. The same on any file of recorded
flights (``estim flights evaluate``; ``learn`` and ``predict`` with a priors file): any rate,
uneven stamps, any origin, yaw and table height, with the file's z up (docs/flights.md).

The flight physics is `estim.ballistic.motion` (gravity `ModelConfig.g`, default
`estim.ballistic.motion.DEFAULT_G`); this package holds what is about measured flights.
The table and the bounce map are the library's (`estim.ballistic.motion.table.Table` fitted to
the training bounces, `estim.ballistic.motion.bounce.LinearBounce` learned from them; the
latter re-exported here). Modules, one job each: `ball` (the ball's constants, the physics
with them), `rollout` (a batch through the bounce to the crossing),
`events` (the table found from the bounces, bounce and crossing of a measured flight),
`batch_lm` (many small solves at once), `whole_flight` (fits of training shots), `priors`
(empirical Bayes), `calibration` (how window fits miss), `predictor` (MAP in GTSAM /
vectorised LM, the library's filterpy UKF, unscented propagation), `benchmark` (k-fold CV,
scores, JSON), `priors_file` (learned priors as a versioned file), `labs` (the data as
another lab would record it: frame, rate, stamps). Its Rerun recording is
`estim.recording.flights`.
"""

from estim.ballistic.motion.bounce import LinearBounce
from estim.flights.benchmark import (
    BenchmarkResult,
    Prepared,
    assign_folds,
    format_report,
    given_table,
    learn_priors,
    predict_all,
    prepare,
    run_ablations,
    run_benchmark,
    to_json,
    with_folds,
)
from estim.flights.events import CROSSING_Z_M, find_table, measured_events
from estim.flights.predictor import CrossingPrediction, predict_crossing
from estim.flights.priors import ABLATIONS, FlightPriors, ModelConfig
from estim.flights.priors_file import SavedPriors, load_priors, save_priors

__all__ = [
    "ABLATIONS", "CROSSING_Z_M", "BenchmarkResult", "CrossingPrediction", "FlightPriors", "LinearBounce",
    "ModelConfig", "Prepared", "SavedPriors", "assign_folds", "find_table", "format_report", "given_table",
    "learn_priors", "load_priors", "measured_events", "predict_all", "predict_crossing", "prepare",
    "run_ablations", "run_benchmark", "save_priors", "to_json", "with_folds",
]
