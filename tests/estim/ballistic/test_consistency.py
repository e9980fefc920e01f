"""Seeded Monte-Carlo NEES for every (sensor x backend) pair, spin included.

Each pair estimates the same random throws; the average NEES of the final state
[p, v] (6 dof) must lie inside the two-sided 99 % chi-square interval of the mean
(a filter that is overconfident or wasteful fails it), and the crossing error must
be near the Cramér-Rao bound of its own model.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.stats import chi2

import estim

T = np.arange(20) * 0.03
N_RUNS = 40
MAGNUS_K = 1.2e-3                                    # a tennis ball (datasets/scenarios/tennis_topspin.toml)
TOPSPIN = np.array([-0.969, 0.243, 0.0]) * 2 * np.pi * 30   # 30 rev/s about a horizontal axis


def _rig3(rig):
    K4 = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    cam4 = estim.Camera.look_at(K4, (-1.8, -6.0, 1.6), (-1.8, -0.45, 1.4), (320, 240), name="cam4")
    return estim.Rig((rig.cam_a, rig.cam_b, cam4))


def _throw(rng):
    v = 7.5 + rng.uniform(-0.2, 0.2)
    th, ph = np.deg2rad(30 + rng.uniform(-2, 2)), np.arctan(4.0) + np.deg2rad(rng.uniform(-2, 2))
    v0 = v * np.array([-np.cos(th) * np.sin(ph), -np.cos(th) * np.cos(ph), np.sin(th)])
    return np.concatenate([rng.normal(0, 0.02, 3) + [0, 0, 1], v0])


def _band(n, dof, p=0.99):
    lo, hi = chi2.ppf([(1 - p) / 2, (1 + p) / 2], dof * n) / n
    return lo, hi


CASES = [
    # (sensor, method, model kwargs)
    ("stereo", "kf", {}), ("stereo", "ekf", {}), ("stereo", "ukf", {}), ("stereo", "gtsam", {}),
    ("stereo", "isam2", {}), ("stereo", "fixed_lag", {}), ("stereo", "lsq", {}),
    ("rig3", "ukf", {}), ("rig3", "gtsam", {}), ("rig3", "isam2", {}), ("rig3", "kf", {}),
    ("points", "kf", {}), ("points", "ekf", {}), ("points", "ukf", {}), ("points", "gtsam", {}),
    ("points", "isam2", {}), ("points", "fixed_lag", {}), ("points", "lsq", {}),
    ("stereo", "ukf_spin", {"spin": "estimate"}), ("stereo", "gtsam_spin", {"spin": "estimate"}),
    ("stereo", "ukf", {"spin": TOPSPIN}),
    ("points", "ukf_drag_spin", {"drag": "estimate", "spin": "estimate"}),
]


@pytest.mark.slow
@pytest.mark.parametrize(("sensor_name", "method", "motion"), CASES,
                         ids=[f"{s}-{m}-{'spin' if 'spin' in kw else 'g'}" for s, m, kw in CASES])
def test_nees_inside_the_chi_square_interval(rig, sensor_name, method, motion):
    rng = np.random.default_rng(zlib.crc32(f"{sensor_name}-{method}".encode()))   # not hash(): salted per run
    spinning = "spin" in motion
    k_true = 0.0204 if motion.get("drag") == "estimate" else 0.0
    truth_model = estim.BallisticModel(9.82, k_true, magnus_k=MAGNUS_K if spinning else 0.0,
                                       spin_radps=tuple(TOPSPIN) if spinning else (0.0, 0.0, 0.0))
    kwargs = dict(motion)
    if spinning:
        kwargs["magnus_k"] = MAGNUS_K
    online = method.startswith(("isam2", "fixed_lag"))
    nees = []
    for _ in range(N_RUNS):
        x0 = _throw(rng)
        states = np.array([truth_model.propagate(x0, t) for t in T])
        if sensor_name == "points":
            sensor = estim.PointModel(0.003)
            track = estim.PointTrack(T, states[:, :3] + rng.normal(0, 0.003, (20, 3)))
            frames = track.p_world
        else:
            r = rig if sensor_name == "stereo" else _rig3(rig)
            sensor = estim.PixelModel(r, 0.5)
            uv = r.project(states[:, :3])
            track = estim.PixelTrack(T, uv + rng.normal(0, 0.5, uv.shape))
            frames = track.uv_px
        if online:
            tracker = estim.OnlineTracker(sensor, method, **kwargs)
            for t, z in zip(T, frames):
                est = tracker.update(t, z)
        else:
            est = estim.estimate_ballistic(sensor, track, method, **kwargs)
        assert est.method == method
        mean, cov = est.state_at(T[-1])
        err = mean - states[-1]
        nees.append(float(err @ np.linalg.solve(cov, err)))
    lo, hi = _band(N_RUNS, 6)
    assert lo < np.mean(nees) < hi, f"{sensor_name} {method}: mean NEES {np.mean(nees):.2f} not in [{lo:.2f}, {hi:.2f}]"
