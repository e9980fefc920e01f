"""The one flight physics (`estim.ballistic.motion`): eq. 1 and its derivatives, the RK4 map and its
exact Jacobian, the scalar and batched forms against each other, and against solve_ivp."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from estim.ballistic.models import DEFAULT_G, BallisticModel, ParamLayout
from estim.ballistic.motion import (
    FULL_DIM,
    acceleration,
    acceleration_jacobians,
    full_jacobian,
    initial_phi,
    propagate,
    rk4_one,
    rk4_one_jacobian,
    rk4_step,
    step_count,
)

KM = 1.0e-3
Z = np.array([[0.1, -1.2, 0.3, 0.2, 4.5, 1.5, 0.13, -400.0, 50.0, 100.0],
              [0.0, 1.0, 0.3, -0.3, -4.0, 2.0, 0.10, 300.0, -20.0, 50.0],
              [0.5, 0.0, 1.0, 6.0, 1.0, 3.0, 0.02, 0.0, 0.0, 0.0]])
EPS = np.array([1e-6] * 7 + [1e-3] * 3)


def _num_jac(f, z):
    cols = []
    for j in range(z.shape[-1]):
        dz = np.zeros_like(z)
        dz[..., j] = EPS[j]
        cols.append((f(z + dz) - f(z - dz)) / (2 * EPS[j]))
    return np.stack(cols, -1)


def test_one_default_gravity():
    assert DEFAULT_G == 9.82 and BallisticModel().g == DEFAULT_G


def test_acceleration_and_its_jacobians():
    v, k, w = Z[:, 3:6], Z[:, 6], Z[:, 7:10]
    a = acceleration(v, k, w, KM, 9.81)
    expect = -k[:, None] * np.linalg.norm(v, axis=1)[:, None] * v + KM * np.cross(w, v) - [0.0, 0.0, 9.81]
    np.testing.assert_allclose(a, expect, atol=1e-12)
    da_dv, da_dth = acceleration_jacobians(v, k, w, KM)
    th = Z[:, 6:10]
    num_v = np.stack([(acceleration(v + e * 1e-6, k, w, KM) - acceleration(v - e * 1e-6, k, w, KM)) / 2e-6
                      for e in np.eye(3)], -1)
    num_th = np.stack([(acceleration(v, (th + d)[:, 0], (th + d)[:, 1:], KM)
                        - acceleration(v, (th - d)[:, 0], (th - d)[:, 1:], KM)) / (2 * d.max())
                       for d in np.diag([1e-7, 1e-4, 1e-4, 1e-4])], -1)
    np.testing.assert_allclose(da_dv, num_v, atol=1e-7)
    np.testing.assert_allclose(da_dth, num_th, atol=1e-7)
    # no drag, no spin: the derivatives vanish (v = 0 included)
    zero_v, zero_th = acceleration_jacobians(np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)), KM)
    assert not zero_v.any() and not zero_th.any()


def test_rk4_step_jacobian_is_exact_for_the_discrete_map():
    h = np.array([0.008, -0.005, 0.015])  # each state its own step, one backwards
    _, phi = rk4_step(Z, h, g=9.82, magnus_k=KM, phi=initial_phi(3))
    num = _num_jac(lambda z: rk4_step(z, h, g=9.82, magnus_k=KM)[0][:, :6], Z)
    np.testing.assert_allclose(phi, num, atol=1e-8)
    J = full_jacobian(phi)
    assert J.shape == (3, FULL_DIM, FULL_DIM)
    np.testing.assert_array_equal(J[:, 6:, :], np.broadcast_to(np.eye(FULL_DIM)[6:], (3, 4, FULL_DIM)))


def test_scalar_and_batched_forms_agree():
    for z in Z:
        zb, pb = z[None], initial_phi(1)
        for _ in range(3):
            zb, pb = rk4_step(zb, 0.005, g=9.82, magnus_k=KM, phi=pb)
        np.testing.assert_allclose(rk4_one(z, 0.005, 3, 9.82, KM), zb[0], rtol=0, atol=1e-14)
        z1, p1 = rk4_one_jacobian(z, 0.005, 3, 9.82, KM)
        np.testing.assert_allclose(z1, zb[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(p1, pb[0], rtol=1e-12, atol=1e-14)


def test_propagate_matches_solve_ivp_and_its_sensitivities():
    t = np.array([[0.01, 0.05, 0.1, 0.1], [-0.02, -0.03, 0.04, 0.09], [0.0, 0.2, 0.3, 0.45]])
    s, phi = propagate(Z, t, g=9.82, magnus_k=KM, max_step_s=0.004, sensitivities=True)
    num = _num_jac(lambda z: propagate(z, t, g=9.82, magnus_k=KM, max_step_s=0.004)[0], Z)
    np.testing.assert_allclose(phi, num, atol=1e-7)
    z = Z[0]

    def rhs(_t, y):
        return np.r_[y[3:], acceleration(y[None, 3:], z[6], z[None, 7:], KM, 9.82)[0]]

    ref = solve_ivp(rhs, (0.0, 0.1), z[:6], rtol=1e-12, atol=1e-12).y[:, -1]
    assert np.abs(s[0, 2] - ref).max() < 1e-9


def test_model_jacobians_single_and_batch_agree():
    model = BallisticModel(9.82, 0.1, magnus_k=KM, spin_radps=(10.0, -300.0, 20.0))
    layout = ParamLayout(True, True)
    dts = np.array([0.004, 0.011, 0.03])
    xb, Pb = model.propagate_state_jacobian_batch(Z, dts, layout)
    for i in range(3):
        x1, P1 = model.propagate_state_jacobian(Z[i], dts[i], layout)
        # the batch takes every state in the step count of the longest dt: same map to RK4's error
        np.testing.assert_allclose(x1, xb[i], atol=1e-7)
        np.testing.assert_allclose(P1, Pb[i], atol=1e-5)
        np.testing.assert_allclose(model.propagate_state(Z[i], dts[i], layout), x1, rtol=0, atol=1e-14)


@pytest.mark.parametrize(("span", "step", "n"), [(0.0, 0.01, 0), (0.03, 0.015, 2), (0.0300000000001, 0.015, 2),
                                                 (-0.031, 0.015, 3), (0.001, 0.015, 1)])
def test_step_count(span, step, n):
    assert step_count(span, step) == n


def test_one_flight_takes_the_scalar_path_to_the_same_map():
    t = np.array([0.01, 0.05, 0.05, -0.02, 0.09])
    s_all, phi_all = propagate(Z, t, g=9.82, magnus_k=KM, max_step_s=0.004, sensitivities=True)
    for i in range(Z.shape[0]):
        s1, phi1 = propagate(Z[i:i + 1], t, g=9.82, magnus_k=KM, max_step_s=0.004, sensitivities=True)
        np.testing.assert_allclose(s1[0], s_all[i], rtol=0, atol=1e-13)
        np.testing.assert_allclose(phi1[0], phi_all[i], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(propagate(Z[i:i + 1], t, g=9.82, magnus_k=KM, max_step_s=0.004)[0], s1,
                                   rtol=0, atol=1e-13)
