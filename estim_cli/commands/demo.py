"""``estim demo``: the main job, `estim catch` of the lund2002 scenario with its recording, into a folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.errors import EstimError
from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim demo``."""
    demo = sub.add_parser("demo", help="the main job: `estim catch` of lund2002 with its recording in out/")
    demo.add_argument("--out-dir", type=Path, default=Path("out"), help="where to write (default ./out; rewritten)")
    demo.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(run=run)


def catch_argv(out_dir: Path, spawn: bool, quiet: bool = False) -> list[str]:
    """The `estim catch` command line the demo runs: lund2002, catch.rrd and catch.json in `out_dir`."""
    argv = ["catch", "--scenario", "lund2002", "--rrd", str(out_dir / "catch.rrd"),
            "--json", str(out_dir / "catch.json"), "--force"]
    return argv + (["--spawn"] if spawn else []) + (["--quiet"] if quiet else [])


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Make --out-dir if need be and run ``estim catch`` into it (`catch_argv`)."""
    from estim_cli.app import build_parser

    out = args.out_dir
    if out.exists() and not out.is_dir():
        raise EstimError(f"--out-dir {out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EstimError(f"--out-dir {out}: cannot make the folder: {exc.strerror or exc}") from None
    catch_args = build_parser().parse_args(catch_argv(out, args.spawn, args.quiet))
    return catch_args.run(catch_args, Outputs(outputs.stack, force=catch_args.force))
