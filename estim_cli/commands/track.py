"""``estim track``: one ball flight estimated from a calibrated rig and a detection file.

    estim track --rig RIG --detections DET.csv [--estimator NAME] [--table z=0.76] [--plane y=-1.5]
                [--json OUT] [--rrd OUT] [--force] [--quiet]

The rig is any file(s) `estim.io.load_rig` reads; the detections are pixels
(``t_s, camera, u_px, v_px[, sigma_px]``) or 3-D points (``t_s, x_m, y_m, z_m[, shot_id]``;
no rig needed, `estim.PointModel` with ``--sigma-m``). With ``--time-offsets zero`` (the default) the
cameras share a clock and the pixel detections are put on common frames: stamps closer than
half the frame period are one frame (`estim.track_report.pixel_frames`). With
``--time-offsets estimate`` each camera keeps its own clock: every detection enters at its own
stamp, and one offset per camera after the first is estimated with the flight (gtsam batch,
isam2 causal; prior sd ``--time-offset-sd-s``), reported in the JSON's ``time_offsets_s``.

Estimators (`estim estimators`): a batch name (thesis, lsq, gtsam, ...) solves once over
the whole flight and reports the smoothed state at every frame; an online one (kf, ekf,
ukf, isam2, fixed_lag, run causally) reports the filtered state after each frame and,
for the bounces and the crossing, its estimate after the last frame. The default is
``gtsam``, and ``gtsam_bounce`` with ``--table``; any estimator given a table tracks
through the bounce (its name gets ``_bounce``), and a ``_bounce`` name needs ``--table``.
The JSON schema is in docs/architecture.md, "What the commands write". Never imports `sim`.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import EstimError
from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs

DEFAULT_ESTIMATOR = "gtsam"
DEFAULT_SIGMA_PX = 0.5
DEFAULT_SIGMA_M = 0.003
_AXIS_VALUE = re.compile(r"\s*([xyz])\s*=\s*(\S+)\s*\Z")


def add_parser(sub: Subcommands) -> None:
    """Add ``estim track``."""
    p = sub.add_parser("track", help="estimate one ball flight from a rig and a detection file (pixels or points)")
    p.add_argument("--rig", type=Path, action="append", metavar="FILE",
                   help="rig file (repeat for one file per camera); not needed for 3-D point detections")
    p.add_argument("--detections", type=Path, required=True, metavar="FILE",
                   help="detections, CSV or Parquet: t_s, camera, u_px, v_px[, sigma_px] or t_s, x_m, y_m, z_m")
    p.add_argument("--estimator", metavar="NAME",
                   help=f"estimator name (`estim estimators`); default {DEFAULT_ESTIMATOR}, "
                        f"{DEFAULT_ESTIMATOR}_bounce with --table")
    p.add_argument("--sigma-px", type=float, metavar="S",
                   help=f"pixel noise [px] (default: the file's median sigma_px, else {DEFAULT_SIGMA_PX})")
    p.add_argument("--sigma-m", type=float, metavar="S",
                   help=f"3-D point noise [m] for point detections (default {DEFAULT_SIGMA_M})")
    p.add_argument("--shot", metavar="ID", help="the shot_id to track, for a point file of several shots")
    p.add_argument("--time-offsets", choices=("zero", "estimate"), default="zero",
                   help="zero (default): the cameras share a clock; estimate: each camera's clock offset is "
                        "estimated (estimators gtsam and isam2)")
    p.add_argument("--time-offset-sd-s", type=float, metavar="S",
                   help="prior standard deviation of each estimated clock offset [s] (default 0.02)")
    p.add_argument("--table", metavar="z=Z", help="a level ITTF table whose playing surface is at height Z [m]")
    p.add_argument("--plane", metavar="AXIS=VALUE", help="report the crossing of the plane x=X, y=Y or z=Z [m]")
    p.add_argument("--max-gap-s", type=float, metavar="S",
                   help="measured frames further apart begin a new throw (default 0.5 s): a batch estimator "
                        "refuses such a track, a causal one starts afresh; raise it for one long occlusion")
    p.add_argument("--robust", choices=("huber", "cauchy"),
                   help="a robust kernel on the detections, and those that fail the gate then removed "
                        "(batch estimators gtsam, thesis, lsq; the causal ones gate each frame anyway)")
    p.add_argument("--magnus-k", type=float, metavar="K",
                   help="the ball's Magnus constant k_M (needed by the _spin estimators)")
    p.add_argument("--json", type=Path, help="write the estimate as JSON")
    p.add_argument("--rrd", type=Path, help="write a Rerun recording: rig, detections, estimated flight")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="print only the files written")
    p.set_defaults(run=run)


def _axis_value(text: str, flag: str, axes: str) -> tuple[str, float]:
    """``'y=-1.5'`` -> ``('y', -1.5)``, the axis one of `axes`."""
    from estim.validation import as_float

    m = _AXIS_VALUE.match(text)
    if not m or m.group(1) not in axes:
        forms = " or ".join(f"{a}=VALUE" for a in axes)
        raise EstimError(f"{flag} must be {forms} [m], got {text!r}")
    try:
        value = float(m.group(2))
    except ValueError:
        raise EstimError(f"{flag} {m.group(1)}= must be a number [m], got {m.group(2)!r}") from None
    return m.group(1), as_float(value, f"{flag} {m.group(1)} [m]")


def _plane(text: str | None):  # -> estim.Plane | None
    from estim.geometry.plane import Plane

    if text is None:
        return None
    axis, value = _axis_value(text, "--plane", "xyz")
    normal = np.eye(3)["xyz".index(axis)]
    return Plane(value * normal, normal)


def _table(text: str | None):  # -> estim.Table | None
    from estim.ballistic.motion.table import Table

    if text is None:
        return None
    if not _AXIS_VALUE.match(text) and Path(text).suffix:
        raise EstimError(f"--table takes z=Z (a level ITTF table at height Z [m]); a table file ({text}) is not "
                         "supported yet")
    _, z = _axis_value(text, "--table", "z")
    return Table.level(z)


def _spec(name: str | None, table: Any, robust: str | None = None):  # -> EstimatorSpec
    from estim.ballistic import registry

    if name is None:
        name = DEFAULT_ESTIMATOR + ("_bounce" if table is not None else "")
    spec = registry.parse(name.strip(), robust=robust)
    if spec.bounce and table is None:
        raise EstimError(f"--estimator {spec.name} tracks through a bounce: give the table, --table z=Z "
                         "(the playing surface's height [m])")
    return spec


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Estimate the flight, print a summary, write --json / --rrd."""
    from estim.ballistic import PointModel
    from estim.io import load_detections, load_rig_file
    from estim.io.detections import PixelDetections
    from estim.track_report import pixel_frames, report, track_flight
    from estim.validation import as_float

    table = _table(args.table)
    plane = _plane(args.plane)
    spec = _spec(args.estimator, table, args.robust)
    if args.sigma_m is not None:
        as_float(args.sigma_m, "--sigma-m", positive=True)
    if args.magnus_k is not None:
        as_float(args.magnus_k, "--magnus-k", min=0.0)
    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")

    rig = load_rig_file(args.rig).rig if args.rig else None
    detections = load_detections(args.detections, rig=rig)
    options: dict[str, Any] = {"bounce": table}
    if args.max_gap_s is not None:
        from estim.ballistic import OutlierPolicy

        options["policy"] = OutlierPolicy(max_gap_s=as_float(args.max_gap_s, "--max-gap-s", positive=True))
    if args.magnus_k is not None:
        options["magnus_k"] = args.magnus_k
    if isinstance(detections, PixelDetections):
        if rig is None:
            raise EstimError(f"{args.detections} holds pixel detections: give the cameras' calibration, --rig FILE")
        if args.sigma_m is not None or args.shot is not None:
            raise EstimError("--sigma-m and --shot are for 3-D point detections; "
                             f"{args.detections} holds pixels (use --sigma-px)")
        if args.time_offsets == "estimate":
            if spec.backend not in ("gtsam", "isam2"):
                raise EstimError(f"--time-offsets estimate needs the estimator gtsam (batch) or isam2 (causal), "
                                 f"not {spec.name}")
            track = detections.pixel_track(rig)          # every detection at its own camera's stamp
            options["time_offsets"] = "estimate"
            if args.time_offset_sd_s is not None:
                options["time_offset_sd_s"] = as_float(args.time_offset_sd_s, "--time-offset-sd-s", positive=True)
        else:
            if args.time_offset_sd_s is not None:
                raise EstimError("--time-offset-sd-s is the prior of estimated offsets: give --time-offsets estimate")
            track = pixel_frames(detections, rig)
        sensor: Any = rig
        options["sigma_px"] = args.sigma_px if args.sigma_px is not None else _file_sigma_px(detections)
        names = list(rig.names)
    else:
        if args.sigma_px is not None:
            raise EstimError(f"--sigma-px is for pixel detections; {args.detections} holds 3-D points "
                             "(use --sigma-m [m])")
        if args.time_offsets == "estimate":
            raise EstimError(f"--time-offsets estimate is for the pixels of cameras on their own clocks; "
                             f"{args.detections} holds 3-D points (one clock)")
        track = _shot(detections, args.shot, args.detections)
        sensor = PointModel(sigma_m=args.sigma_m if args.sigma_m is not None else DEFAULT_SIGMA_M)
        names = list(rig.names) if rig is not None else []
    flight = track_flight(spec, sensor, track, plane=plane, **options)
    out = report(flight, camera_names=names)
    if not args.quiet:
        print(summary(out, args))
    outputs.write_json(args.json, out)
    if args.rrd is not None:
        if flight.estimate.time_offsets is not None:
            from estim.ballistic.clock import shifted_track

            track = shifted_track(track, flight.estimate.time_offsets.offsets_s)   # the detections on one clock
        _write_recording(outputs, args.rrd, rig, track, flight, table, plane)
        outputs.say_recording(args.rrd)
    return 0


