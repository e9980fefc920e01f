"""Arguments of the flights benchmark and events of the wrong type or value get the library's
own `InvalidInputError`, naming the argument, never a raw AttributeError or ValueError."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.errors import InvalidInputError
from estim.flights.benchmark import (
    MAX_SHOTS,
    assign_folds,
    learn_fold_priors,
    learn_priors,
    predict_all,
    preparation_summary,
    run_ablations,
    run_benchmark,
)
from estim.flights.events import CROSSING_Z_M, measured_events


def _flight(n: int = 60, dt: float = 0.008) -> estim.PointTrack:
    """A ball falling to z = 0 (a bounce at frame 20) and rising through z = 0.25 after it."""
    t = np.arange(n) * dt
    tb = t[20]
    z = np.where(t <= tb, 0.02 + 0.5 * 9.81 * (tb - t) ** 2 + 2.0 * (tb - t),
                 0.02 + 3.0 * (t - tb) - 0.5 * 9.81 * (t - tb) ** 2)
    return estim.PointTrack(t, np.column_stack([0.1 * t, -1.4 + 5.0 * t, z]))


def test_measured_events_of_a_bounce_and_a_crossing():
    ev = measured_events(_flight())
    assert ev.status == "ok" and ev.bounce_index == 20
    assert ev.crossing_p_world[2] == pytest.approx(CROSSING_Z_M)
    for same in (np.float64(0.25), 0.25, np.array(0.25)):
        assert measured_events(_flight(), z_cross_m=same).crossing_t_s == ev.crossing_t_s
    assert measured_events(_flight(), z_cross_m=1).status == "no_z_e_crossing_after_bounce"  # an int, too high


@pytest.mark.parametrize("bad", [None, "0.25", "", True, 0.25j, [0.25], [[0.25]], np.array([0.25, 0.3]),
                                 object(), float("nan"), float("inf"), -float("inf")])
def test_measured_events_refuses_a_bad_crossing_height(bad):
    with pytest.raises(InvalidInputError, match="z_cross_m"):
        measured_events(_flight(), z_cross_m=bad)


@pytest.mark.parametrize("track", ["track", None, np.zeros((10, 3))])
def test_measured_events_refuses_what_is_no_track(track):
    with pytest.raises(InvalidInputError, match="track must be an estim.PointTrack"):
        measured_events(track)


def test_measured_events_refuses_what_is_no_table():
    with pytest.raises(InvalidInputError, match="table must be an estim Table"):
        measured_events(_flight(), table="z=0")


@pytest.mark.parametrize("n_shots", [10**30, MAX_SHOTS + 1, 2**63])
def test_assign_folds_refuses_a_count_beyond_any_file(n_shots):
    with pytest.raises(InvalidInputError, match="n_shots must be <="):
        assign_folds(n_shots)


def test_assign_folds_still_deals_out_shots():
    folds = assign_folds(12, 5, 3)
    assert sorted(np.bincount(folds)) == [2, 2, 2, 3, 3]


@pytest.mark.parametrize("call", [
    lambda p: learn_priors(p),
    lambda p: learn_fold_priors(p, 0),
    lambda p: run_benchmark(p),
    lambda p: predict_all(p, None),
    lambda p: run_ablations(p),
    lambda p: preparation_summary(p),
], ids=["learn_priors", "learn_fold_priors", "run_benchmark", "predict_all", "run_ablations",
        "preparation_summary"])
@pytest.mark.parametrize("prep", ["data", None, 3, object()])
def test_what_is_not_prepared_is_refused(call, prep):
    with pytest.raises(InvalidInputError, match="prep must be the Prepared of benchmark.prepare"):
        call(prep)


@pytest.mark.parametrize("config", ["lm", None, {"g": 9.81}])
def test_a_config_that_is_no_model_config_is_refused(tt_prep, config):
    with pytest.raises(InvalidInputError, match="config must be an estim.flights ModelConfig"):
        learn_priors(tt_prep, config=config)
    with pytest.raises(InvalidInputError, match="config must be an estim.flights ModelConfig"):
        run_benchmark(tt_prep, config=config)


@pytest.mark.parametrize("fold", ["0", 0.5, True, -1])
def test_a_bad_test_fold_is_refused(tt_prep, fold):
    with pytest.raises(InvalidInputError, match="fold"):
        learn_fold_priors(tt_prep, fold)


@pytest.mark.parametrize("folds, match", [("01", "folds must be a sequence"), (3, "folds must be a sequence"),
                                          ({0: 1}, "folds must be a sequence"), (["0"], r"folds\[0\]"),
                                          ([0, 1.5], r"folds\[1\]"), ([True], r"folds\[0\]")])
def test_bad_folds_are_refused(tt_prep, folds, match):
    with pytest.raises(InvalidInputError, match=match):
        run_benchmark(tt_prep, folds=folds, backend="lm")


@pytest.mark.parametrize("backend", [["lm"], None, 3, np.array(["lm", "ukf"])])
def test_a_backend_that_is_no_name_is_refused(tt_prep, backend):
    with pytest.raises(InvalidInputError, match="backend must be one of"):
        run_benchmark(tt_prep, backend=backend)


@pytest.mark.parametrize("names", ["full", 3, ["full", "bogus"], [None]])
def test_bad_ablation_names_are_refused(tt_prep, names):
    with pytest.raises(InvalidInputError, match="names must be"):
        run_ablations(tt_prep, names=names)
