"""The argument parser of every command and the arguments several commands share."""

from __future__ import annotations

import argparse
import math
import os
import re
import socket
from typing import Any, Protocol

from estim.errors import EstimError
from estim.validation import as_float, as_int

__all__ = ["MAX_COUNT", "Parser", "Subcommands", "add_executor_options", "add_mode_options", "check_common_args",
           "check_executor_args", "check_numbers", "executor"]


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


# No count a command takes (throws, workers, cameras, iterations, frames, folds...) is meant to be
# larger: a bigger one is a typo that would run for ever or overflow a C integer.
MAX_COUNT = 1_000_000
MAX_SEED = 2**63 - 1
CONNECT_PROBE_S = 3.0


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_numbers(args: argparse.Namespace) -> None:
    """Every number an option took: a float finite (``nan``, ``inf`` and ``1e400`` parse as floats
    but no option means them), an integer at most `MAX_COUNT` (a seed at most 2^63 - 1)."""
    for dest, value in sorted(vars(args).items()):
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if isinstance(v, float) and not math.isfinite(v):
                raise EstimError(f"{_flag(dest)} must be a finite number, got {v!r}")
            if isinstance(v, int):
                top = MAX_SEED if dest == "seed" else MAX_COUNT
                if v > top:
                    raise EstimError(f"{_flag(dest)} must be at most {top}, got {v}")


def max_workers() -> int:
    """The largest --workers: four worker processes per CPU core (at least 8)."""
    return max(8, 4 * (os.cpu_count() or 1))


def check_executor_args(args: argparse.Namespace) -> None:
    """--workers at most `max_workers`; --scheduler a ``[tcp://]host:port`` address where something
    answers (probed for `CONNECT_PROBE_S`), so that a typo fails in seconds, with one line."""
    workers = getattr(args, "workers", None)
    if workers is not None and not isinstance(workers, bool) and isinstance(workers, int) and workers > max_workers():
        raise EstimError(f"--workers must be at most {max_workers()} (4 per CPU core), got {workers}")
    address = getattr(args, "scheduler", None)
    if address is None:
        return
    if workers is not None:
        raise EstimError("give --workers or --scheduler, not both")
    text = str(address).strip()
    m = re.fullmatch(r"(?:(tcp|tls|ws|wss)://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9._-]+):(\d{1,5})/?", text)
    if not m or not 0 < int(m.group(3)) < 65536:
        raise EstimError(f"--scheduler must be a Dask scheduler address such as tcp://host:8786, got {address!r}")
    if m.group(1) not in (None, "tcp"):
        return           # tls / websockets: left to Dask
    host, port = m.group(2).strip("[]"), int(m.group(3))
    try:
        with socket.create_connection((host, port), timeout=CONNECT_PROBE_S):
            pass
    except OSError as exc:
        raise EstimError(f"--scheduler: nothing answers at {text} ({exc.strerror or type(exc).__name__}); "
                         "is the Dask scheduler running?") from None


def check_common_args(args: argparse.Namespace) -> None:
    """Check the arguments several commands share (--throws, --seed, --sigma-px, --estimator(s),
    --workers, --scheduler, and every number) before anything runs, so that a bad one is refused
    in seconds, not after a long import."""
    from estim.io.dataset import MAX_THROWS

    if getattr(args, "throws", None) is not None:
        as_int(args.throws, "--throws", min=1, max=MAX_THROWS)
    if getattr(args, "seed", None) is not None:
        as_int(args.seed, "--seed", min=0)
    if getattr(args, "sigma_px", None) is not None:
        as_float(args.sigma_px, "--sigma-px", positive=True)
    if getattr(args, "outlier_probability", None) is not None:
        as_float(args.outlier_probability, "--outlier-probability", min=0.0, max=1.0)
    for name in ("estimator", "estimators"):
        value = getattr(args, name, None)
        if value is not None and any(not part.strip() for part in value.split(",")):
            raise EstimError(f"--{name} must be one or more comma-separated names, got {value!r}")
    check_numbers(args)          # after the checks above, which name their own limits
    check_executor_args(args)
