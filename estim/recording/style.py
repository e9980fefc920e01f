"""Colours: one fixed colour per estimator, fit and motor axis, the same in every view and plot.

Estimator colours are keyed by name (`estimator_color`), so ``isam2`` is orange in
`estim catch`, `estim compare` and every view of both. The truth is green (the
ball, thesis eq. 6.1) and white (the true crossing); the cameras' pixel series use
greys and sands that no estimator uses.
"""

from __future__ import annotations

import zlib

Color = tuple[int, int, int]

BALL_GREEN: Color = (0, 127, 0)  # thesis eq. 6.1: the ball's colour
TRUTH_COLOR: Color = (255, 255, 255)
PATH_COLOR: Color = (0, 200, 0)
DETECTION_COLOR: Color = (255, 40, 40)
CANDIDATE_COLOR: Color = (255, 210, 0)
BOUNDS_COLOR: Color = (255, 255, 0)
PLANE_COLOR = (80, 140, 255, 50)
PLANE_EDGE_COLOR: Color = (80, 140, 255)
GROUND_COLOR: Color = (85, 85, 85)
PLANE_GRID_COLOR: Color = (70, 70, 70)
CAPTURE_COLOR: Color = (200, 200, 200)
ARM_COLOR: Color = (230, 120, 30)

# Fixed palette keyed by estimator name (matplotlib's tab20 family, no pure green or red:
# those are the ball and the detections).
ESTIMATOR_COLORS: dict[str, Color] = {
    "thesis": (190, 190, 190),
    "lsq": (140, 86, 75),
    "kf": (31, 119, 180),
    "ekf": (23, 190, 207),
    "ukf": (148, 103, 189),
    "ukf_drag": (227, 119, 194),
    "gtsam": (188, 189, 34),
    "gtsam_drag": (255, 187, 120),
    "gtsam_known_drag": (174, 199, 232),
    "isam2": (255, 127, 14),
    "fixed_lag": (240, 228, 66),
}
_EXTRA_COLORS: tuple[Color, ...] = ((197, 176, 213), (196, 156, 148), (247, 182, 210), (219, 219, 141),
                                    (158, 218, 229), (255, 152, 150))

# Pixel series per camera (index in the rig) and coordinate.
CAMERA_SERIES_COLORS: tuple[dict[str, Color], ...] = (
    {"u": (235, 235, 235), "v": (150, 150, 150)},
    {"u": (230, 200, 140), "v": (160, 130, 80)},
    {"u": (200, 170, 230), "v": (130, 100, 170)},
)

# The network of Jacobians: one colour per fit, one per motor axis (none of them the targets' red).
FIT_COLORS: dict[str, Color] = {"finite_difference": (66, 165, 245), "factor_graph": (255, 167, 38)}
MOTOR_COLORS: tuple[Color, ...] = ((0, 200, 200), (230, 90, 230), (240, 220, 60), (160, 160, 160))
NODE_COLOR: Color = (120, 120, 200)
TARGET_COLOR: Color = (255, 40, 40)
TOOL_COLOR: Color = (0, 200, 100)


def _shade(color: Color, towards: int, amount: float) -> Color:
    return tuple(int(round((1 - amount) * c + amount * towards)) for c in color)  # type: ignore[return-value]


def estimator_color(name: str) -> Color:
    """The fixed colour of estimator `name`.

    The palette's names have their own colours; a registry variant ``<backend>_drag``,
    ``_spin`` or ``_drag_spin`` of a backend in the palette gets the backend's hue, lighter
    (drag), darker (spin) or much lighter (both); any other name a stable extra colour.
    """
    if name in ESTIMATOR_COLORS:
        return ESTIMATOR_COLORS[name]
    for suffix, towards, amount in (("_drag_spin", 255, 0.6), ("_drag", 255, 0.35), ("_spin", 0, 0.35)):
        base = name.removesuffix(suffix)
        if base != name and base in ESTIMATOR_COLORS:
            return _shade(ESTIMATOR_COLORS[base], towards, amount)
    return _EXTRA_COLORS[zlib.crc32(name.encode()) % len(_EXTRA_COLORS)]


def fit_color(fit: str) -> Color:
    """The colour of a Jacobian-network fit (stable for any name)."""
    return FIT_COLORS.get(fit, _EXTRA_COLORS[zlib.crc32(fit.encode()) % len(_EXTRA_COLORS)])


def camera_series_color(index: int, coord: str) -> Color:
    """Colour of the pixel series `coord` (``u``/``v``) of the rig's camera `index`."""
    return CAMERA_SERIES_COLORS[index % len(CAMERA_SERIES_COLORS)][coord]
