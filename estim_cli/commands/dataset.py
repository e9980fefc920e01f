"""``estim dataset make`` (simulate throws into a dataset file) and ``estim dataset info``."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim_cli.args import Subcommands, add_executor_options, add_mode_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim dataset make`` and ``estim dataset info``."""
    p = sub.add_parser("dataset", help="make or inspect dataset files")
    dsub = p.add_subparsers(dest="dataset_command", required=True)
    make = dsub.add_parser("make", help="simulate throws of a scenario into one dataset file")
    make.add_argument("scenario", help="built-in scenario name (see `estim scenarios`) or a .toml path")
    make.add_argument("--out", required=True, type=Path, help="output file (.npz)")
    make.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    make.add_argument("--throws", type=int, default=1, help="number of throws (default 1)")
    add_mode_options(make)
    make.add_argument("--images", action="store_true", help="store the rendered images (with --render)")
    make.add_argument("--force", action="store_true", help="overwrite an existing output file")
    make.add_argument("--quiet", action="store_true", help="no progress bar")
    add_executor_options(make)
    make.set_defaults(run=run_make)
    info = dsub.add_parser("info", help="print what a dataset file holds")
    info.add_argument("file", type=Path)
    info.set_defaults(run=run_info)


def run_make(args: argparse.Namespace, outputs: Outputs) -> int:
    """Simulate the throws (`sim.generate.make_dataset`) and save them (`estim.io.save_dataset`)."""
    from estim.errors import DatasetError
    from estim.io import save_dataset
    from sim.generate import make_dataset
    from sim.scenario import load_scenario

    outputs.check(args.out, "--out", ".npz")
    scenario = load_scenario(args.scenario)
    mode = args.mode or scenario.noise.mode
    if args.images and mode != "render":
        raise DatasetError("--images needs rendered detections (--render)")
    ds = make_dataset(scenario, seed=args.seed, n_throws=args.throws, mode=mode, keep_images=args.images,
                      progress=not args.quiet, executor=executor(args))
    staged = save_dataset(ds, outputs.staged(args.out))      # published when the command succeeds
    print(f"wrote {args.out} ({staged.stat().st_size / 1024:.0f} KiB): {ds}")
    return 0


def run_info(args: argparse.Namespace, outputs: Outputs) -> int:
    """Print the dataset, its cameras, its frames and detection rate, and the versions that made it."""
    import numpy as np

    from estim.io import load_dataset

    ds = load_dataset(args.file)
    print(ds)
    for cam in ds.rig.cameras:
        print(f"  {cam}")
    first = ds.throws[0]
    detected = np.mean([t.track.detected.mean() for t in ds.throws])
    rate = f"{1 / np.diff(first.t_s).mean():.2f} Hz" if first.t_s.shape[0] > 1 else "one frame"
    print(f"  frames: {first.t_s.shape[0]} at {rate}; detected {100 * detected:.1f} % of camera-frames")
    print("  versions: " + (", ".join(f"{k} {v}" for k, v in sorted(ds.versions.items())) or "unknown"))
    return 0
