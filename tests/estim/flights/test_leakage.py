"""No test-fold leakage: a fold's priors are the same when its own shots are removed or perturbed."""

from __future__ import annotations

import dataclasses

import numpy as np

from estim.flights.benchmark import learn_fold_priors, prepare
from estim.flights.priors import ModelConfig
from estim.io.flights import Shot
from estim.tracks import PointTrack

FOLD = 2
N_FRAMES = 20


def _arrays(p):
    return {"theta_mean": p.theta_mean, "theta_cov": p.theta_cov, "sigma_m": p.sigma_m, "table": np.r_[p.table.point_m, p.table.normal],
            "a_v": p.bounce.a_v, "a_w": p.bounce.a_w, "cov_v_out": p.bounce.cov_v_out,
            "offset": p.theta_offset_b, "cov_scale": np.array(p.cov_scale), "k_out": np.array(p.k_out_per_m)}


def _assert_same(a, b):
    """Equal to the solver's tolerance (1e-7 of each quantity's scale): the batched whole-flight
    fits add the same numbers in an order that depends on the batch (its padding), and a last-bit
    difference can stop Levenberg-Marquardt one step earlier; a leak moves them by far more."""
    assert a.shot_ids == b.shot_ids
    for (name, x), y in zip(_arrays(a).items(), _arrays(b).values(), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-7, atol=1e-7 * np.abs(x).max(), err_msg=name)


def test_priors_ignore_the_test_fold(tt_data, tt_prep):
    base = learn_fold_priors(tt_prep, FOLD, N_FRAMES, ModelConfig())
    assert not any(tt_data.shot(s).cv_fold == FOLD for s in base.shot_ids)
    # removed: the test fold's shots are not even loaded
    removed = prepare(tt_data, [s for s in tt_prep.shots if s.cv_fold != FOLD])
    _assert_same(base, learn_fold_priors(removed, FOLD, N_FRAMES, ModelConfig()))
    # perturbed: the test fold's flights moved by 5 cm and its noise changed
    rng = np.random.default_rng(0)
    shots = []
    for s in tt_prep.shots:
        if s.cv_fold == FOLD:
            p = s.track.p_world + 0.05 + rng.normal(0, 0.01, s.track.p_world.shape)
            s = dataclasses.replace(s, track=PointTrack(s.track.t_s, p))
        shots.append(s)
    perturbed = prepare(tt_data, shots)
    assert not np.array_equal(perturbed.fits[shots[-1].shot_id].x_in, tt_prep.fits[shots[-1].shot_id].x_in) \
        or shots[-1].cv_fold != FOLD
    _assert_same(base, learn_fold_priors(perturbed, FOLD, N_FRAMES, ModelConfig()))


def test_priors_change_with_the_training_shots(tt_prep):
    """The check above can fail: dropping one training shot does change the priors."""
    base = learn_fold_priors(tt_prep, FOLD, N_FRAMES, ModelConfig())
    drop = next(s.shot_id for s in tt_prep.shots if s.cv_fold != FOLD)
    fewer = dataclasses.replace(tt_prep, shots=tuple(s for s in tt_prep.shots if s.shot_id != drop))
    other = learn_fold_priors(fewer, FOLD, N_FRAMES, ModelConfig())
    assert np.abs(base.theta_mean - other.theta_mean).max() > 1e-3 * np.abs(base.theta_mean).max()
    assert isinstance(tt_prep.shots[0], Shot)
