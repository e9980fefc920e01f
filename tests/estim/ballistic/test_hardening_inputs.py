"""Hostile arguments to the motion model, the bounds, the table and the spin: refused with
`InvalidInputError` naming the argument, while valid ones give the answers they gave before."""

from __future__ import annotations

import math

import numpy as np
import pytest

import estim
from estim.ballistic.api import _spin_vector
from estim.ballistic.crossing import MAX_HORIZON_S
from estim.ballistic.models import DRAG_LAYOUT, MAX_PROPAGATION_S, BallisticModel, ParamLayout
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError

X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)

NOT_A_NUMBER = [None, "1.5", "", True, np.bool_(False), 1 + 2j, [[1.0]], [1.0, 2.0], np.array([1.0, 2.0]),
                object(), math.nan, math.inf, -math.inf]
NOT_A_NUMBER_IDS = ["None", "str", "empty-str", "bool", "np.bool", "complex", "nested-list", "list2", "array2",
                    "object", "nan", "inf", "-inf"]


# ---------------------------------------------------------------------- BallisticModel
@pytest.mark.parametrize(("kw", "name"), [
    ({"max_step_s": 1e-300}, "max_step_s"), ({"max_step_s": 0.0}, "max_step_s"), ({"max_step_s": 1.0}, "max_step_s"),
    ({"max_step_s": math.nan}, "max_step_s"), ({"max_step_s": "0.01"}, "max_step_s"),
    ({"drag_k_per_m": 1e308}, "drag_k_per_m"), ({"drag_k_per_m": 11.0}, "drag_k_per_m"),
    ({"drag_k_per_m": -0.1}, "drag_k_per_m"), ({"drag_k_per_m": math.inf}, "drag_k_per_m"),
    ({"spin_radps": ["0", "50", "10"]}, "spin_radps"), ({"spin_radps": [True, False, True]}, "spin_radps"),
    ({"spin_radps": [0.0, 1j, 0.0]}, "spin_radps"), ({"spin_radps": [[1.0, 2.0], [3.0]]}, "spin_radps"),
    ({"spin_radps": (0.0, math.nan, 0.0)}, "spin_radps"),
], ids=lambda v: repr(v)[:30])
def test_model_parameters_refused(kw, name):
    with pytest.raises(InvalidInputError, match=name):
        BallisticModel(**kw)


def test_model_with_drag_and_spin_are_checked():
    with pytest.raises(InvalidInputError, match="drag_k_per_m"):
        BallisticModel().with_drag("0.1")
    with pytest.raises(InvalidInputError, match="spin_radps"):
        BallisticModel().with_spin(["0", "1", "2"])
    assert BallisticModel().with_drag(0.12).drag_k_per_m == 0.12
    assert BallisticModel().with_spin(np.array([0.0, 50.0, 10.0])).spin_radps == (0.0, 50.0, 10.0)


@pytest.mark.parametrize("model", [BallisticModel(), BallisticModel(drag_k_per_m=0.12)], ids=["gravity", "drag"])
@pytest.mark.parametrize("dt", NOT_A_NUMBER + [1e308, -1e308, MAX_PROPAGATION_S * 1.01],
                         ids=NOT_A_NUMBER_IDS + ["huge", "-huge", "past-horizon"])
def test_propagate_refuses_a_bad_dt(model, dt):
    with pytest.raises(InvalidInputError, match="dt_s"):
        model.propagate(X0, dt)


@pytest.mark.parametrize("dt", [True, "0.1", math.nan, 1e308], ids=["bool", "str", "nan", "huge"])
def test_every_propagation_refuses_a_bad_dt(dt):
    model = BallisticModel(drag_k_per_m=0.12, table=Table.level(0.0))
    x7 = np.append(X0, 0.12)
    calls = [lambda: model.propagate_state(X0, dt), lambda: model.propagate_state_jacobian(x7, dt, DRAG_LAYOUT),
             lambda: model.propagate_with_jacobian(X0, dt), lambda: model.bounce_events(X0, dt)]
    for call in calls:
        with pytest.raises(InvalidInputError, match="dt_s"):
            call()


@pytest.mark.parametrize("spans", [[0.1, math.nan], [0.1, 1e308], ["0.1", "0.2"], [True, False]],
                         ids=["nan", "huge", "text", "bools"])
