"""``estim sweep``: catch rate and crossing RMSE against one or two design parameters."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.errors import EstimError
from estim_cli.args import Subcommands, add_executor_options, add_mode_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim sweep``."""
    sweep = sub.add_parser("sweep", help="catch rate and crossing RMSE against one or two design parameters")
    sweep.add_argument("scenario", help="built-in scenario name or a .toml path")
    sweep.add_argument("--vary", action="append", required=True, metavar="NAME=V1,V2,...",
                       help="a swept parameter and its values (once or twice): sigma_px, rate_hz, baseline_m, "
                       "latency_s, outlier_probability")
    sweep.add_argument("--throws", type=int, default=50, help="seeded throws per grid point (default 50)")
    sweep.add_argument("--seed", type=int, default=0)
    sweep.add_argument("--estimator", help="online estimator (default: the best for the scenario)")
    add_mode_options(sweep, analytic_help="projected detections with the scenario's noise (default)")
    sweep.add_argument("--csv", type=Path, help="write one row per grid point")
    sweep.add_argument("--png", type=Path, help="write the figure (confidence bands: Wilson, bootstrap)")
    sweep.add_argument("--rrd", type=Path, help="write a Rerun recording of the curves")
    sweep.add_argument("--json", type=Path, help="write the points as JSON")
    sweep.add_argument("--force", action="store_true", help="overwrite existing outputs")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    add_executor_options(sweep)
    sweep.set_defaults(run=run)


def parse_grid(specs: list[str], parameters: tuple[str, ...]) -> dict[str, list[float]]:
    """The grid of ``--vary NAME=V1,V2,...`` (each NAME one of `parameters`): name -> values."""
    grid: dict[str, list[float]] = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        if not sep or name not in parameters:
            raise EstimError(f"--vary must be NAME=V1,V2,... with NAME one of {', '.join(parameters)}, got {spec!r}")
        if name in grid:
            raise EstimError(f"--vary {name} is given twice; give each parameter once, with all its values "
                             f"(--vary {name}=V1,V2,...)")
        try:
            grid[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise EstimError(f"--vary {name}: values must be comma-separated numbers, got {values!r}") from None
    return grid


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `sim.sweep.run_sweep`, print its table and wall time, write --csv, --png, --rrd
    (`sim.sweep.write_outputs`) and --json."""
    import time

    from sim.scenario import load_scenario
    from sim.sweep import PARAMETERS, run_sweep, write_outputs

    files = {"--csv": (args.csv, ".csv"), "--png": (args.png, ".png"), "--rrd": (args.rrd, ".rrd"),
             "--json": (args.json, ".json")}
    for flag, (path, suffix) in files.items():
        outputs.check(path, flag, suffix)
    grid = parse_grid(args.vary, tuple(PARAMETERS))
    scenario = load_scenario(args.scenario)
    t0 = time.perf_counter()
    result = run_sweep(scenario, grid, args.throws, estimator=args.estimator, seed=args.seed,
                       mode=args.mode or "analytic", executor=executor(args), progress=not args.quiet)
    wall_s = time.perf_counter() - t0
    print(result.table())
    n = len(result.points) * result.n_throws
    print(f"{len(result.points)} points x {result.n_throws} throws = {n} throws in {wall_s:.1f} s wall time")
    # every output staged: published together when the command succeeds
    write_outputs(result, csv_path=outputs.staged(args.csv), png_path=outputs.staged(args.png),
                  rrd_path=outputs.staged(args.rrd), overwrite=False)
    if args.json is not None:
        from estim.io.atomic import write_json_atomic

        write_json_atomic(outputs.staged(args.json), result.as_dict())
    for path, _ in files.values():
        if path is not None:
            print(f"wrote {path}")
    return 0
