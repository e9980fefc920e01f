"""Small dense linear algebra on the hot paths: 3x3 symmetric inverses and solves, skew matrices.

Written out by hand rather than through `numpy.linalg`: numpy's `inv` / `solve` cost
several microseconds a call on one 3x3 matrix (argument checks, LAPACK dispatch), and
these run once or more per frame in the filters, the gate and the triangulation. The
scalar forms take Python floats; the `_arrays` forms take arrays of any shape and work
element-wise (many matrices at once).

A symmetric 3x3 matrix is passed as its six distinct entries in the order
``a, b, c, d, e, f`` of ``[[a, b, c], [b, d, e], [c, e, f]]``.
"""

from __future__ import annotations

import math

import numpy as np

from estim.typing import FloatArray

Sym3 = tuple[float, float, float, float, float, float]

# det(A) must exceed this times max|diag|^3 for A to count as invertible.
_SINGULAR_RTOL = 1e-13


def sym(P: FloatArray) -> FloatArray:
    """The symmetric part (P + P^T) / 2 of a square matrix (removes round-off asymmetry)."""
    return 0.5 * (P + P.T)


def skew(w: FloatArray) -> FloatArray:
    """[w]x, shape (3, 3), with [w]x v = w x v."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def skew_batch(w: FloatArray) -> FloatArray:
    """[w]x for w of shape (..., 3): shape (..., 3, 3)."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def inv3_sym(a: float, b: float, c: float, d: float, e: float, f: float) -> Sym3 | None:
    """Inverse of a symmetric 3x3 matrix by its cofactors, as its six entries (same order);
    None when it is singular to working precision."""
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if not abs(det) > _SINGULAR_RTOL * max(abs(a), abs(d), abs(f)) ** 3:
        return None
    r = 1.0 / det
    return c00 * r, c01 * r, c02 * r, c11 * r, c12 * r, c22 * r


def apply3_sym(inv: Sym3, g0: float, g1: float, g2: float) -> tuple[float, float, float]:
    """The product of a symmetric 3x3 matrix (six entries) and the vector (g0, g1, g2)."""
    i00, i01, i02, i11, i12, i22 = inv
    return (i00 * g0 + i01 * g1 + i02 * g2, i01 * g0 + i11 * g1 + i12 * g2, i02 * g0 + i12 * g1 + i22 * g2)


def solve3_sym(a: float, b: float, c: float, d: float, e: float, f: float, g0: float, g1: float,
               g2: float) -> tuple[Sym3, tuple[float, float, float]] | None:
    """A^-1 g for the symmetric A of `inv3_sym` and g = (g0, g1, g2): (A^-1's six entries, the
    solution), or None when A is singular to working precision."""
    inv = inv3_sym(a, b, c, d, e, f)
    if inv is None:
        return None
    return inv, apply3_sym(inv, g0, g1, g2)


def inv3_sym_matrix(A: FloatArray) -> FloatArray | None:
    """`inv3_sym` of a symmetric (3, 3) array (its upper triangle), as an array; None when singular."""
    (a, b, c), (_, d, e), (_, _, f) = A.tolist()
    inv = inv3_sym(a, b, c, d, e, f)
    if inv is None:
        return None
    i00, i01, i02, i11, i12, i22 = inv
    return np.array([[i00, i01, i02], [i01, i11, i12], [i02, i12, i22]])


def apply3_sym_arrays(inv: tuple[FloatArray, ...], g0: FloatArray, g1: FloatArray,
                      g2: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`apply3_sym` over arrays whose singular entries are inf / NaN (from `inv3_sym_arrays`),
    without a warning: the caller flags them."""
    with np.errstate(invalid="ignore", over="ignore"):
        return apply3_sym(inv, g0, g1, g2)  # type: ignore[arg-type]


def inv3_sym_arrays(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, e: FloatArray,
                    f: FloatArray) -> tuple[FloatArray, ...]:
    """`inv3_sym` element-wise over arrays of matrices (by the adjugate).

    Singular matrices give inf / NaN entries, without a warning: the caller flags them."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
        inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
        return c00 * inv_det, c01 * inv_det, c02 * inv_det, c11 * inv_det, c12 * inv_det, c22 * inv_det


def cholesky3_upper(A: FloatArray) -> FloatArray | None:
    """Upper U with U^T U = A for a symmetric 3x3 A (the Cholesky factor, transposed), in scalar
    arithmetic; None unless A is positive definite to working precision."""
    (a, b, c), (_, d, e), (_, _, f) = A.tolist()
    if not a > 0.0:
        return None
    u00 = math.sqrt(a)
    u01, u02 = b / u00, c / u00
    s11 = d - u01 * u01
    if not s11 > 1e-12 * d:
        return None
    u11 = math.sqrt(s11)
    u12 = (e - u01 * u02) / u11
    s22 = f - u02 * u02 - u12 * u12
    if not s22 > 1e-12 * f:
        return None
    return np.array([[u00, u01, u02], [0.0, u11, u12], [0.0, 0.0, math.sqrt(s22)]])


def solve_upper3(U: FloatArray, g: FloatArray) -> FloatArray:
    """x with U^T U x = g (U upper triangular 3x3): forward then back substitution."""
    (u00, u01, u02), (_, u11, u12), (_, _, u22) = U.tolist()
    g0, g1, g2 = g.tolist()
    w0 = g0 / u00
    w1 = (g1 - u01 * w0) / u11
    w2 = (g2 - u02 * w0 - u12 * w1) / u22
    x2 = w2 / u22
    x1 = (w1 - u12 * x2) / u11
    x0 = (w0 - u01 * x1 - u02 * x2) / u00
    return np.array([x0, x1, x2])
