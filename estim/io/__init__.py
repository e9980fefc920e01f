"""Reading and writing estim's files (datasets of stereo throws, rigs, detections)."""

from estim.io.dataset import (
    SCHEMA_VERSION,
    Dataset,
    Throw,
    camera_from_dict,
    camera_to_dict,
    load_dataset,
    save_dataset,
)
from estim.io.detection_writer import save_detections
from estim.io.detections import CameraDetections, PixelDetections, PointDetections, load_detections
from estim.io.rigs import RigFile, load_rig, load_rig_file, save_rig

__all__ = [
    "SCHEMA_VERSION",
    "CameraDetections",
    "Dataset",
    "PixelDetections",
    "PointDetections",
    "RigFile",
    "Throw",
    "camera_from_dict",
    "camera_to_dict",
    "load_dataset",
    "load_detections",
    "load_rig",
    "load_rig_file",
    "save_dataset",
    "save_detections",
    "save_rig",
]
