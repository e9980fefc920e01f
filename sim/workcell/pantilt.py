"""Orientable cameras: pan-tilt platforms and narrow lenses (the future work of Valencia 1996, section 6).

`docs/sources.md`: the paper proposes cameras on orientable platforms with a
narrower field of view, turned towards the tool, for more pixels per millimetre.
Here each of the workcell's two cameras stands on a pan-tilt platform at its
place: pan about the world vertical through the camera centre, tilt about the
camera's own x axis (``R = Rz(pan) R0 Rx(tilt)``), with a `NARROW_HFOV_DEG` lens
(mild barrel distortion). Nothing about the platform is calibrated:

`centre_on_tip` turns both platforms until the tool's end point is at the image
centre, with a mapping learned the same way as the network: the Jacobian of
the tip's image position with respect to the two platform angles, measured by
two small probing turns, then Newton steps with Broyden's update of that 2 x 2
Jacobian after every turn (`estim.jacnet.learning.broyden_update`), until the
tip is within `tol_px` of the centre.

`compare_orientable` positions the arm at the same random targets with the
fixed wide cameras (the paper's network, 680 nodes) and with the narrow turned
cameras (a small local network measured with the cameras in their new pose:
"then the static method runs with the cameras in that pose"), and reports the
true positioning error [mm] after 2 feedback cycles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from estim import Camera
from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork, position
from estim.jacnet.learning import broyden_update
from estim.typing import FloatArray
from estim.validation import as_int
from sim.workcell.cameras import DEFAULT_SIZE_PX, LEFT_POSITION, LEFT_TARGET, RIGHT_POSITION, RIGHT_TARGET
from sim.workcell.cameras import focal_for_hfov
from sim.workcell.cell import Workcell
from sim.workcell.measure import GridSpec, measure_grid
from sim.workcell.plant import WorkcellPlant

__all__ = ["NARROW_HFOV_DEG", "OrientableComparison", "centre_on_tip", "compare_orientable", "narrow_cameras",
           "turned"]

NARROW_HFOV_DEG = 40.0
_NARROW_DIST = (-0.05, 0.0, 0.0, 0.0, 0.0)


def narrow_cameras(hfov_deg: float = NARROW_HFOV_DEG) -> tuple[Camera, Camera]:
    """The two cameras at the workcell's places with a narrow lens, aimed as the wide ones (platform at zero)."""
    w, h = DEFAULT_SIZE_PX
    cams = []
    for name, pos, tgt in (("left", LEFT_POSITION, LEFT_TARGET), ("right", RIGHT_POSITION, RIGHT_TARGET)):
        f = focal_for_hfov(math.radians(hfov_deg), w, _NARROW_DIST)
        K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        cams.append(Camera.look_at(K, pos, tgt, (w, h), dist=_NARROW_DIST, name=name))
    return cams[0], cams[1]


def turned(camera: Camera, pan_rad: float, tilt_rad: float) -> Camera:
    """`camera` on its platform turned by (pan, tilt) [rad]: ``R = Rz(pan) R0 Rx(tilt)``, centre unchanged."""
    T = camera.T_world_cam.copy()
    T[:3, :3] = (Rotation.from_euler("z", pan_rad).as_matrix() @ T[:3, :3]
                 @ Rotation.from_euler("x", tilt_rad).as_matrix())
    return Camera(camera.K, T, camera.size_px, camera.dist, camera.name)


def _set_angles(cell: Workcell, base: tuple[Camera, Camera], angles: FloatArray) -> None:
    cell.cameras = (turned(base[0], *angles[0]), turned(base[1], *angles[1]))  # views follow


def _tip_uv(cell: Workcell) -> FloatArray:
    obs = cell.observe("analytic", pixel_noise=False)
    return np.stack([d.uv_px for d in obs.detections])  # (2, 2), NaN where not seen


@dataclass(frozen=True)
class Centring:
    """Outcome of `centre_on_tip`: platform angles (2 cameras, (pan, tilt)) [rad], turns made, final offsets [px]."""

    angles_rad: FloatArray
    turns: int
    offset_px: FloatArray

    @property
    def centred(self) -> bool:
        return bool(np.all(np.isfinite(self.offset_px)))


