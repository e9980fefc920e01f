"""The compiled one-state RK4 kernels are the interpreted ones, bit for bit (`motion.rk4_kernels`)."""

import numpy as np
import pytest

from estim.ballistic.motion import rk4_kernels
from estim.ballistic.motion.rk4 import initial_phi, rk4_one, rk4_one_jacobian, rk4_step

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
    one, jac = rk4_kernels.compiled()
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