def test_batch_and_trajectory_refuse_bad_spans(spans):
    model = BallisticModel(drag_k_per_m=0.12)
    with pytest.raises(InvalidInputError, match="dt_s"):
        model.propagate_state_jacobian_batch(np.repeat(X0[None], 2, axis=0), spans)
    with pytest.raises(InvalidInputError, match="t_rel_s"):
        model.trajectory(X0, spans)


def test_an_unstable_rk4_result_is_refused_naming_the_step():
    fast = np.array([0.0, 0.0, 1.0, 100.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="max_step_s"):
        BallisticModel(drag_k_per_m=10.0).propagate(fast, 1.0)
    with pytest.raises(InvalidInputError, match="max_step_s"):
        BallisticModel(drag_k_per_m=10.0).propagate_with_jacobian(fast, 1.0)
    assert np.isfinite(BallisticModel(drag_k_per_m=10.0, max_step_s=1e-3).propagate(fast, 1.0)).all()


def test_the_propagation_horizon_covers_the_crossing_search():
    """A crossing search runs to MAX_HORIZON_S from a state up to MAX_HORIZON_S before the first frame."""
    assert MAX_PROPAGATION_S > 2.0 * MAX_HORIZON_S + 0.1


# the answers of the model before its arguments were checked (x0 of the thesis throw)
PROPAGATED = {
    "gravity": ({}, [-2.3314663406, -0.5828665833, 1.7153210000000003, -6.30126038, -1.57531509,
                     0.11660000000000004],
                [1.2602520760000002, 0.31506301800000003, 0.05359999999999995, -6.30126038, -1.57531509, 5.714]),
    "drag": ({"drag_k_per_m": 0.12},
             [-2.029527847234126, -0.5073819601981171, 1.590714673190007, -4.835632385947949, -1.2089080926499516,
              -0.34379291953814595],
             [1.3963810018345368, 0.3490952493506169, -0.042126563870118955, -7.801217758342582, -1.9503044333954414,
              6.845442095979026]),
    "drag-spin": ({"drag_k_per_m": 0.12, "magnus_k": 1e-3, "spin_radps": (0.0, 50.0, 10.0)},
                  [-2.0216749958609936, -0.5110115930711161, 1.6086571791957156, -4.80759511028527,
                   -1.227244739554837, -0.254440477973718],
                  [1.4017237272352057, 0.34763954351413384, -0.03485990114367615, -7.862012924630094,
                   -1.9345140671944683, 6.76672014445593]),
}


@pytest.mark.parametrize("case", list(PROPAGATED))
def test_valid_spans_give_the_same_states(case):
    kw, ahead, back = PROPAGATED[case]
    model = BallisticModel(**kw)
    for dt in (0.37, np.float64(0.37), np.array(0.37)):
        np.testing.assert_allclose(model.propagate(X0, dt), ahead, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(model.propagate(X0, -0.2), back, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(model.propagate(np.stack([X0, X0]), 0.37), [ahead, ahead], rtol=1e-13, atol=1e-13)
    assert np.array_equal(model.propagate(X0, 1), model.propagate(X0, 1.0))      # an int is a number of seconds
    np.testing.assert_allclose(model.propagate_state_jacobian(X0, 0.37)[0], ahead, rtol=1e-13, atol=1e-13)


def test_a_bounce_gives_the_same_state():
    model = BallisticModel(drag_k_per_m=0.12, table=Table.level(0.0))
    np.testing.assert_allclose(model.propagate(np.r_[0.0, 0.0, 0.3, 1.0, 0.0, -2.0], 0.4),
                               [0.2715403602565507, 0.0, 0.36562840955988923, 0.551239785133849, 0.0,
                                -0.23554312175002085], rtol=1e-13, atol=1e-13)
    states, _ = model.trajectory(X0, np.array([0.1, -0.1]), ParamLayout(), jacobian=False)
    np.testing.assert_allclose(states, [model.propagate(X0, 0.1), model.propagate(X0, -0.1)], rtol=1e-12)


# ---------------------------------------------------------------------- the bounds
@pytest.mark.parametrize("t_state", NOT_A_NUMBER[1:], ids=NOT_A_NUMBER_IDS[1:])    # None: t_s[0]
@pytest.mark.parametrize("bound", ["crlb_crossing", "crlb_track", "crlb_time_offsets"])
def test_bounds_refuse_a_bad_t_state(rig, bound, t_state):
    args = (rig, T, X0, 0.5) + ((PLANE,) if bound == "crlb_crossing" else ())
    with pytest.raises(InvalidInputError, match="t_state_s"):
        getattr(estim, bound)(*args, t_state_s=t_state)


@pytest.mark.parametrize("detected", [np.full((20, 2), "yes"), np.ones((20, 2), int), np.ones((20, 2)),
                                      [[True, False]] * 19 + [[True]], np.ones((20, 3), bool), np.ones(20, bool)],
                         ids=["text", "ints", "floats", "ragged", "wrong-shape", "one-column"])
def test_bounds_refuse_a_bad_detected(rig, detected):
    with pytest.raises(InvalidInputError, match="detected"):
        estim.crlb_crossing(rig, T, X0, 0.5, PLANE, detected=detected)
    with pytest.raises(InvalidInputError, match="detected"):
        estim.crlb_time_offsets(rig, T, X0, 0.5, detected=detected, time_offset_sd_s=0.02)


@pytest.mark.parametrize(("t", "t_state"), [(T * 1000.0, None), (T, 30.0), (T * 1e300 + 1e300, None),
                                            (T, 1e300), (np.r_[0.0, 2 * MAX_HORIZON_S], None)],
                         ids=["milliseconds", "state-far", "huge", "state-huge", "over-horizon"])
def test_bounds_refuse_times_past_the_horizon(rig, t, t_state):
    for bound in ("crlb_track", "crlb_time_offsets"):
        with pytest.raises(InvalidInputError, match="t_s reaches .* are the times in seconds"):
            getattr(estim, bound)(rig, t, X0, 0.5, t_state_s=t_state)


def test_bounds_give_the_same_answers(rig):
    """The values of the bounds before their arguments were checked; a time as an int or numpy
    float, and a detected list of booleans, are as good as the float and the array."""
    det = np.ones((20, 2), bool)
    det[5:9, 1] = False
    for t0 in (0.0, 0, np.float64(0.0)):
        c = estim.crlb_crossing(rig, T, X0, 0.5, PLANE, drag_k_per_m=0.02, detected=det, t_state_s=t0)
        assert c.t_s == pytest.approx(0.492146564777784, rel=1e-12)
        np.testing.assert_allclose(c.p_world, [-3.0000000000311524, -0.7499999976273121, 1.6210484352167331],
                                   rtol=1e-12)
        np.testing.assert_allclose(np.diag(c.cov_p)[1:], [7.755261033566086e-07, 3.302574661466588e-06], rtol=1e-9)
    assert estim.crlb_track(rig, T, X0, 0.5, t_state_s=0.03).rmse_m == pytest.approx(0.0029932843593056258, rel=1e-9)
    off = estim.crlb_time_offsets(rig, T, X0, 0.5, detected=det.tolist(), t_state_s=0.0, time_offset_sd_s=0.02)
    assert off[1, 1] == pytest.approx(5.1655606904081585e-08, rel=1e-9)


# ---------------------------------------------------------------------- the table
NOT_COORDINATES = [["0", "0", "0.76"], [True, False, True], [0.0, 0.0, 1 + 1j], [[0.0, 0.0], [1.0]]]
NOT_COORDINATES_IDS = ["text", "bools", "complex", "ragged"]


@pytest.mark.parametrize("point", NOT_COORDINATES, ids=NOT_COORDINATES_IDS)
def test_table_refuses_a_bad_point(point):
    with pytest.raises(InvalidInputError, match="point_m"):
        Table(point, [0.0, 0.0, 1.0])


@pytest.mark.parametrize("normal", NOT_COORDINATES, ids=NOT_COORDINATES_IDS)
def test_table_refuses_a_bad_normal_and_length_axis(normal):
    with pytest.raises(InvalidInputError, match="normal"):
        Table(np.zeros(3), normal)
    with pytest.raises(InvalidInputError, match="length_axis"):
        Table(np.zeros(3), [0.0, 0.0, 1.0], length_axis=normal)


@pytest.mark.parametrize("points", [
    np.full((4, 3), "0.76"), np.ones((4, 3), bool), np.array([[-1.37, -0.76, 0.76]] * 4) + 1j,
    [[0.0, 0.0, 0.76], [1.0, 0.0], [0.0, 1.0, 0.76]], [[0.0, 0.0, 0.76], [1.0, 0.0, math.nan], [0.0, 1.0, 0.76]],
    np.zeros(3),
], ids=["text", "bools", "complex", "ragged", "nan", "one-point"])
def test_table_fit_refuses_bad_points(points):
    with pytest.raises(InvalidInputError, match="points_m"):
        Table.fit(points)


@pytest.mark.parametrize("p", [["1", "2", "3"], [True, False, True], [1.0, 2.0, 3j], [1.0, 2.0], 1.0,
                               np.zeros((4, 2))], ids=["text", "bools", "complex", "short", "scalar", "n-by-2"])
def test_table_point_methods_refuse_bad_points(p):
    table = Table.level(0.76)
    for method in (table.gap, table.to_table, table.on_table):
        with pytest.raises(InvalidInputError, match="p_world"):
            method(p)
    with pytest.raises(InvalidInputError, match="p_table"):
        table.to_world(p)


@pytest.mark.parametrize("margin", NOT_A_NUMBER + [-0.01], ids=NOT_A_NUMBER_IDS + ["negative"])
def test_on_table_refuses_a_bad_margin(margin):
    with pytest.raises(InvalidInputError, match="margin_m"):
        Table.level(0.0).on_table(np.r_[0.1, 0.1, 0.0], margin)


def test_table_gives_the_same_answers():
    table = Table.level(0.0)
    np.testing.assert_allclose(table.gap(np.array([[0.1, 0.2, 0.5], [1.0, 2.0, 0.02]])), [0.48, 0.0], atol=1e-15)
    assert table.on_table([0.78, 0.1, 0.0]) is False
    assert table.on_table([0.78, 0.1, 0.0], 0.05) is True
    assert table.on_table(np.array([0.78, 0.1, 0.0]), 0) is False                              # an int margin
    assert table.on_table([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]).tolist() == [True, False]
    assert table.on_table([math.nan, 0.0, 0.0]) is False                                       # a missing point
    tilted = Table(np.r_[0.1, 0.2, 0.76], np.r_[0.05, 0.0, 1.0])
    np.testing.assert_allclose(tilted.to_table(np.r_[1.0, 2.0, 3.0]), [0.7870168430357416, 1.8, 2.2821490943358755],
                               rtol=1e-12)
    np.testing.assert_allclose(tilted.to_world(tilted.to_table([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0], rtol=1e-12)
    fit = Table.fit([[-1.37, -0.76, 0.76], [1.37, -0.76, 0.77], [1.37, 0.76, 0.76], [-1.37, 0.76, 0.75]])
    np.testing.assert_allclose(fit.point_m, [0.0, 0.0, 0.76], atol=1e-12)
    np.testing.assert_allclose(fit.normal, [-0.0036495317518583656, 0.006578761184271031, 0.9999717000091916],
                               rtol=1e-12)
    assert Table([0, 0, 1], [0, 0, 2]).normal.tolist() == [0.0, 0.0, 1.0]          # integers are numbers


# ---------------------------------------------------------------------- the known spin
@pytest.mark.parametrize("spin", [[[1.0, 2.0], [3.0]], [[1.0], [2.0, 3.0], [4.0]], [True, 50.0, 10.0],
                                  ["0", "50", "10"], [0.0, 50j, 10.0], [0.0, 50.0], [0.0, math.nan, 1.0]],
                         ids=["ragged", "ragged3", "bool", "text", "complex", "short", "nan"])
def test_spin_refused(spin):
    with pytest.raises(InvalidInputError, match="spin"):
        _spin_vector(spin)


def test_spin_and_drag_refused_through_estimate_ballistic(rig):
    track = estim.StereoTrack(T, rig.project(BallisticModel().trajectory(X0, T, jacobian=False)[0][:, :3]))
    with pytest.raises(InvalidInputError, match="spin"):
        estim.estimate_ballistic(rig, track, "ukf", sigma_px=0.5, spin=[[1.0, 2.0], [3.0]], magnus_k=1e-3)
    with pytest.raises(InvalidInputError, match="drag"):
        estim.estimate_ballistic(rig, track, "ekf", sigma_px=0.5, drag=1e308)
    assert _spin_vector(np.array([0.0, 50.0, 10.0])) == (0.0, 50.0, 10.0)
    assert _spin_vector([0, 50, 10]) == (0.0, 50.0, 10.0)
