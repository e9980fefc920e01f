"""One gravity: the flights take `g` from ModelConfig (default the library's DEFAULT_G) into every fit
and rollout, and the library's estimators get the flights' priors as a ParamPrior."""

from __future__ import annotations

import numpy as np
import pytest

from estim.ballistic import ParamPrior
from estim.ballistic.motion import DEFAULT_G
from estim.ballistic.motion.bounce import LinearBounce
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from estim.flights.benchmark import learn_fold_priors
from estim.flights.predictor import joint_prior
from estim.flights.priors import ModelConfig
from estim.flights.rollout import rollout


def test_model_config_gravity():
    assert ModelConfig().g == DEFAULT_G and ModelConfig().name == "full"
    assert ModelConfig(g=9.81).name == "g = 9.81 m/s^2"
    with pytest.raises(InvalidInputError, match="g"):
        ModelConfig(g=-1.0)
    with pytest.raises(InvalidInputError, match="spin"):
        ModelConfig(spin=1)


@pytest.mark.parametrize("g", [DEFAULT_G, 9.81, 3.7])
def test_rollout_falls_with_the_given_gravity(g):
    """A ball dropped from rest onto a level table: it meets the contact plane at sqrt(2 h / g)."""
    table = Table.level(0.0, (np.inf, np.inf))  # contact plane: a ball radius (20 mm) up
    out = rollout(np.array([[0.0, 0.0, 0.52, 0.0, 0.0, 0.0]]), np.zeros((1, 4)), table, LinearBounce.physical(0.9, 0.3),
                  z_cross_m=0.25, k_magnus=0.0, g=g)
    assert out.t_bounce_s[0] == pytest.approx(np.sqrt(2 * 0.5 / g), abs=1e-12)


def test_prepared_fits_and_config_must_share_gravity(tt_prep):
    assert tt_prep.g == DEFAULT_G
    with pytest.raises(InvalidInputError, match="g = 9.81"):
        learn_fold_priors(tt_prep, 0, 20, ModelConfig(g=9.81))


def test_joint_prior_is_the_flights_prior(tt_prep):
    """The library's estimators get the learned prior whole: its mean and its full covariance."""
    from estim.ballistic.models import ParamLayout

    priors = learn_fold_priors(tt_prep, 0, 20, ModelConfig())
    v0 = np.array([0.5, 4.0, 1.2])
    mean, cov = priors.theta_prior_world(v0)
    p = joint_prior(priors, v0)
    assert isinstance(p, ParamPrior)
    both = ParamLayout(drag=True, spin=True)
    np.testing.assert_allclose(p.mean(both), mean, rtol=1e-12)
    np.testing.assert_allclose(p.cov(both), 0.5 * (cov + cov.T), rtol=1e-12)
    assert abs(p.cov(both)[0, 1:]).max() > 0                   # the drag-spin correlations are kept
    np.testing.assert_allclose(p.cov(ParamLayout(spin=True)), cov[1:, 1:], rtol=1e-12)
    assert p.drag_std_per_m == pytest.approx(np.sqrt(cov[0, 0]))
