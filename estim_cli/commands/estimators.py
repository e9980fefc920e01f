"""``estim estimators``: every estimator name, from the one capability table of the backends."""

from __future__ import annotations

import argparse

from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim estimators``."""
    p = sub.add_parser("estimators", help="list the backends, what each can do, and every estimator name")
    p.add_argument("--markdown", action="store_true", help="print the capability table as Markdown")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Print the capability table and the estimator names (batch and online)."""
    from estim.ballistic import capabilities as caps

    if args.markdown:
        print(caps.markdown_table())
        return 0
    for c in caps.BACKENDS.values():
        modes = "/".join(m for m, on in (("batch", c.batch), ("online", c.online)) if on)
        estimates = ", ".join(p for p in caps.PARAMETERS if p in c.estimates) or "-"
        print(f"{c.name:10s} {modes:13s} estimates: {estimates:10s} sensors: {c.sensors:16s} {c.summary}")
    print()
    print("batch estimators: ", " ".join(caps.estimator_names(online=False)))
    print("online estimators:", " ".join(caps.estimator_names(online=True)))
    return 0
