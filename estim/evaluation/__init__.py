"""Evaluating estimators: every metric, statistic and harness of estim in one package.

`metrics` holds the per-run quantities (RMSE, NEES and NIS with their chi-square
intervals, Mahalanobis distances, efficiency against the bound, errors in a
plane, the crossing error); `stats` the statistics over runs (Wilson intervals of
rates, bootstrap and paired-bootstrap intervals, the coverage of a Gaussian
region, summaries); `sweep` the statistics of a design sweep's grid points.

`compare_estimators` runs `Contender`s (registry specs, with the constants they
are given) causally on `TrueThrow`s and returns a `Comparison`. It is
`evaluate_throw` per throw (a pure function of the throw: throws may be spread
over workers) followed by `summarise`. `causal` holds
the frame-by-frame prediction loop, `results` the values and their JSON.
Nothing here simulates: `sim.compare` makes the throws.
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
from estim.evaluation.metrics import (
    ChiSquareCheck,
    chi2_mean_interval,
    consistency,
    crossing_error_m,
    efficiency,
    in_plane,
    in_plane_covariance,
    mahalanobis2,
    nees,
    nis,
    rmse,
)
from estim.evaluation.results import Comparison, EstimatorResult, ThrowPredictions, write_json
from estim.evaluation.stats import (
    Z_95,
    bootstrap_distribution,
    bootstrap_interval,
    bootstrap_rmse_interval,
    coverage,
    paired_bootstrap,
    region_radius2,
    summary_stats,
    wilson_interval,
)

__all__ = [
    "THESIS_FIRST_SAMPLE",
    "Z_95",
    "CausalRun",
    "ChiSquareCheck",
    "Comparison",
    "Contender",
    "EstimatorResult",
    "Prediction",
    "RowOutcome",
    "Setup",
    "ThrowPredictions",
    "TrueThrow",
    "bootstrap_distribution",
    "bootstrap_interval",
    "bootstrap_rmse_interval",
    "chi2_mean_interval",
    "compare_estimators",
    "consistency",
    "coverage",
    "crossing_error_m",
    "default_contenders",
    "efficiency",
    "evaluate_throw",
    "in_plane",
    "in_plane_covariance",
    "mahalanobis2",
    "nees",
    "nis",
    "paired_bootstrap",
    "predict",
    "region_radius2",
    "rmse",
    "run_causally",
    "summarise",
    "summary_stats",
    "truth_crossing",
    "wilson_interval",
    "write_json",
]
