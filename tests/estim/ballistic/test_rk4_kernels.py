"""The compiled one-state RK4 kernels are the interpreted ones, and the compiled free flight is
`events.step`'s, bit for bit (`motion.rk4_kernels`)."""

import numpy as np
import pytest

from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.motion import events, rk4_kernels
from estim.ballistic.motion.rk4 import initial_phi, rk4_one, rk4_one_jacobian, rk4_step, step_count
from estim.ballistic.motion.table import BALL_RADIUS_M, ITTF_SIZE_M, Table

SCALE = np.array([1.0, 1.0, 1.0, 10.0, 10.0, 10.0, 0.2, 300.0, 300.0, 300.0])   # [m, m/s, 1/m, rad/s]


def _states(rng: np.random.Generator, n: int) -> list[tuple]:
    """(z, h, n_steps, g, magnus_k, phi0) over the corners: no drag, no spin, the ball at rest,
    backwards steps, zero steps, a non-finite velocity, a phi carried from a previous span."""
    cases = []
    for i in range(n):
        z = rng.normal(size=10) * SCALE
        if i % 5 == 0:
            z[6] = 0.0
        if i % 7 == 0:
            z[3:6] = 0.0
        if i % 11 == 0:
            z[7:] = 0.0
        if i % 29 == 0:
            z[4] = np.inf if i % 2 else np.nan
        phi = None
        if i % 2:
            phi = initial_phi(1)[0]
            phi[:, 3:] = rng.normal(size=(6, 7))
        cases.append((z, float(rng.uniform(-0.03, 0.03)), int(rng.integers(0, 6)), float(rng.choice([9.81, 1.62])),
                      float(rng.choice([0.0, 0.0012, 0.05])), phi))
    return cases


def test_the_compiled_kernels_are_the_interpreted_ones_bit_for_bit():
    one, jac = rk4_kernels.compiled()[:2]
    for z, h, n, g, km, phi in _states(np.random.default_rng(5), 600):
        phi0 = initial_phi(1)[0] if phi is None else phi
        with np.errstate(all="ignore"):      # numpy's scalars warn on the non-finite cases, compiled code does not
            ref = rk4_kernels.rk4_one_kernel(z, h, n, g, km)
            ref_jac = rk4_kernels.rk4_one_jacobian_kernel(z, h, n, g, km, phi0)
        np.testing.assert_array_equal(one(z, h, n, g, km), ref)
        for a, b in zip(jac(z, h, n, g, km, phi0), ref_jac):
            np.testing.assert_array_equal(a, b)


def test_one_state_is_the_batched_step_bit_for_bit_and_its_jacobian_to_rounding():
    # The same stages in the same order: the state to the bit. The batched phi multiplies by
    # da/dv with numpy's matmul, which may sum in another order: the last bits may differ.
    rng = np.random.default_rng(6)
    z = rng.normal(size=(40, 10)) * SCALE
    h = rng.uniform(-0.03, 0.03, size=40)
    zb, pb = rk4_step(z, h, g=9.81, magnus_k=0.0012, phi=initial_phi(40))
    for m in range(40):
        z1, p1 = rk4_one_jacobian(z[m], h[m], 1, 9.81, 0.0012)
        np.testing.assert_array_equal(rk4_one(z[m], h[m], 1, 9.81, 0.0012), zb[m])
        np.testing.assert_array_equal(z1, zb[m])
        np.testing.assert_allclose(p1, pb[m], rtol=1e-13, atol=1e-15)


def test_the_wrappers_take_what_python_callers_pass():
    # lists, strided views, integers for floats and numpy integers for the count: the same result
    z = np.random.default_rng(7).normal(size=10) * SCALE
    ref = rk4_one(z, 0.01, 3, 9.81, 0.0012)
    wide = np.zeros((10, 2))
    wide[:, 0] = z
    np.testing.assert_array_equal(rk4_one(z.tolist(), 0.01, 3, 9.81, 0.0012), ref)
    np.testing.assert_array_equal(rk4_one(wide[:, 0], np.float64(0.01), np.int32(3), 9.81, 0.0012), ref)
    z_int = np.round(z)
    np.testing.assert_array_equal(rk4_one(z_int.astype(int), 0.01, 3, 10, 0), rk4_one(z_int, 0.01, 3, 10.0, 0.0))
    phi = rk4_one_jacobian(z, 0.01, 2, 9.81, 0.0012)[1]
    a = rk4_one_jacobian(z, 0.01, 1, 9.81, 0.0012, np.asfortranarray(phi))
    b = rk4_one_jacobian(z, 0.01, 1, 9.81, 0.0012, phi)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_the_start_of_the_jacobian_is_not_written():
    z = np.random.default_rng(8).normal(size=10) * SCALE
    phi = initial_phi(1)[0]
    kept = phi.copy()
    rk4_one_jacobian(z, 0.01, 4, 9.81, 0.0012, phi)
    np.testing.assert_array_equal(phi, kept)
    first = rk4_one_jacobian(z, 0.01, 4, 9.81, 0.0012)
    again = rk4_one_jacobian(z, 0.01, 4, 9.81, 0.0012)
    np.testing.assert_array_equal(first[1], again[1])


