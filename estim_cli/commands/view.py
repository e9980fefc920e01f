"""``estim view``: a Rerun recording of a dataset file, written or shown in the viewer."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.errors import EstimError
from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim view``."""
    view = sub.add_parser("view", help="write a Rerun recording of a dataset (or open the viewer)")
    view.add_argument("file", type=Path, help="dataset file (.npz)")
    view.add_argument("--rrd", type=Path, help="recording to write (.rrd)")
    view.add_argument("--spawn", action="store_true", help="also open the Rerun viewer")
    view.add_argument("--force", action="store_true", help="overwrite an existing recording")
    view.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Write (`--rrd`) or show (`--spawn`) `estim.recording.write_dataset_recording` of the file."""
    from estim.io import load_dataset
    from estim.recording import write_dataset_recording

    rrd = args.rrd
    if rrd is None and not args.spawn:
        raise EstimError("give --rrd OUT.rrd to write a recording, or --spawn to open the viewer (or both)")
    outputs.check(rrd, "--rrd", ".rrd")
    ds = load_dataset(args.file)
    path = write_dataset_recording(ds, outputs.staged(rrd), overwrite=False, spawn=args.spawn)
    if path is not None:
        from estim.recording import viewer_hint

        print(f"wrote {rrd} ({path.stat().st_size / 1024:.0f} KiB); open it with `{viewer_hint(rrd)}`")
    return 0
