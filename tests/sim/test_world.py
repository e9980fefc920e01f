"""The throw world: physics accuracy, determinism, ground contact, input checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import estim
from estim.errors import InvalidInputError
from sim.world import BallSpec, Flight, ThrowWorld

G = 9.82
PERIOD_S = 0.03  # the thesis's 33.33 Hz cameras
P0 = np.array([0.0, 0.0, 1.0])
_THETA, _PHI = np.deg2rad(30.0), np.arctan(4.0)
# eq. 4.7-4.9 (Lund 2002): the nominal release velocity
V0 = 7.5 * np.array([-np.cos(_THETA) * np.sin(_PHI), -np.cos(_THETA) * np.cos(_PHI), np.sin(_THETA)])

PING_PONG = BallSpec(diameter_m=0.04, mass_kg=0.0027, rgb=(255, 128, 0), drag_coefficient=0.5)


def exact_parabola(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([0.0, 0.0, -G])
    t = t_s[:, None]
    return P0 + V0 * t + 0.5 * a * t**2, V0 + a * t


def drag_reference(ball: BallSpec, p0: np.ndarray, v0: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's solve_ivp of p'' = g - k |v| v at rtol 1e-10."""
    k = ball.drag_k_per_m

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        v = y[3:]
        return np.concatenate([v, -k * np.linalg.norm(v) * v + [0.0, 0.0, -G]])

    sol = solve_ivp(rhs, (0.0, t_s[-1]), np.concatenate([p0, v0]), t_eval=t_s, rtol=1e-10, atol=1e-12, method="DOP853")
    assert sol.success
    return sol.y[:3].T, sol.y[3:].T


def test_no_drag_matches_exact_parabola_to_well_below_0p1_mm():
    with ThrowWorld(BallSpec.lund2002(), g=G) as world:
        flight = world.throw(P0, V0, PERIOD_S, 30, render=False)  # 0.87 s, lands at 0.968 s
    p_ref, v_ref = exact_parabola(flight.t_s)
    assert isinstance(flight, Flight) and flight.in_flight.all()
    np.testing.assert_array_equal(flight.t_s, np.arange(30) * PERIOD_S)
    assert np.abs(flight.p_world - p_ref).max() < 1e-9  # leapfrog start: exact under constant g
    assert np.abs(flight.v_world - v_ref).max() < 1e-9
    assert flight.substeps == 30 and flight.dt_physics_s == pytest.approx(0.001)


@pytest.mark.parametrize("ball", [BallSpec.tennis(), PING_PONG], ids=["tennis", "ping_pong"])
def test_drag_matches_solve_ivp_to_below_0p1_mm(ball):
    v0 = 2.0 * V0  # 15 m/s, so that drag matters (about 1.5 m for the ping-pong ball)
    with ThrowWorld(ball, g=G) as world:
        flight = world.throw(P0, v0, PERIOD_S, 34, render=False)  # 1 s
    p_ref, v_ref = drag_reference(ball, P0, v0, flight.t_s)
    assert flight.in_flight.all()
    assert np.abs(flight.p_world - p_ref).max() < 1e-4
    assert np.abs(flight.v_world - v_ref).max() < 1e-3
    drag_free, _ = exact_parabola(flight.t_s)
    assert np.abs(flight.p_world - (drag_free + (v0 - V0) * flight.t_s[:, None])).max() > 0.05  # drag is on


def test_damping_is_zero():
    # Bullet's default damping (0.04) would slow a level throw by ~2 % in 0.5 s.
    with ThrowWorld(BallSpec.lund2002()) as world:
        flight = world.throw(P0, (3.0, -1.0, 0.0), PERIOD_S, 15, render=False)
        np.testing.assert_allclose(flight.v_world[:, :2], np.tile([3.0, -1.0], (15, 1)), rtol=0, atol=1e-12)
        c = world.client
        c.resetBaseVelocity(world.ball_id, [0.0, 0.0, 0.0], [0.0, 5.0, 0.0])
        for _ in range(100):
            c.stepSimulation()
        assert np.asarray(c.getBaseVelocity(world.ball_id)[1]) == pytest.approx([0.0, 5.0, 0.0], abs=1e-12)


