"""Camera model, camera rigs (N >= 1 cameras, stereo the n = 2 case), triangulation and planes."""

from estim.geometry.camera import Camera, Rig, StereoRig
from estim.geometry.plane import Plane
from estim.geometry.triangulation import triangulate, triangulation_covariance

__all__ = ["Camera", "Plane", "Rig", "StereoRig", "triangulate", "triangulation_covariance"]
