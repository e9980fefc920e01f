"""The thesis throw and catch plane the design tests share."""

from __future__ import annotations

import numpy as np

import estim

T_S = np.arange(20) * 0.03          # the thesis's 20 frames at 33.3 Hz [s]
PLANE = estim.Plane.x_equals(-3.0)  # 1 m in front of the robot


def thesis_state(speed: float = 7.5, elevation_deg: float = 30.0) -> np.ndarray:
    """[p0, v0] at release (eq. 4.7-4.9, Lund 2002), optionally faster or steeper."""
    el, az = np.deg2rad(elevation_deg), np.arctan(4.0)
    v = speed * np.array([-np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az), np.sin(el)])
    return np.r_[0.0, 0.0, 1.0, v]
