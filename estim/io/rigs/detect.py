"""Which calibration format a rig file is in, told from its content (not its suffix).

The signs, in the order they are tried:

- OpenCV FileStorage XML: an ``<opencv_storage>`` root;
- OpenCV FileStorage YAML: a ``%YAML`` directive or an ``!!opencv-matrix`` tag
  (cv2 writes both); FileStorage JSON: a JSON object with ``"type_id":
  "opencv-matrix"`` matrices. M1 and M2, or R and T without a camera matrix, make
  it OpenCV's stereo calibration (``"opencv-stereo"``);
- estim's TOML: parses as TOML with a ``[[cameras]]`` array;
- Kalibr camchain YAML: top-level ``cam0``, ``cam1``, ... each with ``intrinsics``;
- ROS camera_info YAML: ``camera_matrix`` as a ``{rows, cols, data}`` mapping.
"""

from __future__ import annotations

import re
from pathlib import Path

from estim.errors import DatasetError
from estim.io.rigs import filestorage, kalibr, opencv, ros
from estim.io.rigs import toml as toml_format

_YAML_DIRECTIVE = re.compile(r"\A\s*%YAML[: ]")


def detect_format(path: Path, text: str) -> str:
    """The format of a rig file: ``"opencv"``, ``"opencv-stereo"``, ``"toml"``, ``"kalibr"`` or ``"ros"``.

    Raises `DatasetError` naming the file when no format fits.
    """
    head = text.lstrip()[:4096]
    if head.startswith("<") and "<opencv_storage" in head:
        return opencv.kind(path, text)
    if _YAML_DIRECTIVE.match(text) or "!!opencv-matrix" in text:
        return opencv.kind(path, text)
    if head.startswith("{") and "opencv-matrix" in text and filestorage.json_document(text) is not None:
        return opencv.kind(path, text)
    if toml_format.looks_like(text):
        return "toml"
    doc = filestorage.read_yaml(path, text)
    if kalibr.looks_like(doc):
        return "kalibr"
    if ros.looks_like(doc):
        return "ros"
    if isinstance(doc, dict) and ("camera_matrix" in doc or "M1" in doc):
        return opencv.kind(path, text)
    keys = ", ".join(sorted(map(str, doc))[:12]) if isinstance(doc, dict) else type(doc).__name__
    raise DatasetError(f"{path}: not a rig file estim knows (OpenCV FileStorage YAML/XML, ROS camera_info, Kalibr "
                       f"camchain, estim TOML); its top level holds: {keys}")
