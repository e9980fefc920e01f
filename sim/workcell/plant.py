"""The workcell as the plant q -> c of `estim.jacnet.position`, and rendered against analytic observations.

`WorkcellPlant`: each call moves the arm (with repeatability noise) to the commanded
motor coordinates q and returns the measured visual coordinates c; `true_tool_position(q)`
gives the true end point of a command, to express positioning errors in mm.
`compare_modes` observes the same joints in both modes, without noise: the difference
is the rendering's own error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estim.errors import GeometryError, InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, as_points
from sim.workcell.cell import Observation, Workcell, check_mode

__all__ = ["ModeAgreement", "WorkcellPlant", "check_rng", "compare_modes"]


def check_rng(rng: object, needed: bool, what: str) -> None:
    """Raise `InvalidInputError` when a generator is `needed` (for the reason `what`) and `rng` is not one."""
    if needed and not isinstance(rng, np.random.Generator):
        raise InvalidInputError(f"rng must be a numpy.random.Generator ({what})")


@dataclass(eq=False)
class WorkcellPlant:
    """The workcell as a plant ``q -> c`` for `estim.jacnet.position`.

    Each call commands motor coordinates q (3,) = (column [m], shoulder,
    elbow [rad]), lets the arm land with its repeatability noise, and returns
    the measured visual coordinates c (dv,) [px]; NaN when an LED is not
    visible or the command is outside the joint limits (the arm refuses it;
    `last_reason` says which).

    Parameters
    ----------
    workcell : Workcell
    mode : "analytic" | "rendered"
    rng : numpy.random.Generator
        Required unless the workcell is noise-free.

    Attributes
    ----------
    n_calls : int
        Moves so far.
    last_observation : Observation or None
    last_reason : str
        "" after a successful measurement.
    """

    workcell: Workcell
    mode: str = "analytic"
    rng: np.random.Generator | None = None
    n_calls: int = field(init=False, default=0)
    last_observation: Observation | None = field(init=False, default=None)
    last_reason: str = field(init=False, default="")

    def __post_init__(self) -> None:
        if not isinstance(self.workcell, Workcell):
            raise InvalidInputError(f"workcell must be a sim.workcell.Workcell, got {type(self.workcell).__name__}")
        self.mode = check_mode(self.mode)
        noisy = not self.workcell.repeatability.is_zero or (self.mode == "analytic" and self.workcell.sigma_px > 0)
        check_rng(self.rng, noisy, "the workcell has repeatability or pixel noise")

    @property
    def dim_visual(self) -> int:
        return self.workcell.dim_visual

    @property
    def dim_motor(self) -> int:
        return 3

    def __call__(self, q: ArrayLike) -> FloatArray:
        """Move to `q` (3,) and measure: c (dv,) [px], NaN when not measurable."""
        qq = as_float_array(q, "q", (3,))
        self.n_calls += 1
        try:
            self.workcell.move(qq, self.rng)
        except GeometryError as exc:
            self.last_observation = None
            self.last_reason = f"command refused: {exc}"
            return np.full(self.dim_visual, np.nan)
        obs = self.workcell.observe(self.mode, self.rng)  # type: ignore[arg-type]
        self.last_observation = obs
        self.last_reason = obs.reason
        return np.array(obs.c_px)

    def true_tool_position(self, q: ArrayLike) -> FloatArray:
        """True end point [m] (N, 3) or (3,) of commands `q` (N, 3) or (3,), without repeatability noise."""
        qq, single = as_points(q, "q", 3)
        p = self.workcell.geometry.end_point(self.workcell.geometry.with_wrist(qq, self.workcell.gripper_yaw_rad))
        return p[0] if single else p

    def last_tool_position(self) -> FloatArray:
        """True end point [m] (3,) where the arm actually is now (after its noise)."""
        return self.workcell.tool_position()


@dataclass(frozen=True, eq=False)
class ModeAgreement:
    """Rendered against analytic (noise-free) observations at the same joints.

    Attributes
    ----------
    q4 : array, shape (N, 4)
        The joints compared.
    uv_diff_px : array, shape (N, 2, 2)
        Rendered minus analytic end point per camera (u, v) [px]; NaN where either is not visible.
    spot_diff_px : array, shape (N, 2, 2, 2)
        The same for each LED spot (camera, LED ordered by u, (u, v)) [px].
    angle_diff_rad : array, shape (N, 2)
        LED-line angle differences [rad].
    """

    q4: FloatArray
    uv_diff_px: FloatArray
    spot_diff_px: FloatArray
    angle_diff_rad: FloatArray

    @property
    def max_abs_px(self) -> float:
        """Largest |difference| of an end-point coordinate [px]."""
        return float(np.nanmax(np.abs(self.uv_diff_px)))

    @property
    def rms_px(self) -> float:
        """RMS of the end-point coordinate differences [px]."""
        return float(np.sqrt(np.nanmean(self.uv_diff_px**2)))


def compare_modes(workcell: Workcell, q: ArrayLike) -> ModeAgreement:
    """Observe each of the motor points `q` (N, 3) in both modes (no noise) and compare.

    The joints are set exactly (no repeatability draw) and the analytic spots
    carry no pixel noise, so the difference is the rendering's own error:
    pixel quantisation, remap interpolation, the sphere-image offset.
    """
    if not isinstance(workcell, Workcell):
        raise InvalidInputError(f"workcell must be a sim.workcell.Workcell, got {type(workcell).__name__}")
    qq, _ = as_points(q, "q", 3)
    n = qq.shape[0]
    uv = np.full((n, 2, 2), np.nan)
    spots = np.full((n, 2, 2, 2), np.nan)
    ang = np.full((n, 2), np.nan)
    q4 = np.empty((n, 4))
    for i in range(n):
        q4[i] = workcell.command(qq[i])
        workcell.set_joints(q4[i])
        r = workcell.observe("rendered")
        a = workcell.observe("analytic", pixel_noise=False)
        uv[i] = r.uv_px - a.uv_px
        spots[i] = np.stack([dr.spots_uv_px - da.spots_uv_px for dr, da in zip(r.detections, a.detections)])
        d = r.angle_rad - a.angle_rad
        ang[i] = (d + math.pi / 2) % math.pi - math.pi / 2  # angles are defined modulo pi
    return ModeAgreement(q4, uv, spots, ang)
