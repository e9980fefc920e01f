"""Evaluating estimators: every estimator on the same throws, against the truth and the bound.

`compare_estimators` runs `Contender`s (registry specs, with the constants they
are given) causally on `TrueThrow`s and returns a `Comparison`. It is
`evaluate_throw` per throw (a pure function of the throw: throws may be spread
over workers) followed by `summarise`. `causal` holds
the frame-by-frame prediction loop, `results` the values and their JSON. The
per-run statistics (RMSE, NEES and its chi-square interval, efficiency) are
`estim.metrics`. Nothing here simulates: `sim.compare` makes the throws.
"""

from estim.evaluation.causal import CausalRun, Prediction, predict, run_causally
from estim.evaluation.compare import (
    THESIS_FIRST_SAMPLE,
    Contender,
    RowOutcome,
    Setup,
    TrueThrow,
    compare_estimators,
    default_contenders,
    evaluate_throw,
    summarise,
    truth_crossing,
)
from estim.evaluation.results import Comparison, EstimatorResult, ThrowPredictions, write_json

__all__ = [
    "THESIS_FIRST_SAMPLE",
    "CausalRun",
    "Comparison",
    "Contender",
    "EstimatorResult",
    "Prediction",
    "RowOutcome",
    "Setup",
    "ThrowPredictions",
    "TrueThrow",
    "compare_estimators",
    "default_contenders",
    "evaluate_throw",
    "predict",
    "run_causally",
    "summarise",
    "truth_crossing",
    "write_json",
]
