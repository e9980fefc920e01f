"""Shared fixtures: the thesis's cameras (docs/sources.md, Lund 2002) and a throw."""

from __future__ import annotations

import numpy as np
import pytest

import estim

K2 = np.array([[456.2578, 0, 175.5991], [0, 485.4411, 113.8451], [0, 0, 1]])
K3 = np.array([[629.6043, 0, 194.6277], [0, 657.8963, 152.6292], [0, 0, 1]])


@pytest.fixture(autouse=True)
def _rerun_config_in_tmp(tmp_path_factory, monkeypatch):
    # The rerun CLI writes ~/.config/rerun on first use (docs/libraries.md).
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.getbasetemp() / "xdg"))


# The lund2002 scenario's aim points (datasets/scenarios/lund2002.toml): both
# cameras see all 20 samples of the thesis throw with a margin.
TARGET_CAM2 = (-1.7509, 0.1507, 1.1879)
TARGET_CAM3 = (-1.7663, -0.6152, 1.0832)


@pytest.fixture(scope="session")
def rig() -> estim.StereoRig:
    """The thesis's rig as in the lund2002 scenario (positions and K of eq. 4.10-4.13)."""
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), TARGET_CAM2, (320, 240), name="cam2")
    cam3 = estim.Camera.look_at(K3, (1.0, 0.5, 1.1), TARGET_CAM3, (320, 240), name="cam3")
    return estim.StereoRig(cam2, cam3)


@pytest.fixture(scope="session")
def distorted_rig(rig) -> estim.StereoRig:
    return estim.StereoRig(rig.cam_a.with_dist((-0.25, 0.08, 0.001, -0.0005, -0.01)),
                           rig.cam_b.with_dist((-0.2, 0.05, -0.001, 0.0008, 0.0)))


def thesis_throw(t_s: np.ndarray, g: float = 9.82) -> np.ndarray:
    """Eq. 4.7-4.9 (Lund 2002): the nominal throw, positions (N, 3) [m]."""
    v, theta, phi = 7.5, np.deg2rad(30.0), np.arctan(4.0)
    x = 0.0 - v * np.cos(theta) * np.sin(phi) * t_s
    y = 0.0 - v * np.cos(theta) * np.cos(phi) * t_s
    z = 1.0 + v * np.sin(theta) * t_s - 0.5 * g * t_s**2
    return np.column_stack([x, y, z])
