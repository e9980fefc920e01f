"""The argument parser of every command and the arguments several commands share."""

from __future__ import annotations

import argparse
from typing import Any, Protocol

from estim.errors import EstimError
from estim.validation import as_float, as_int

__all__ = ["Parser", "Subcommands", "add_executor_options", "add_mode_options", "check_common_args", "executor"]


class Subcommands(Protocol):
    """What ``parser.add_subparsers()`` returns, as each command module uses it (``add_parser``)."""

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser: ...


class Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other user error: ``estim: error: ...``, status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        where = self.prog.removeprefix("estim").strip()
        self.exit(2, f"estim: error: {where + ': ' if where else ''}{message} (see `{self.prog} --help`)\n")


def add_mode_options(p: argparse.ArgumentParser, render_help: str | None = None,
                     analytic_help: str | None = None) -> None:
    """``--render`` / ``--analytic`` (one of them, into ``args.mode``): how the throws' detections are made."""
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--render", dest="mode", action="store_const", const="render",
                      help=render_help or "detect the ball in images rendered by pybullet")
    mode.add_argument("--analytic", dest="mode", action="store_const", const="analytic",
                      help=analytic_help or "project the true ball and add the scenario's noise (fast)")


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """--workers / --scheduler: where the throws run (`estim.parallel`); never changes a result."""
    p.add_argument("--workers", type=int, help="run on a Dask LocalCluster of N worker processes "
                   "(default 1: a plain loop, no Dask)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://host:8786")


def executor(args: argparse.Namespace):  # noqa: ANN201 (an estim.parallel.ExecutorSpec)
    """The executor spec of --workers / --scheduler (`estim.parallel.executor_from_cli`)."""
    from estim.parallel import executor_from_cli

    return executor_from_cli(args.workers, args.scheduler)


def check_common_args(args: argparse.Namespace) -> None:
    """Check the arguments several commands share (--throws, --seed, --sigma-px, --estimator(s))
    before anything runs, so that a bad one is refused in seconds, not after a long import."""
    from estim.io.dataset import MAX_THROWS

    if getattr(args, "throws", None) is not None:
        as_int(args.throws, "--throws", min=1, max=MAX_THROWS)
    if getattr(args, "seed", None) is not None:
        as_int(args.seed, "--seed", min=0)
    if getattr(args, "sigma_px", None) is not None:
        as_float(args.sigma_px, "--sigma-px", positive=True)
    for name in ("estimator", "estimators"):
        value = getattr(args, name, None)
        if value is not None and any(not part.strip() for part in value.split(",")):
            raise EstimError(f"--{name} must be one or more comma-separated names, got {value!r}")
