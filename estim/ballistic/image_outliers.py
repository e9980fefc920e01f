"""Gross outliers in one camera's image track: the frames no short stretch of the track agrees with.

One camera's start through a bounce (`init_bounce`) reads the bounce, the ball's depth and its
velocity from a few frames each side of the bounce, by least squares: one false detection among
them (the detector on another object) moves the start metres off, and a batch graph started there
does not come back. Before that search each frame is predicted from short stretches of its
neighbours, as low-degree polynomials in time per image coordinate, without it:

    L2, L3: the 2 or 3 frames before it;  R2, R3: the 2 or 3 after it;
    M2: the one before and the one after;  M4: the two before and the two after.

Each prediction's residual is whitened by the detection noise and the prediction's own spread
(the polynomial's leverage at the frame's time). A ball's image path is smooth except at a bounce,
where it kinks: a frame next to the bounce still agrees with the stretch on its own side, while a
false detection agrees with none. A frame is suspect when its smallest whitened residual exceeds
`SUSPECT_SIGMAS` times the track's own typical one (so a noise figure set too low does not make
every frame suspect).

The test is local and cheap, and only orders the search: `init_bounce.bounce_start` searches the
track without the suspects, then admits each suspect the fitted flight explains (a frame just
after a bounce at the track's end has no stretch of its own side to agree with), and searches the
whole track when the cleaned one gives no start. Written here because it is the image-space
analogue of the 3-D minimal-set consensus of `init`, which needs points a single camera does not
give.
"""

from __future__ import annotations

import numpy as np

from estim.typing import BoolArray, FloatArray

SUSPECT_SIGMAS = 6.0        # a frame's smallest whitened residual over the track's typical one
MEDIAN_CHI2_RADIUS = 1.1774  # the median of a 2-D standard normal's radius, sqrt(2 ln 2)
MIN_FRAMES = 5              # fewer frames than this: nothing is suspect (too little to compare with)


# each neighbour stretch as offsets from the frame (module docstring): L2, L3, R2, R3, M2, M4
STRETCHES = ((-2, -1), (-3, -2, -1), (1, 2), (1, 2, 3), (-1, 1), (-2, -1, 1, 2))


def whitened_residuals(t_s: FloatArray, uv_px: FloatArray, sigma_px: float) -> FloatArray:
    """Each frame's smallest whitened residual against the polynomial predictions of its
    neighbour stretches (module docstring); (n,), inf where no stretch exists.

    t_s (n,) increasing [s]; uv_px (n, 2) finite [px]; sigma_px > 0 the detection noise."""
    t = np.asarray(t_s, dtype=np.float64)
    q = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    n = t.shape[0]
    out = np.full(n, np.inf)
    for offsets in STRETCHES:
        off = np.array(offsets)
        i = np.arange(max(0, -off[0]), n - max(0, off[-1]))        # the frames this stretch exists for
        if i.size == 0:
            continue
        idx = i[:, None] + off[None, :]                              # (k, m)
        tau = t[idx] - t[i][:, None]
        degree = min(2, off.size - 1)
        A = tau[:, :, None] ** np.arange(degree + 1)                 # value at t_i: the constant term
        AtA = np.einsum("kmi,kmj->kij", A, A)
        ok = np.abs(np.linalg.det(AtA)) > 1e-300                     # (repeated times: no prediction)
        if not ok.any():
            continue
        AtA, A, idx, i = AtA[ok], A[ok], idx[ok], i[ok]
        coef = np.linalg.solve(AtA, np.einsum("kmi,kmc->kic", A, q[idx]))
        leverage = np.linalg.inv(AtA)[:, 0, 0]
        d = np.linalg.norm(q[i] - coef[:, 0, :], axis=1) / (sigma_px * np.sqrt(1.0 + leverage))
        out[i] = np.minimum(out[i], d)
    return out


def suspect_frames(t_s: FloatArray, uv_px: FloatArray, sigma_px: float) -> BoolArray:
    """The frames of an image track whose detections no stretch of their neighbours agrees with
    (module docstring): a boolean (n,). None are suspect in a track of fewer than `MIN_FRAMES`.

    In rounds: every frame beyond the threshold, then the test again on the frames left, whose
    stretches a false detection no longer spoils (one just after a bounce, next to a worse one,
    is found in the second round); at most a third of the frames are suspect."""
    t = np.asarray(t_s, dtype=np.float64)
    q = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    n = t.shape[0]
    suspect = np.zeros(n, dtype=bool)
    if n < MIN_FRAMES or not sigma_px > 0.0:
        return suspect
    typical = None
    while True:
        left = np.flatnonzero(~suspect)
        d = whitened_residuals(t[left], q[left], sigma_px)
        finite = np.isfinite(d)
        if not finite.any():
            break
        if typical is None:         # the scale of the whole track's residuals, kept over the rounds
            typical = max(1.0, float(np.median(d[finite])) / MEDIAN_CHI2_RADIUS)
        new = left[finite & (d > SUSPECT_SIGMAS * typical)]
        if new.size == 0 or suspect.sum() + new.size > n // 3:
            break
        suspect[new] = True
    return suspect
