"""The rig and throw the estimator and geometry benchmarks measure on, built from estim alone.

The benchmarks must run without the simulator, so the cameras of the ``lund2002``
scenario (the thesis's two 320 x 240 cameras, eq. 4.10-4.13 of Lund 2002, aimed as in
datasets/scenarios/lund2002.toml) are written here as numbers and built with
`Camera.look_at`, exactly as the scenario loader builds them; a test checks that the
two rigs are the same.
"""

from __future__ import annotations

import numpy as np

from estim.geometry import Camera, StereoRig

__all__ = ["LUND2002_CAMERAS", "THESIS_X0", "lund2002_rig"]

# name, K [px], position [m], look-at point [m] (world frame), size [px]: datasets/scenarios/lund2002.toml
LUND2002_CAMERAS = (
    ("cam2", ((456.2578, 0.0, 175.5991), (0.0, 485.4411, 113.8451), (0.0, 0.0, 1.0)),
     (1.0, -0.5, 1.1), (-1.7509, 0.1507, 1.1879), (320, 240)),
    ("cam3", ((629.6043, 0.0, 194.6277), (0.0, 657.8963, 152.6292), (0.0, 0.0, 1.0)),
     (1.0, 0.5, 1.1), (-1.7663, -0.6152, 1.0832), (320, 240)),
)

# The thesis throw at release, [p (3) [m], v (3) [m/s]] in the world frame: 7.5 m/s at 30 deg
# elevation, azimuth atan(4), from (0, 0, 1) (eq. 4.7-4.9).
THESIS_X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
THESIS_X0.flags.writeable = False


def lund2002_rig() -> StereoRig:
    """The two cameras of the ``lund2002`` scenario as a `StereoRig` (no distortion)."""
    cams = [Camera.look_at(np.array(K), np.array(position), np.array(target), size, name=name)
            for name, K, position, target, size in LUND2002_CAMERAS]
    return StereoRig(cams[0], cams[1])