def _file_sigma_px(detections) -> float:  # detections: PixelDetections
    sig = [c.sigma_px for c in detections.cameras if c.sigma_px is not None]
    return float(np.median(np.concatenate(sig))) if sig else DEFAULT_SIGMA_PX


def _shot(detections, shot: str | None, path: Path):  # -> PointTrack
    if shot is None:
        if len(detections.tracks) > 1:
            raise EstimError(f"{path} holds {len(detections.tracks)} shots: pick one with --shot ID "
                             f"(shots: {', '.join(detections.shot_ids[:10])}{', ...' if len(detections.tracks) > 10 else ''})")
        return detections.track
    if shot not in detections.tracks:
        raise EstimError(f"{path} has no shot {shot!r} (shots: {', '.join(detections.shot_ids[:10])})")
    return detections.tracks[shot]


def summary(out: dict[str, Any], args: argparse.Namespace) -> str:
    """The lines `estim track` prints about the report `out`."""
    mode = "causal, the filtered state after each frame" if out["causal"] else "batch, smoothed"
    lines = [f"{out['estimator']} ({mode}): {len(out['states'])} states from {out['n_frames']} frames"]
    if out["states"]:
        s = out["states"][-1]
        sd = np.sqrt(np.diag(np.array(s["cov"], dtype=float)))
        p, v = s["p_world"], s["v_world"]
        lines.append(f"  last state t = {s['t_s']:.4f} s: p = ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m "
                     f"+- {1e3 * sd[:3].max():.1f} mm, v = ({v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f}) m/s")
    for b in out["bounces"]:
        p = b["p_world"]
        lines.append(f"  bounce{' (predicted)' if b['predicted'] else ''} t = {b['t_s']:.4f} s at "
                     f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m")
    if out["crossing"] is not None:
        c = out["crossing"]
        p = c["p_world"]
        lines.append(f"  crossing of {args.plane} t = {c['t_s']:.4f} s at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m")
    elif args.plane is not None:
        lines.append(f"  no crossing of {args.plane}: {out['crossing_note']}")
    if any(out["time_offsets_s"].values()) or any(out["time_offsets_sd_s"].values()):
        names = list(out["time_offsets_s"])
        parts = [f"{n} {1e3 * out['time_offsets_s'][n]:+.3f} ± {1e3 * out['time_offsets_sd_s'][n]:.3f} ms"
                 for n in names[1:]]
        lines.append(f"  clock offsets (added to each camera's stamps; {names[0]} is the reference): "
                     + ", ".join(parts))
    if out["flags"]:
        lines.append(f"  flags: {', '.join(out['flags'])}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------- the recording
ESTIMATE_ENTITY = "world/estimate"
DETECTIONS_3D_ENTITY = "world/detections"
TABLE_ENTITY = "world/table"
PATH_STEP_S = 0.002
PATH_AHEAD_S = 0.6
"""How far past the last frame [s] the recorded path runs, to the predicted bounces and the crossing."""


def _flight_path(flight, t_first_s: float, t_last_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The estimated flight every `PATH_STEP_S` from `t_first_s` to `t_last_s` [s] (through the bounces)."""
    est = flight.estimate
    t = np.arange(t_first_s, t_last_s + 0.5 * PATH_STEP_S, PATH_STEP_S)
    p = np.array([est.state_at(float(tk))[0][:3] for tk in t]).reshape(-1, 3)
    return t, p


def _write_recording(outputs: Outputs, path: Path, rig, track, flight, table, plane) -> None:
    """The rig, the table, each camera's detections (2-D; 3-D points for a point file), the estimated
    flight (per-frame states, the path through the bounces, reprojected into each image), the bounces
    and the crossing."""
    import rerun as rr
    import rerun.blueprint as rrb

    from estim.recording import (
        default_blueprint,
        estimate_color,
        log_ground_grid,
        log_rig,
        log_trajectory,
        recording_to,
        workspace_bounds,
    )
    from estim.recording.blueprints import collapsed_panels, workspace_eye
    from estim.recording.scene import log_frame, log_plane
    from estim.recording.series import log_pixel_series
    from estim.tracks import PixelTrack

    t_frames = np.asarray(track.t_s, dtype=float)
    ahead = [b.t_s for b in flight.estimate.bounces] + ([flight.crossing.t_s] if flight.crossing is not None else [])
    t_end = min(max([float(t_frames[-1])] + ahead) + 0.05, float(t_frames[-1]) + PATH_AHEAD_S)
    _, p_path = _flight_path(flight, float(t_frames[0]), t_end)
    t_states = np.array([s.t_s for s in flight.states])
    p_states = np.array([s.mean[:3] for s in flight.states]).reshape(-1, 3)
    pts = [p_path]
    if rig is not None:
        pts.append(np.array([c.c_world for c in rig.cameras]))
    if table is not None:
        pts.append(table.corners_world())
    lo, hi = workspace_bounds(*pts)
    if rig is not None:
        blueprint = default_blueprint(rig, bounds=(lo, hi))
    else:
        blueprint = rrb.Blueprint(rrb.Spatial3DView(origin="world", name="workspace",
                                                    eye_controls=workspace_eye(lo, hi)), *collapsed_panels())
    color = estimate_color(flight.estimate.method)
    with recording_to(outputs.staged(path), blueprint=blueprint, overwrite=False) as rec:
        if rig is not None:
            log_rig(rec, rig)
        else:
            rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        log_ground_grid(rec, (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))
        if table is not None:
            corners = table.corners_world()
            rec.log(TABLE_ENTITY, rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                                            albedo_factor=(30, 90, 60, 160)), static=True)
            rec.log(f"{TABLE_ENTITY}/outline", rr.LineStrips3D([np.vstack([corners, corners[:1]])],
                                                               radii=rr.Radius.ui_points(1.5),
                                                               colors=(230, 230, 230)), static=True)
        if isinstance(track, PixelTrack):
            for k, (t, uv) in enumerate(zip(t_frames, track.uv_px)):
                log_frame(rec, k, float(t), rig, uv, detection_radius_px=8.0)
            log_pixel_series(rec, rig, track)
            rec.reset_time()
            for i, cam in enumerate(rig.cameras):
                uv = track.uv_px[:, i]
                rec.log(f"world/{cam.name}/image/detections", rr.Points2D(uv[np.isfinite(uv).all(axis=1)],
                                                                         radii=rr.Radius.ui_points(2.0),
                                                                         colors=(255, 200, 0)), static=True)
        else:
            log_trajectory(rec, t_frames, track.p_world, DETECTIONS_3D_ENTITY, radius_m=0.01,
                           color=(255, 200, 0))
        if len(t_states):
            frames = np.searchsorted(t_frames, t_states - 1e-9)
            log_trajectory(rec, t_states, p_states, f"{ESTIMATE_ENTITY}/ball", frames=frames, radius_m=0.04,
                           color=color, path_entity=f"{ESTIMATE_ENTITY}/states_path")
        rec.reset_time()
        rec.log(f"{ESTIMATE_ENTITY}/path", rr.LineStrips3D([p_path], radii=rr.Radius.ui_points(2.0), colors=color),
                static=True)
        if rig is not None:
            for cam in rig.cameras:
                uv = cam.project(p_path)
                ok = np.isfinite(uv).all(axis=1)
                rec.log(f"world/{cam.name}/image/estimate",
                        rr.LineStrips2D([uv[ok]], radii=rr.Radius.ui_points(1.5), colors=color), static=True)
        bounces = flight.estimate.bounces
        if bounces:
            rec.log(f"{ESTIMATE_ENTITY}/bounces",
                    rr.Points3D([b.p_world for b in bounces], radii=0.03, colors=(255, 60, 60),
                                labels=[f"bounce{' (predicted)' if b.predicted else ''} t = {b.t_s:.3f} s"
                                        for b in bounces]), static=True)
        c = flight.crossing
        if c is not None:
            log_plane(rec, c.p_world, plane.normal, 1.0)
            rec.log(f"{ESTIMATE_ENTITY}/crossing", rr.Points3D([c.p_world], radii=0.03, colors=(255, 255, 255),
                                                               labels=[f"crossing t = {c.t_s:.3f} s"]), static=True)
