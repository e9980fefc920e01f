"""``estim bench sim | estimators | jacnet | geometry | bounce``: timing benchmarks, measured and printed.

``sim`` (rendering and detection) is the simulator's (`sim.bench`); the others are
estim's own (`estim.bench`) and import neither `sim` nor pybullet.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs

BENCHES = {
    "sim": "rendering, analytic detection and triangulation throughput",
    "estimators": "ballistic estimators: cost per update and batch smoothing growth",
    "jacnet": "Jacobian network: lookup + Newton step, fits, storage",
    "geometry": "projection, undistortion and triangulation against OpenCV",
    "bounce": "tracking through a bounce on a table: online update and one flight's batch",
}


def add_parser(sub: Subcommands) -> None:
    """Add ``estim bench`` and its benchmarks."""
    bench = sub.add_parser("bench", help="benchmarks (measured, not asserted)")
    bsub = bench.add_subparsers(dest="bench_command", required=True)
    for name, text in BENCHES.items():
        b = bsub.add_parser(name, help=text)
        b.add_argument("--json", type=Path, help="also write the numbers as JSON")
        b.add_argument("--force", action="store_true", help="overwrite an existing --json file")
        b.add_argument("--quick", action="store_true", help="fewer repetitions and smaller cases (a smoke test)")
        b.add_argument("--quiet", action="store_true", help="no progress line (the table is printed at the end)")
        b.set_defaults(run=run)


def run_bench(name: str, quick: bool = False):  # noqa: ANN201 (an estim.bench.report.BenchReport)
    """Run the benchmark `name` (a key of `BENCHES`) and return its report; only ``"sim"`` imports sim."""
    if name == "sim":
        from sim.bench import run_sim_bench as runner
    elif name == "estimators":
        from estim.bench.estimators import run_estimator_bench as runner
    elif name == "jacnet":
        from estim.bench.jacnet import run_jacnet_bench as runner
    elif name == "bounce":
        from estim.bench.bounce import run_bounce_bench as runner
    else:
        from estim.bench.geometry import run_geometry_bench as runner
    return runner(quick=quick)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run the benchmark, print its table and write --json."""
    import sys

    outputs.check(args.json, "--json", ".json")
    if not args.quiet:
        print(f"estim bench {args.bench_command}: measuring {BENCHES[args.bench_command]}"
              f"{' (quick)' if args.quick else ''} ...", file=sys.stderr, flush=True)
    report = run_bench(args.bench_command, quick=args.quick)
    print(report.table())
    outputs.write_json(args.json, report.as_dict())
    return 0
