"""The table-tennis side of the catch loop (`sim.catch`): the world with its table, the arm's
stand behind the far end, the bounce estimators and the true crossing after the bounce.

On a scenario with a ``[table]`` the loop throws strokes (`StrokeDistribution.sample_release`),
in a `TableTennisWorld` (table, net, the spinning ball and its bounce), with the arm standing
behind the hitting plane (`sim.robot.table_tennis`). Its estimators must track through the
bounce (``*_bounce`` names); they are configured as `estim compare` configures them on a
table (`sim.table_tennis.compare.estimator_options`: the Magnus constant, drag and spin estimated
with `prior_of`, the scenario's table and its bounce). The true crossing of the hitting
plane, after the bounce, is the world's own: the same stroke simulated in a world without
the arm (`true_flight`).
"""

from __future__ import annotations

import math

import numpy as np

from estim.ballistic import registry
from estim.ballistic.crossing import Crossing
from estim.errors import InvalidInputError
from estim.typing import FloatArray
from sim.generate import PHYSICS_HZ
from sim.robot.table_tennis import table_tennis_ready_pose, table_tennis_T_world_base
from sim.scenario import Scenario
from sim.table_tennis.world import TableTennisFlight, TableTennisWorld

BEST_TABLE_ESTIMATOR = "ukf_drag_spin_bounce"


def has_table(scenario: Scenario) -> bool:
    """Whether `scenario` is a table-tennis one (it has a ``[table]``)."""
    return scenario.table_spec is not None


def table_estimators() -> tuple[str, ...]:
    """The registered estimators that track through a bounce (``*_bounce``)."""
    return tuple(n for n in registry.names() if registry.parse(n).bounce)


def check_table_estimator(scenario: Scenario, name: str) -> None:
    """Refuse an estimator that cannot track through the bounce on a table scenario."""
    if has_table(scenario) and not registry.parse(name).bounce:
        raise InvalidInputError(f"scenario {scenario.name!r} has a table: the ball bounces before the hitting "
                                f"plane, so the estimator must track through the bounce (a *_bounce name, e.g. "
                                f"{BEST_TABLE_ESTIMATOR}), got {name!r}")


def make_table_tracker(scenario: Scenario, name: str) -> registry.CausalEstimator:
    """A fresh tracker `name` on a table scenario, configured as `estim compare` configures it
    there (`sim.table_tennis.compare.estimator_options`): the ball's Magnus constant, drag and spin
    estimated with `prior_of` where the name says so (the ball's drag constant otherwise), the
    scenario's table and its bounce."""
    from sim.table_tennis.compare import estimator_options

    check_table_estimator(scenario, name)
    spec = registry.parse(name)
    opts = estimator_options(scenario)
    return spec.make_tracker(scenario.rig, sigma_px=opts["sigma_px"], g=opts["g"],
                             drag=None if spec.estimate_drag else scenario.ball.drag_k_per_m,
                             magnus_k=opts["magnus_k"], bounce=opts["bounce"], prior=opts["prior"])


def make_table_world(scenario: Scenario, render: bool) -> TableTennisWorld:
    """The scenario's `TableTennisWorld`, with its cameras when `render`."""
    return TableTennisWorld(scenario.ball, scenario.table_spec, scenario.rig if render else None, g=scenario.g,
                            min_physics_hz=PHYSICS_HZ, lighting=scenario.render.lighting)


def arm_stand(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """T_world_base (4, 4) and the ready joints (6,) [rad] of the arm behind the hitting plane."""
    plane = scenario.catch_plane
    n = np.asarray(plane.normal, dtype=float)
    if not np.allclose(np.abs(n), [0.0, 1.0, 0.0], atol=1e-9):
        raise InvalidInputError(f"the arm stands behind a hitting plane y = const; scenario {scenario.name!r} has "
                                f"a plane with normal {n.tolist()}")
    y = float(plane.point[1])
    return table_tennis_T_world_base(y), table_tennis_ready_pose(y)


def _crossing_of(flight: TableTennisFlight) -> Crossing | None:
    """The world's crossing of the hitting plane as a `Crossing` (zero covariance); None if none."""
    if not math.isfinite(flight.t_plane_s):
        return None
    k = int(np.searchsorted(flight.t_s, flight.t_plane_s))  # the first frame after the crossing
    v = flight.v_world[max(k - 1, 0)]
    return Crossing(float(flight.t_plane_s), np.array(flight.p_plane_world, dtype=float), np.asarray(v, float),
                    np.zeros((3, 3)), 0.0, np.zeros((4, 4)))


def true_flight(scenario: Scenario, p0_world: FloatArray, v0_world: FloatArray,
                spin_radps: FloatArray) -> tuple[Crossing | None, TableTennisFlight]:
    """The stroke in the scenario's world without the arm: its crossing of the hitting plane
    (after the bounce; None if it never gets there) and the flight."""
    with make_table_world(scenario, render=False) as world:
        flight = world.throw(p0_world, v0_world, scenario.frame_period_s, scenario.n_frames, render=False,
                             spin_radps=spin_radps, plane=scenario.catch_plane)
    return _crossing_of(flight), flight
