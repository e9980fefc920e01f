"""``estim scenarios``: the built-in scenarios, each with its description and file."""

from __future__ import annotations

import argparse

from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim scenarios``."""
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Print each built-in scenario's name, description and file."""
    from sim.scenario import builtin_scenarios, load_scenario

    for name, path in sorted(builtin_scenarios().items()):
        s = load_scenario(path)
        print(f"{name:10s} {s.description}")
        print(f"{'':10s} {path}")
    return 0
