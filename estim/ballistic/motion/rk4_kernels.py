"""The one-state RK4 of `rk4` (`rk4_one`, `rk4_one_jacobian`) and the free flight between
bounces of `events`, compiled by numba.

The single-state paths (the online filters' per-frame propagation, the crossing search, a
single flight's fits and the bounce search) carry one state through thousands of RK4
steps, one call at a time, where numpy's per-call overhead dominates a step of
~100 floating-point operations. These kernels are that arithmetic, written as scalar
code numba compiles (`numba.njit`); called from Python uncompiled they compute the same.

- `rk4_one_kernel`, `rk4_one_jacobian_kernel`: n RK4 steps of one full state, without and
  with phi = d[p, v]/d z0;
- `free_steps_kernel`, `free_flight_kernel`, `jacobian_step_kernel`: the steps clear of a
  table's contact plane (`clear_of_plane`), one span, a track of spans, or one step with
  phi. A step that is not clear is handed back: `events.step` decides whether it bounces.

Why compiled and not numpy: a step of one state is too small for numpy to pay (each
array call costs about as much as the whole step). Why by hand and not scipy.integrate:
the Jacobian must be the derivative of exactly this map (`rk4`).

**The same map, to the last bit.** Each expression is the one `rk4_step` evaluates, in
the same order (``c * ux * ux + ks`` is ``(c * ux) * ux + ks`` in both). numba compiles
without fast-math, and LLVM fuses no multiply-add then, so every operation rounds as
Python's does: `tests/estim/ballistic/test_rk4_kernels.py` checks the compiled kernels
against these functions run by the interpreter, and the clear steps against `events.step`
on every step, bit for bit.

numba is imported at the first propagation, not with estim (it takes ~0.5 s to import);
the compiled code is cached on disk (numba's ``cache=True``: beside this file, or in
numba's user cache when that is read-only). ``NUMBA_DISABLE_JIT=1`` runs the same
functions uncompiled.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from estim.typing import FloatArray


def rk4_one_kernel(z: FloatArray, h: float, n_steps: int, g: float, km: float) -> FloatArray:
    """`n_steps` RK4 steps of `h` [s] on one full state z (10,) [p, v, k, omega]: z' (10,).

    Stages k1 at z, k2 at z + h/2 k1, k3 at z + h/2 k2, k4 at z + h k3, on
    dv/dt = a(v) = -k |v| v + km (omega x v) - g e_z (eq. (1) of `dynamics`)."""
    out = z.copy()
    k, wx, wy, wz = z[6], z[7], z[8], z[9]
    hh, h6 = 0.5 * h, h / 6.0
    a = np.empty((4, 3))          # the stages' accelerations
    u = np.empty((4, 3))          # the stages' velocities
    for _ in range(n_steps):
        vx, vy, vz = out[3], out[4], out[5]
        for i in range(4):
            if i == 0:
                ux, uy, uz = vx, vy, vz
            else:
                c = h if i == 3 else hh
                ux, uy, uz = vx + c * a[i - 1, 0], vy + c * a[i - 1, 1], vz + c * a[i - 1, 2]
            s = -k * math.sqrt(ux * ux + uy * uy + uz * uz)
            u[i, 0], u[i, 1], u[i, 2] = ux, uy, uz
            a[i, 0] = s * ux + km * (wy * uz - wz * uy)
            a[i, 1] = s * uy + km * (wz * ux - wx * uz)
            a[i, 2] = s * uz + km * (wx * uy - wy * ux) - g
        advance_state(out, u, a, h6)
    return out


def rk4_one_jacobian_kernel(z: FloatArray, h: float, n_steps: int, g: float, km: float,
                            phi0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """`rk4_one_kernel` with the derivatives: (z' (10,), phi' (6, 10)), phi = d[p, v]/d z0
    from phi0 (6, 10) at the start.

    Of phi only the 7 columns of z0_j = (v0, k, omega) are integrated, P[j] = dp/dz0_j and
    V[j] = dv/dz0_j: the columns of p0 stay [I; 0] (a does not depend on p). The stages
    integrate them with the state:
    dP/dt = V, dV/dt = A V + G, with A = da/dv = c u u^T - k|u| I + km [omega]x (c = -k/|u|)
    and G = da/d(k, omega) = [-|u| u | -km [u]x] on the columns of k and omega."""
    out = z.copy()
    k, wx, wy, wz = z[6], z[7], z[8], z[9]
    hh, h6 = 0.5 * h, h / 6.0
    P = np.empty((7, 3))
    V = np.empty((7, 3))
    for j in range(7):
        for r in range(3):
            P[j, r] = phi0[r, 3 + j]
            V[j, r] = phi0[3 + r, 3 + j]
    a = np.empty((4, 3))
    u = np.empty((4, 3))
    Vs = np.empty((4, 7, 3))      # the stages' columns
    D = np.empty((4, 7, 3))       # their derivatives
    for _ in range(n_steps):
        vx, vy, vz = out[3], out[4], out[5]
        for i in range(4):
            if i == 0:
                ux, uy, uz = vx, vy, vz
                for j in range(7):
                    Vs[0, j, 0], Vs[0, j, 1], Vs[0, j, 2] = V[j, 0], V[j, 1], V[j, 2]
            else:
                c = h if i == 3 else hh
                ux, uy, uz = vx + c * a[i - 1, 0], vy + c * a[i - 1, 1], vz + c * a[i - 1, 2]
                for j in range(7):
                    Vs[i, j, 0] = V[j, 0] + c * D[i - 1, j, 0]
                    Vs[i, j, 1] = V[j, 1] + c * D[i - 1, j, 1]
                    Vs[i, j, 2] = V[j, 2] + c * D[i - 1, j, 2]
            u[i, 0], u[i, 1], u[i, 2] = ux, uy, uz
            s = math.sqrt(ux * ux + uy * uy + uz * uz)
            ks = -k * s
            a[i, 0] = ks * ux + km * (wy * uz - wz * uy)
            a[i, 1] = ks * uy + km * (wz * ux - wx * uz)
            a[i, 2] = ks * uz + km * (wx * uy - wy * ux) - g
            cu = -k / s if s > 0.0 else 0.0
            a00, a01, a02 = cu * ux * ux + ks, cu * ux * uy - km * wz, cu * ux * uz + km * wy
            a10, a11, a12 = cu * uy * ux + km * wz, cu * uy * uy + ks, cu * uy * uz - km * wx
            a20, a21, a22 = cu * uz * ux - km * wy, cu * uz * uy + km * wx, cu * uz * uz + ks
            for j in range(7):
                q0, q1, q2 = Vs[i, j, 0], Vs[i, j, 1], Vs[i, j, 2]
                D[i, j, 0] = a00 * q0 + a01 * q1 + a02 * q2
                D[i, j, 1] = a10 * q0 + a11 * q1 + a12 * q2
                D[i, j, 2] = a20 * q0 + a21 * q1 + a22 * q2
            D[i, 3, 0] -= s * ux          # da/dk = -|u| u
            D[i, 3, 1] -= s * uy
            D[i, 3, 2] -= s * uz
            D[i, 4, 1] -= km * uz         # da/domega = -km [u]x
            D[i, 4, 2] += km * uy
            D[i, 5, 0] += km * uz
            D[i, 5, 2] -= km * ux
            D[i, 6, 0] -= km * uy
            D[i, 6, 1] += km * ux
        for j in range(7):
            for r in range(3):
                P[j, r] = P[j, r] + h6 * (Vs[0, j, r] + 2.0 * Vs[1, j, r] + 2.0 * Vs[2, j, r] + Vs[3, j, r])
                V[j, r] = V[j, r] + h6 * (D[0, j, r] + 2.0 * D[1, j, r] + 2.0 * D[2, j, r] + D[3, j, r])
        advance_state(out, u, a, h6)
    phi = np.zeros((6, 10))
    phi[0, 0] = phi[1, 1] = phi[2, 2] = 1.0
    for j in range(7):
        for r in range(3):
            phi[r, 3 + j] = P[j, r]
            phi[3 + r, 3 + j] = V[j, r]
    return out, phi


def advance_state(x: FloatArray, u: FloatArray, a: FloatArray, h6: float) -> None:
    """The RK4 update of [p, v] in the full state x (10,), in place, from the stages' velocities
    u (4, 3) and accelerations a (4, 3): x += h/6 (k1 + 2 k2 + 2 k3 + k4)."""
    for r in range(3):
        x[r] = x[r] + h6 * (u[0, r] + 2.0 * u[1, r] + 2.0 * u[2, r] + u[3, r])
        x[3 + r] = x[3 + r] + h6 * (a[0, r] + 2.0 * a[1, r] + 2.0 * a[2, r] + a[3, r])


def free_steps_kernel(z: FloatArray, h: float, n_steps: int, g: float, km: float, normal: FloatArray,
                      offset_m: float, radius_m: float, margin_m: float) -> tuple[FloatArray, int]:
    """Up to `n_steps` RK4 steps of `h` [s] on z (10,) while each step is clear of a table's
    contact plane n . p = `offset_m`: (z', the steps taken).

    A step is clear when the ball's gap to the plane is above `margin_m` [m] at both ends, or
    below -(`radius_m` + `margin_m`) at its start: `motion.events.step` then meets no bounce
    in it and takes the plain RK4 step, this one. The first step that is not clear is left
    to `events.step` (the margin keeps the two decisions apart from the rounding of n . p)."""
    out = z.copy()
    for i in range(n_steps):
        nxt = rk4_one_kernel(out, h, 1, g, km)
        if not clear_of_plane(out, nxt, normal, offset_m, radius_m, margin_m):
            return out, i
        out = nxt
    return out, n_steps


def free_flight_kernel(z: FloatArray, t_now_s: float, t_s: FloatArray, k0: int, max_step_s: float, g: float,
                       km: float, normal: FloatArray, offset_m: float, radius_m: float, margin_m: float,
                       out: FloatArray) -> tuple[FloatArray, float, int, int]:
    """z (10,) at `t_now_s` [s] carried to the times t_s[k0:] in turn, each span in equal RK4 steps
    of at most `max_step_s` (`rk4.step_count`, at least one), writing the state at t_s[k] into
    out[k] (10,) while every step is clear of the contact plane (`clear_of_plane`).

    Returns (z, t_now_s, k, i): stopped before step i of the span to t_s[k], with z at that
    step's start and t_now_s the span's start; k = len(t_s) when every time is reached."""
    cur = z.copy()
    for k in range(k0, t_s.shape[0]):
        span = t_s[k] - t_now_s
        if span != 0.0:
            n = max(1, math.ceil(abs(span) / max_step_s - 1e-9))          # `rk4.step_count`, at least 1
            h = span / n
            for i in range(n):
                nxt = rk4_one_kernel(cur, h, 1, g, km)
                if not clear_of_plane(cur, nxt, normal, offset_m, radius_m, margin_m):
                    return cur, t_now_s, k, i
                cur = nxt
            t_now_s = t_s[k]
        out[k, :] = cur
    return cur, t_now_s, t_s.shape[0], 0


def jacobian_step_kernel(z: FloatArray, h: float, g: float, km: float, phi0: FloatArray, normal: FloatArray,
                         offset_m: float, radius_m: float, margin_m: float) -> tuple[FloatArray, FloatArray, bool]:
    """One step of `rk4_one_jacobian_kernel` and whether it is clear of the contact plane (as in
    `free_steps_kernel`): (z' (10,), the full Jacobian d z'/d z (10, 10) as `rk4.full_jacobian`
    makes it from phi', clear)."""
    nxt, phi = rk4_one_jacobian_kernel(z, h, 1, g, km, phi0)
    J = np.zeros((10, 10))
    J[:6, :] = phi
    for r in range(6, 10):
        J[r, r] = 1.0
    return nxt, J, clear_of_plane(z, nxt, normal, offset_m, radius_m, margin_m)


def clear_of_plane(z0: FloatArray, z1: FloatArray, normal: FloatArray, offset_m: float, radius_m: float,
                   margin_m: float) -> bool:
    """Whether the step z0 -> z1 is clear of the contact plane n . p = `offset_m`: the gap above
    `margin_m` at both ends, or below -(`radius_m` + `margin_m`) at the start."""
    gap0 = normal[0] * z0[0] + normal[1] * z0[1] + normal[2] * z0[2] - offset_m
    gap1 = normal[0] * z1[0] + normal[1] * z1[1] + normal[2] * z1[2] - offset_m
    return (gap0 > margin_m and gap1 > margin_m) or gap0 < -radius_m - margin_m


class Kernels(NamedTuple):
    """The kernels of this module, compiled."""

    rk4_one: Callable
    rk4_one_jacobian: Callable
    free_steps: Callable
    jacobian_step: Callable
    free_flight: Callable


_COMPILED: Kernels | None = None


def compiled() -> Kernels:
    """The kernels compiled by numba (imported, and the code compiled or read from its cache, on
    the first call)."""
    global _COMPILED
    if _COMPILED is None:
        import numba
        from numba.extending import register_jitable

        for f in (advance_state, rk4_one_kernel, rk4_one_jacobian_kernel, clear_of_plane):
            register_jitable(f)          # compiled where a kernel calls it; a call from Python stays Python
        _COMPILED = Kernels(*(numba.njit(cache=True)(f) for f in (
            rk4_one_kernel, rk4_one_jacobian_kernel, free_steps_kernel, jacobian_step_kernel, free_flight_kernel)))
    return _COMPILED