def test_deterministic(rig):
    def run() -> Flight:
        with ThrowWorld(BallSpec.tennis(), rig) as world:
            return world.throw(P0, V0, PERIOD_S, 4)

    a, b = run(), run()
    for name in ("t_s", "p_world", "v_world", "images"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_ground_ends_the_flight(rig):
    n = 40
    with ThrowWorld(BallSpec.lund2002(), rig) as world:
        flight = world.throw(P0, V0, PERIOD_S, n)
    # z(t) = radius at t = 0.9679 s: frames 0..32 fly, 33.. (0.99 s on) are NaN
    r = 0.03
    t_hit = (V0[2] + np.sqrt(V0[2] ** 2 + 2 * G * (P0[2] - r))) / G
    assert flight.hit_ground
    assert t_hit <= flight.t_ground_s < t_hit + flight.dt_physics_s + 1e-12
    expected = flight.t_s < t_hit
    np.testing.assert_array_equal(flight.in_flight, expected)
    assert np.isnan(flight.p_world[~expected]).all() and np.isnan(flight.v_world[~expected]).all()
    assert np.isfinite(flight.p_world[expected]).all()
    ball_px = (flight.images == np.array([0, 127, 0], np.uint8)).all(axis=-1).sum(axis=(2, 3))
    assert (ball_px[~expected] == 0).all()  # the landed ball is no longer drawn


def test_flight_without_landing_has_nan_ground_time():
    with ThrowWorld(BallSpec.lund2002()) as world:
        flight = world.throw(P0, V0, PERIOD_S, 5, render=False)
    assert not flight.hit_ground and np.isnan(flight.t_ground_s) and flight.images is None
    with pytest.raises(ValueError):
        flight.p_world[0, 0] = 1.0  # results are read-only


def test_images_have_the_documented_shape(rig):
    with ThrowWorld(BallSpec.lund2002(), rig) as world:
        flight = world.throw(P0, V0, PERIOD_S, 2)
        assert flight.images.shape == (2, 2, 240, 320, 3) and flight.images.dtype == np.uint8
        assert world.render_frame().shape == (2, 240, 320, 3)


def test_worlds_are_independent_clients():
    with ThrowWorld(BallSpec.lund2002()) as a, ThrowWorld(BallSpec.tennis()) as b:
        assert a.client._client != b.client._client
        fa = a.throw(P0, V0, PERIOD_S, 3, render=False)
        b.throw(P0, -V0 * (1, 1, -1), PERIOD_S, 3, render=False)
        fa2 = a.throw(P0, V0, PERIOD_S, 3, render=False)
    np.testing.assert_array_equal(fa.p_world, fa2.p_world)


def test_close_is_idempotent_and_final():
    world = ThrowWorld(BallSpec.lund2002())
    world.close()
    world.close()
    with pytest.raises(InvalidInputError, match="closed"):
        world.throw(P0, V0, PERIOD_S, 2)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"diameter_m": -0.06, "mass_kg": 0.05}, "diameter_m"),
        ({"diameter_m": 0.06, "mass_kg": 0.0}, "mass_kg"),
        ({"diameter_m": 0.06, "mass_kg": 0.05, "rgb": (0, 300, 0)}, "rgb"),
        ({"diameter_m": 0.06, "mass_kg": 0.05, "rgb": (0.0, 0.5, 0.0)}, "rgb"),
        ({"diameter_m": 0.06, "mass_kg": 0.05, "drag_coefficient": -0.1}, "drag_coefficient"),
        ({"diameter_m": 0.06, "mass_kg": 0.05, "air_density_kgpm3": float("nan")}, "air_density_kgpm3"),
    ],
)
def test_bad_ball_spec_names_the_field(kwargs, name):
    with pytest.raises(InvalidInputError, match=name):
        BallSpec(**kwargs)


def test_bad_throw_inputs_name_the_argument():
    with ThrowWorld(BallSpec.lund2002()) as world:
        with pytest.raises(InvalidInputError, match="p0_world"):
            world.throw((0.0, np.nan, 1.0), V0, PERIOD_S, 3)
        with pytest.raises(InvalidInputError, match="v0_world"):
            world.throw(P0, (1.0, 2.0), PERIOD_S, 3)
        with pytest.raises(InvalidInputError, match="p0_world"):
            world.throw((0.0, 0.0, 0.01), V0, PERIOD_S, 3)  # below the ball's radius
        with pytest.raises(InvalidInputError, match="frame_period_s"):
            world.throw(P0, V0, 0.0, 3)
        with pytest.raises(InvalidInputError, match="n_frames"):
            world.throw(P0, V0, PERIOD_S, 0)
        with pytest.raises(InvalidInputError, match="no cameras"):
            world.render_frame()
    with pytest.raises(InvalidInputError, match="cameras"):
        ThrowWorld(BallSpec.lund2002(), ["not a camera"])
    with pytest.raises(InvalidInputError, match="ball"):
        ThrowWorld((0.06, 0.05))


def test_cameras_of_different_sizes_are_refused(rig):
    small = estim.Camera(rig.cam_a.K, rig.cam_a.T_world_cam, (160, 120))
    with pytest.raises(InvalidInputError, match="image size"):
        ThrowWorld(BallSpec.lund2002(), [rig.cam_a, small])


def test_ball_spec_derived_quantities():
    ball = BallSpec.tennis()
    assert ball.radius_m == pytest.approx(0.0335)
    assert ball.drag_k_per_m == pytest.approx(1.2 * 0.55 * np.pi * 0.0335**2 / (2 * 0.057))
    v = np.array([3.0, 0.0, 4.0])
    np.testing.assert_allclose(ball.drag_force_n(v) / ball.mass_kg, -ball.drag_k_per_m * 5.0 * v)
    assert BallSpec.lund2002().drag_k_per_m == 0.0