@pytest.mark.parametrize("n_steps", [0, 1, 5])
def test_zero_steps_return_the_start_and_a_copy(n_steps):
    z = np.random.default_rng(9).normal(size=10) * SCALE
    out = rk4_one(z, 0.01, n_steps, 9.81, 0.0)
    assert out is not z
    if n_steps == 0:
        np.testing.assert_array_equal(out, z)
        np.testing.assert_array_equal(rk4_one_jacobian(z, 0.01, 0)[1], initial_phi(1)[0])


def _stepwise(z, dt_s, table, km, jacobian, max_step_s=0.015, g=9.81):
    """`events.propagate_one` as it was written: `events.step` on every step."""
    n_steps = max(1, step_count(dt_s, max_step_s))
    h = dt_s / n_steps
    found = []
    J = np.eye(10)
    for i in range(n_steps):
        z, Ji, event = events.step(z, h, table, g, km, jacobian)
        if event is not None:
            found.append((i * h + event.t_rel_s, event.z_before, event.z_after) +
                         ((event.dt_dz0 @ J, event.dz_before_dz0 @ J) if jacobian else (None, None)))
        if jacobian:
            J = Ji @ J
    return z, (J if jacobian else None), found


@pytest.mark.parametrize("jacobian", [False, True])
def test_the_clear_steps_leave_every_bounce_to_the_event_step_bit_for_bit(jacobian):
    # Balls on and under the contact plane, at rest on it, past the edges, on a tilted table,
    # forwards and backwards: the compiled clear steps and `events.step` give one map.
    tilted = Table(np.array([0.2, -0.1, 0.7]), np.array([0.03, -0.02, 1.0]) / np.linalg.norm([0.03, -0.02, 1.0]),
                   ITTF_SIZE_M, None, None, BALL_RADIUS_M)
    tables = (Table.level(0.76), Table.level(0.0, (2.0, 1.0)), tilted)
    rng = np.random.default_rng(10)
    n_bounces = 0
    for trial in range(900):
        table = tables[trial % 3]
        z = np.zeros(10)
        z[0:2] = rng.uniform(-1.6, 1.6, 2)
        z[2] = table.contact_offset_m + float(rng.choice([rng.uniform(-0.05, 0.6), 0.0, -0.01, 1e-12]))
        z[3:6] = rng.normal(size=3) * (3.0, 5.0, 3.0)
        if trial % 17 == 0:
            z[3:6] = 0.0
        z[6] = rng.choice([0.0, 0.14])
        z[7:] = rng.normal(size=3) * 200.0
        dt = float(rng.choice([1.0, -1.0]) * rng.uniform(0.0, 0.8))
        km = float(rng.choice([0.0, 0.0013]))
        found = []
        with np.errstate(all="ignore"):         # the wildest spins overflow, in both alike
            z_new, J = events.propagate_one(z, dt, table, g=9.81, magnus_k=km, max_step_s=0.015,
                                            jacobian=jacobian, events=found)
            z_ref, J_ref, ref = _stepwise(z, dt, table, km, jacobian)
        np.testing.assert_array_equal(z_new, z_ref)
        np.testing.assert_array_equal(J, J_ref)
        assert len(found) == len(ref)
        for event, (t, before, after, dt_dz0, dz_dz0) in zip(found, ref):
            assert event.t_rel_s == t
            np.testing.assert_array_equal(event.z_before, before)
            np.testing.assert_array_equal(event.z_after, after)
            np.testing.assert_array_equal(event.dt_dz0, dt_dz0)
            np.testing.assert_array_equal(event.dz_before_dz0, dz_dz0)
        n_bounces += len(ref)
    assert n_bounces > 300          # the cases reach the table


def test_a_flight_to_many_times_is_span_after_span_of_the_event_steps_bit_for_bit():
    # `BallisticModel.trajectory` without the Jacobian (one compiled call per pass) against the
    # spans carried one by one through `events.step`: uneven, repeated and zero times, both ways.
    rng = np.random.default_rng(11)
    for trial in range(150):
        table = Table.level(0.76) if trial % 2 else Table.level(0.0, (2.0, 1.0))
        model = BallisticModel(drag_k_per_m=0.14, magnus_k=0.0013, table=table,
                               max_step_s=float(rng.choice([0.015, 0.004])))
        x = np.r_[rng.uniform(-1.0, 1.0, 2), table.contact_offset_m + rng.uniform(0.0, 0.5),
                  rng.normal(size=3) * (2.0, 4.0, 2.0), 0.14, rng.normal(size=3) * 150.0]
        times = np.round(rng.uniform(-0.6, 0.9, int(rng.integers(1, 30))), int(rng.integers(2, 6)))
        times[rng.random(times.shape) < 0.1] = 0.0
        states, _ = model.trajectory(x, times, ParamLayout(True, True), jacobian=False)
        ref = np.empty_like(states)
        for sign in (1.0, -1.0):
            picked = np.flatnonzero(times >= 0.0) if sign > 0 else np.flatnonzero(times < 0.0)
            z, t_now = model.full_state(x, ParamLayout(True, True)), 0.0
            for i in picked[np.argsort(sign * times[picked], kind="stable")]:
                if times[i] != t_now:
                    z = _stepwise(z, float(times[i]) - t_now, table, model.magnus_k, False, model.max_step_s, model.g)[0]
                    t_now = float(times[i])
                ref[i] = z
        np.testing.assert_array_equal(states, ref)
        np.testing.assert_array_equal(states, model.trajectory(x, times, ParamLayout(True, True))[0])
