"""``estim rig show|view|convert FILE...``: a calibrated rig from its files, printed, recorded or rewritten.

The files are any that `estim.io.load_rig` reads (OpenCV FileStorage YAML/XML,
ROS camera_info, a Kalibr camchain, estim's TOML; the format is told from the
content). ``show`` prints each camera: name, image size, K, distortion, centre in
world and viewing direction (the optical axis, the camera's +z, in world).
``view`` writes a Rerun recording of the rig (cameras, frustums, a ground grid).
``convert`` writes the rig in another format (`estim.io.save_rig`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim rig show`` and ``estim rig view``."""
    rig = sub.add_parser("rig", help="a calibrated rig from OpenCV, ROS, Kalibr or estim files: print or record it")
    rsub = rig.add_subparsers(dest="rig_command", required=True)
    for name, help_text in (("show", "print each camera: name, size, K, distortion, centre, viewing direction"),
                            ("view", "write a Rerun recording of the rig"),
                            ("convert", "write the rig in another format (toml, opencv, opencv-stereo, ros, kalibr)")):
        p = rsub.add_parser(name, help=help_text)
        p.add_argument("files", nargs="+", type=Path, metavar="FILE",
                       help="one file for the whole rig, or one per camera (OpenCV's stereo pair: two)")
        p.add_argument("--size-px", type=int, nargs=2, metavar=("W", "H"),
                       help="image size [px] for files that hold none (OpenCV's stereo calibration sample)")
        if name == "view":
            p.add_argument("--rrd", type=Path, required=True, help="the recording to write (.rrd)")
        if name == "convert":
            p.add_argument("--out", type=Path, required=True,
                           help="the file to write (a folder for per-camera formats and several cameras)")
            p.add_argument("--format", help="toml, opencv, opencv-stereo, ros or kalibr (default: from --out's suffix)")
        if name != "show":
            p.add_argument("--force", action="store_true", help="overwrite existing outputs")
        p.set_defaults(run={"show": run_show, "view": run_view, "convert": run_convert}[name])


def _load(args: argparse.Namespace):  # an estim.io.RigFile
    from estim.io import load_rig_file

    return load_rig_file(args.files, size_px=tuple(args.size_px) if args.size_px else None)


def describe(rig_file) -> str:  # rig_file: an estim.io.RigFile
    """The text `estim rig show` prints for a rig read from files."""
    rig = rig_file.rig
    files = ", ".join(str(p) for p in rig_file.paths)
    lines = [f"{rig.n_cameras} camera{'s' if rig.n_cameras != 1 else ''} ({rig_file.format}: {files})"]
    with np.printoptions(precision=6, suppress=True, linewidth=100):
        for cam in rig.cameras:
            axis = cam.T_world_cam[:3, 2]
            dist = "none" if cam.dist is None else np.array2string(cam.dist, separator=", ")
            lines += [f"{cam.name}: {cam.width} x {cam.height} px",
                      "  K = " + np.array2string(cam.K, separator=", ").replace("\n", "\n      "),
                      f"  dist (k1, k2, p1, p2, k3) = {dist}",
                      f"  centre in world [m] = {np.array2string(cam.c_world, separator=', ')}",
                      f"  viewing direction in world = {np.array2string(axis, separator=', ')}"]
            if cam.name in rig_file.time_shift_s:
                lines.append(f"  timeshift_cam_imu [s] = {rig_file.time_shift_s[cam.name]:.9g}")
    return "\n".join(lines)


def run_show(args: argparse.Namespace, outputs: Outputs) -> int:
    """Print the rig of the files."""
    print(describe(_load(args)))
    return 0


def run_view(args: argparse.Namespace, outputs: Outputs) -> int:
    """Write a Rerun recording of the rig of the files."""
    from estim.recording import log_ground_grid, log_rig, recording_to, workspace_bounds
    from estim.recording.blueprints import rig_blueprint

    outputs.check(args.rrd, "--rrd", ".rrd")
    rig = _load(args).rig
    centres = np.array([cam.c_world for cam in rig.cameras])
    ahead = centres + np.array([cam.T_world_cam[:3, 2] for cam in rig.cameras])  # 1 m along each optical axis
    lo, hi = workspace_bounds(centres, ahead)
    with recording_to(outputs.staged(args.rrd), blueprint=rig_blueprint(rig, bounds=(lo, hi)),
                      overwrite=False) as rec:
        log_rig(rec, rig)
        log_ground_grid(rec, (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))
    outputs.say_recording(args.rrd)
    return 0


def run_convert(args: argparse.Namespace, outputs: Outputs) -> int:
    """Write the rig of the files in the format asked for (Kalibr's time shifts carried over)."""
    from estim.io import save_rig
    from estim.io.rigs import format_for

    format_for(args.out, args.format)  # a bad --format or suffix fails before anything is read
    rig_file = _load(args)
    if args.out.suffix:     # one file: staged, published when the command succeeds
        save_rig(rig_file.rig, outputs.staged(args.out), args.format, time_shift_s=rig_file.time_shift_s)
        print(f"wrote {args.out}")
        return 0
    for path in save_rig(rig_file.rig, args.out, args.format, overwrite=args.force,   # a folder of files
                         time_shift_s=rig_file.time_shift_s):
        print(f"wrote {path}")
    return 0
