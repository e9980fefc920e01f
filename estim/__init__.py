"""estim: probabilistic estimation for visual robot control.

Camera models, rigs and triangulation (`estim.geometry`), pixel and point
tracks (`estim.tracks`), ballistic estimation (`estim.ballistic`), metrics and
statistics (`estim.evaluation`), the network of Jacobians (`estim.jacnet`), dataset files
(`estim.io`) and Rerun recordings (`estim.recording`). The most used names are
re-exported here.
"""

from estim.ballistic import (
    BallisticEstimate,
    BallisticModel,
    Crossing,
    OnlineTracker,
    PixelModel,
    PhysicalBounce,
    PointModel,
    Table,
    crlb_crossing,
    crlb_time_offsets,
    crlb_track,
    estimate_ballistic,
)
from estim.errors import (
    ConvergenceError,
    DatasetError,
    EstimError,
    GeometryError,
    InsufficientDataError,
    InvalidInputError,
    ScenarioError,
)
from estim.geometry import Camera, Plane, Rig, StereoRig, triangulate, triangulation_covariance
from estim.tracks import PixelTrack, PointTrack, StereoTrack

__version__ = "0.1.0"

__all__ = [
    "BallisticEstimate",
    "BallisticModel",
    "Camera",
    "Crossing",
    "OnlineTracker",
    "PixelModel",
    "PhysicalBounce",
    "PointModel",
    "Table",
    "crlb_crossing",
    "crlb_time_offsets",
    "crlb_track",
    "estimate_ballistic",
    "ConvergenceError",
    "DatasetError",
    "EstimError",
    "GeometryError",
    "InsufficientDataError",
    "InvalidInputError",
    "Plane",
    "PixelTrack",
    "PointTrack",
    "Rig",
    "ScenarioError",
    "StereoRig",
    "StereoTrack",
    "__version__",
    "triangulate",
    "triangulation_covariance",
]
