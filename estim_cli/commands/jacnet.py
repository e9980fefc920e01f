"""``estim jacnet`` (the paper's experiments), ``estim jacnet tower`` and ``estim jacnet learn``."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.errors import EstimError
from estim.validation import as_int
from estim_cli.args import Subcommands, add_executor_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim jacnet`` and its ``tower`` and ``learn`` subcommands."""
    jac = sub.add_parser("jacnet", help="the network of Jacobians: Tables I and II, camera bump, storage, scale")
    jac.add_argument("--fit", default="both", choices=("finite_difference", "factor_graph", "both"))
    jac.add_argument("--seed", type=int, default=0)
    jac.add_argument("--render", action="store_true", help="measure with rendered LED images (slow) instead of "
                     "projected ones")
    jac.add_argument("--quick", action="store_true", help="skip the 43,500-node scale case")
    jac.add_argument("--json", type=Path, help="write the tables as JSON (without the wall times, which are printed)")
    jac.add_argument("--rrd", type=Path, help="write a Rerun recording (nodes, Jacobians, positioning)")
    jac.add_argument("--samples-out", type=Path, help="write the measured grid samples (.npz)")
    jac.add_argument("--force", action="store_true", help="overwrite existing outputs")
    jac.add_argument("--quiet", action="store_true", help="no progress bars")
    add_executor_options(jac)  # the grid measurement and the Table I / bump runs
    jac.set_defaults(run=run_experiments)
    jsub = jac.add_subparsers(dest="jacnet_command")
    tower = jsub.add_parser("tower", help="towers of blocks built from vision alone (Valencia 1996, section 5)")
    tower.add_argument("--blocks", type=int, default=4, help="blocks per tower (default 4)")
    tower.add_argument("--runs", type=int, default=5, help="seeded towers (default 5)")
    tower.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    tower.add_argument("--json", type=Path, help="write the runs as JSON")
    tower.add_argument("--rrd", type=Path, help="write a Rerun recording of the first tower")
    tower.add_argument("--force", action="store_true", help="overwrite existing outputs")
    tower.add_argument("--quiet", action="store_true", help="no progress lines")
    tower.set_defaults(run=run_tower)
    learn = jsub.add_parser("learn", help="learning on against off after the paper's camera bump")
    learn.add_argument("--positionings", type=int, default=60, help="targets after the bump (default 60)")
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--json", type=Path, help="write both curves as JSON")
    learn.add_argument("--force", action="store_true", help="overwrite existing outputs")
    learn.add_argument("--quiet", action="store_true", help="no progress bar")
    learn.set_defaults(run=run_learn)


def run_experiments(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `sim.jacnet_experiments.run_experiments`, print its tables, write --json, --rrd, --samples-out."""
    from sim.jacnet_experiments import run_experiments as run

    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    outputs.check(args.samples_out, "--samples-out", ".npz")
    report = run(args.fit, seed=args.seed, mode="render" if args.render else "analytic",
                 scale_case=not args.quick, quick=args.quick, progress=not args.quiet,
                 rrd=outputs.staged(args.rrd), samples_out=outputs.staged(args.samples_out),
                 executor=executor(args))
    print(report.table())
    # wall times are measurements, not results: printed, not in the JSON (identical for any --workers)
    outputs.write_json(args.json, report.as_dict(timings=False))
    outputs.say_recording(args.rrd)
    return 0


def _no_executor_for(args: argparse.Namespace, command: str) -> None:
    """`estim jacnet`'s --workers / --scheduler are its grid's and runs'; refuse them before a subcommand
    that runs in this process, instead of ignoring them."""
    if args.workers is not None or args.scheduler is not None:
        raise EstimError(f"--workers / --scheduler apply to `estim jacnet` (the grid measurement and the "
                         f"Table I runs), not to `estim jacnet {command}`, which runs in this process")


def run_tower(args: argparse.Namespace, outputs: Outputs) -> int:
    """Build towers (`sim.workcell.tower.run_towers`), print the table, write --json and --rrd (tower 0)."""
    from sim.workcell.tower import run_towers
    from sim.workcell.tower_recording import TowerRecorder

    _no_executor_for(args, "tower")
    as_int(args.blocks, "--blocks", min=2, max=8)
    as_int(args.runs, "--runs", min=1, max=1000)
    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    recorder = TowerRecorder(outputs.staged(args.rrd)) if args.rrd is not None else None
    try:
        report = run_towers(args.blocks, args.runs, args.seed, progress=not args.quiet,
                            recorder_factory=None if recorder is None else (lambda k: recorder if k == 0 else None))
    finally:
        if recorder is not None:
            recorder.finish()
    print(report.table())
    outputs.write_json(args.json, report.as_dict())
    outputs.say_recording(args.rrd)
    return 0


def run_learn(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `sim.workcell.learning_run.run_learning`, print the table, write --json."""
    from sim.workcell.learning_run import run_learning

    _no_executor_for(args, "learn")
    as_int(args.positionings, "--positionings", min=1, max=10000)
    outputs.check(args.json, "--json", ".json")
    report = run_learning(seed=args.seed, n_positionings=args.positionings, progress=not args.quiet)
    print(report.table())
    outputs.write_json(args.json, report.as_dict())
    return 0
