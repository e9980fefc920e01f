"""``estim flights table-tennis``: real measured flights, 5-fold CV against the published predictors.

Needs only estim: it imports neither `sim` nor pybullet.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.validation import as_int
from estim_cli.args import Subcommands, add_executor_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim flights``."""
    flights = sub.add_parser("flights", help="real measured flights: the table-tennis benchmark (5-fold CV)")
    flights.add_argument("dataset", choices=("table-tennis",), help="the data set (table-tennis: 167 shots, 125 Hz)")
    flights.add_argument("--frames", type=int, default=20, help="frames each prediction sees (default 20)")
    flights.add_argument("--backend", default="gtsam", choices=("gtsam", "lm", "ukf"),
                         help="MAP fit: GTSAM factor graph (default), vectorised LM (fast), or filterpy UKF")
    flights.add_argument("--ablations", action="store_true",
                         help="also run no priors / drag only / no table fit / no calibration (vectorised LM)")
    flights.add_argument("--data", type=Path, help="folder of the CSV files (default: the copy shipped with estim)")
    flights.add_argument("--json", type=Path, help="write per-shot predictions and the summary as JSON")
    flights.add_argument("--rrd", type=Path, help="write a Rerun recording of every test shot")
    flights.add_argument("--force", action="store_true", help="overwrite existing outputs")
    add_executor_options(flights)
    flights.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `estim.flights.benchmark.run_benchmark` (and the ablations), print `format_report`,
    write --json (`to_json`) and --rrd."""
    from estim.flights.benchmark import format_report, prepare, run_ablations, run_benchmark, to_json
    from estim.io.flights import load_table_tennis
    from estim.parallel import executor_scope

    as_int(args.frames, "--frames", min=4, max=60)
    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    data = load_table_tennis(args.data)
    prep = prepare(data)
    with executor_scope(executor(args)) as spec:  # one cluster for the benchmark and the ablations
        result = run_benchmark(prep, n_frames=args.frames, backend=args.backend, executor=spec)
        ablations = run_ablations(prep, n_frames=args.frames, executor=spec) if args.ablations else None
    print(format_report(result, ablations))
    outputs.write_json(args.json, to_json(result, ablations))
    if args.rrd is not None:
        from estim.recording.flights import write_flights_recording
        from estim.recording import viewer_hint

        path = write_flights_recording(outputs.staged(args.rrd), data, result)
        print(f"wrote {args.rrd} ({path.stat().st_size / 1024:.0f} KiB); {viewer_hint(args.rrd)}")
    return 0