def centre_on_tip(cell: Workcell, base: tuple[Camera, Camera], angles_rad: FloatArray | None = None, *,
                  tol_px: float = 0.5, max_turns: int = 20, probe_rad: float = 0.01) -> Centring:
    """Turn both platforms until the tool's end point is at both images' centres (module docstring)."""
    angles = np.zeros((2, 2)) if angles_rad is None else np.array(angles_rad, dtype=np.float64)
    centre = np.array([(s - 1) / 2.0 for s in DEFAULT_SIZE_PX])
    _set_angles(cell, base, angles)
    uv = _tip_uv(cell)
    # a camera that does not see the tip scans: pan and tilt in steps of about a third of the field of view
    scan = [(pa, ti) for pa in (0.0, 0.25, -0.25, 0.5, -0.5) for ti in (0.0, 0.15, -0.15, 0.3)]
    for i in range(2):
        for pa, ti in scan:
            if np.isfinite(uv[i]).all():
                break
            angles[i] = (pa, ti)
            _set_angles(cell, base, angles)
            uv = _tip_uv(cell)
    if not np.isfinite(uv).all():
        raise InvalidInputError("the tip is not seen by both cameras anywhere in the platforms' scan")
    J = np.empty((2, 2, 2))  # per camera d(uv)/d(pan, tilt), probed
    for a in range(2):
        probe = angles.copy()
        probe[:, a] += probe_rad
        _set_angles(cell, base, probe)
        J[:, :, a] = (_tip_uv(cell) - uv) / probe_rad
    turns = 2
    for _ in range(max_turns):
        err = uv - centre
        if np.all(np.linalg.norm(err, axis=1) < tol_px):
            break
        step = -np.linalg.solve(J, err[:, :, None])[:, :, 0]
        step = np.clip(step, -0.3, 0.3)
        angles = angles + step
        _set_angles(cell, base, angles)
        new = _tip_uv(cell)
        turns += 1
        if not np.isfinite(new).all():
            raise InvalidInputError("the tip left a camera's view while turning")
        for i in range(2):  # Broyden on the forward 2 x 2 Jacobian (secant: angle step -> image step)
            if np.linalg.norm(step[i]) > 0:
                J[i] = broyden_update(J[i], step[i], new[i] - uv[i])
        uv = new
    return Centring(angles, turns, uv - centre)


@dataclass(frozen=True, eq=False)
class OrientableComparison:
    """Errors [mm] after 2 feedback cycles at the same targets: fixed wide against turned narrow cameras."""

    targets_world: FloatArray
    wide_mm: FloatArray
    narrow_mm: FloatArray
    turns: FloatArray
    narrow_hfov_deg: float

    def as_dict(self) -> dict[str, Any]:
        return {"n_targets": int(self.wide_mm.size), "narrow_hfov_deg": self.narrow_hfov_deg,
                "wide_mean_mm": float(np.mean(self.wide_mm)), "narrow_mean_mm": float(np.mean(self.narrow_mm)),
                "wide_mm": self.wide_mm.round(3).tolist(), "narrow_mm": self.narrow_mm.round(3).tolist(),
                "mean_platform_turns": float(np.mean(self.turns))}


def _true_pose(cell: Workcell, p: FloatArray) -> None:
    q = cell.geometry.inverse_kinematics(p, cell.gripper_yaw_rad)
    cell.set_joints(cell.command(q))


def compare_orientable(n_targets: int = 6, seed: int = 0, *, cycles: int = 2) -> OrientableComparison:
    """Wide fixed cameras vs narrow orientable ones on the same `n_targets` random targets (module docstring)."""
    n_targets = as_int(n_targets, "n_targets", min=1)
    rng = np.random.default_rng([seed, 60])
    grid = GridSpec()
    lo = np.asarray(grid.origin_world) + 0.03
    hi = np.asarray(grid.origin_world) + grid.spacing_m * (np.array(grid.shape) - 1) - 0.03
    pts = lo + (hi - lo) * rng.random((n_targets, 3))
    wide_mm, narrow_mm, turns = [], [], []
    base = narrow_cameras()
    with Workcell() as wide, Workcell(cameras=base) as narrow:
        m = measure_grid(wide, grid, "analytic", rng=np.random.default_rng([seed, 61]), progress=False)
        net = JacobianNetwork.fit(m.samples, method="factor_graph")
        plant = WorkcellPlant(wide, "analytic", np.random.default_rng([seed, 62]))
        nplant = WorkcellPlant(narrow, "analytic", np.random.default_rng([seed, 63]))
        for p in pts:
            # fixed wide cameras: the paper's network
            _true_pose(wide, p)  # the operator shows the target (what the cameras see with the tool there)
            target = wide.observe("analytic", pixel_noise=False).c_px
            r = position(net, target, plant, tol_px=1e-9, max_cycles=cycles)
            wide_mm.append(1e3 * float(np.linalg.norm(plant.last_tool_position() - p)))
            # narrow cameras: turn the platforms onto the shown tip, then a local network in that pose
            _true_pose(narrow, p)
            c = centre_on_tip(narrow, base)
            turns.append(c.turns)
            target_n = narrow.observe("analytic", pixel_noise=False).c_px
            approx = narrow.geometry.perturbed()
            p_approx = approx.end_point(approx.with_wrist(r.q, narrow.gripper_yaw_rad))  # where the wide net went
            local = GridSpec(shape=(3, 3, 3), spacing_m=0.02, origin_world=tuple(p_approx - 0.02))
            ml = measure_grid(narrow, local, "analytic", rng=np.random.default_rng([seed, 64, len(turns)]),
                              approx=approx, on_missing="drop", progress=False)
            lnet = JacobianNetwork.fit(ml.samples)
            position(lnet, target_n, nplant, tol_px=1e-9, max_cycles=cycles)
            narrow_mm.append(1e3 * float(np.linalg.norm(nplant.last_tool_position() - p)))
    return OrientableComparison(pts, np.array(wide_mm), np.array(narrow_mm), np.array(turns, dtype=float),
                                NARROW_HFOV_DEG)
