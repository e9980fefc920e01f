"""``estim compare``: every ballistic estimator on the same seeded throws, against truth and the bound."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim_cli.args import Subcommands, add_executor_options, add_mode_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim compare``."""
    cmp_ = sub.add_parser("compare", help="every ballistic estimator on the same seeded throws")
    cmp_.add_argument("scenario", help="built-in scenario name or a .toml path")
    cmp_.add_argument("--throws", type=int, default=20, help="number of seeded throws (default 20)")
    cmp_.add_argument("--seed", type=int, default=0)
    add_mode_options(cmp_)
    cmp_.add_argument("--sigma-px", type=float, help="override the scenario's pixel noise [px]")
    cmp_.add_argument("--outlier-probability", type=float, metavar="P", help="override the scenario's share of "
                      "gross outliers (a detection replaced by a pixel uniform over the image)")
    cmp_.add_argument("--robust", choices=("huber", "cauchy"), help="table-tennis scenarios: a robust kernel on "
                      "the detections of the batch estimators (gtsam), those that fail the gate then removed")
    cmp_.add_argument("--rig", type=Path, help="replace the scenario's cameras by a rig file (estim.io.load_rig: "
                      "e.g. `estim design rig --out`)")
    cmp_.add_argument("--estimators", help="estimator names <backend>[_drag][_spin] or rows of the default table "
                      "(e.g. gtsam_known_drag), comma-separated (default: every one that fits the scenario)")
    cmp_.add_argument("--after-bounce-s", type=float, default=0.1, help="table-tennis scenarios: predict the "
                      "hitting-plane crossing from the frames up to this long after the bounce [s] (default 0.1)")
    cmp_.add_argument("--stamp-jitter", type=float, metavar="F", help="table-tennis scenarios, analytic: uneven "
                      "frame times, each frame exposed up to F x the frame period early or late (0 to 0.45)")
    cmp_.add_argument("--from-bounce-s", type=float, metavar="S", help="table-tennis scenarios: each track starts "
                      "S seconds before its bounce, its first frames close to the table (a camera that picks the "
                      "ball up late)")
    cmp_.add_argument("--clock-offsets-ms", type=float, metavar="M", help="cameras without a shared clock: each "
                      "camera's clock off by an unknown offset in +-M ms, estimated, known and ignored "
                      "(gtsam and isam2; analytic detections)")
    cmp_.add_argument("--exposure-lag-ms", type=float, default=7.0, metavar="L", help="with --clock-offsets-ms: "
                      "camera c exposes c x L ms after the first (default 7)")
    cmp_.add_argument("--json", type=Path, help="write the results as JSON")
    cmp_.add_argument("--rrd", type=Path, help="write a Rerun recording of the first throw")
    cmp_.add_argument("--force", action="store_true", help="overwrite existing outputs")
    cmp_.add_argument("--quiet", action="store_true", help="no progress bar")
    add_executor_options(cmp_)
    cmp_.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `sim.compare.compare`, print its table, write --json and --rrd."""
    from sim.compare import compare
    from sim.scenario import load_scenario

    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    scenario = load_scenario(args.scenario)
    if args.sigma_px is not None:
        scenario = scenario.with_noise(sigma_px=args.sigma_px)
    if args.outlier_probability is not None:
        scenario = scenario.with_noise(outlier_probability=args.outlier_probability)
    if args.robust is not None and scenario.table is None:
        from estim.errors import InvalidInputError

        raise InvalidInputError("--robust is for the table-tennis comparison (a scenario with a table); "
                                "`estim track --robust` runs one track of any scenario")
    if args.rig is not None:
        import dataclasses

        from estim.io import load_rig

        scenario = dataclasses.replace(scenario, cameras=tuple(load_rig(args.rig).cameras))
    for flag, value in (("--stamp-jitter", args.stamp_jitter), ("--from-bounce-s", args.from_bounce_s)):
        if value is not None and (scenario.table is None or args.clock_offsets_ms is not None):
            from estim.errors import InvalidInputError

            raise InvalidInputError(f"{flag} is for the table-tennis comparison (a scenario with a table), "
                                    "without --clock-offsets-ms")
    if args.clock_offsets_ms is not None:
        return _run_clocks(args, outputs, scenario)
    if scenario.table is not None:
        return _run_table_tennis(args, outputs, scenario)
    estimators = None
    if args.estimators is not None:
        from estim.ballistic import registry
        from sim.compare import default_estimators

        rows = {row.name: row for row in default_estimators(scenario)}  # e.g. "gtsam_known_drag"
        estimators = [rows.get(name.strip()) or registry.parse(name.strip()) for name in args.estimators.split(",")]
    result = compare(scenario, n_throws=args.throws, seed=args.seed, mode=args.mode, estimators=estimators,
                     progress=not args.quiet, rrd=outputs.staged(args.rrd), overwrite=False,
                     executor=executor(args))
    print(result.table())
    outputs.write_json(args.json, result.as_dict())
    outputs.say_recording(args.rrd)
    return 0


def _run_table_tennis(args: argparse.Namespace, outputs: Outputs, scenario: object) -> int:
    """A scenario with a table: every ``_bounce`` estimator through the bounce (`sim.table_tennis.compare`)."""
    import math

    from estim.errors import InvalidInputError
    from sim.table_tennis.compare import compare_table_tennis

    if args.rrd is not None:
        raise InvalidInputError("--rrd: the recording of a table-tennis flight is `estim catch --scenario "
                                f"{scenario.name} --rrd FILE`")
    if not (math.isfinite(args.after_bounce_s) and args.after_bounce_s >= 0.0):
        raise InvalidInputError(f"--after-bounce-s must be a finite time >= 0 [s], got {args.after_bounce_s}")
    estimators = None if args.estimators is None else [n.strip() for n in args.estimators.split(",")]
    if args.robust is not None:
        from estim.ballistic import registry
        from sim.table_tennis.compare import DEFAULT_ESTIMATORS

        estimators = [registry.parse(n, robust=args.robust) for n in (estimators or DEFAULT_ESTIMATORS)]
        causal = [s.name for s in estimators if s.online]
        if causal:
            raise InvalidInputError(f"--robust: {', '.join(causal)} gate each frame as it comes and take no kernel; "
                                    "the batch estimators do (e.g. --estimators gtsam_drag_spin_bounce)")
    result = compare_table_tennis(scenario, n_throws=args.throws, seed=args.seed, mode=args.mode,
                                  estimators=estimators, after_bounce_s=args.after_bounce_s, progress=not args.quiet,
                                  stamp_jitter=args.stamp_jitter or 0.0, from_bounce_s=args.from_bounce_s)
    print(result.table())
    outputs.write_json(args.json, result.as_dict())
    return 0


def _run_clocks(args: argparse.Namespace, outputs: Outputs, scenario: object) -> int:
    """``--clock-offsets-ms``: cameras without a shared clock (`sim.clock_compare`)."""
    import math

    from estim.errors import InvalidInputError
    from sim.clock_compare import METHODS, compare_clocks

    for flag, value in (("--clock-offsets-ms", args.clock_offsets_ms), ("--exposure-lag-ms", args.exposure_lag_ms)):
        if not (math.isfinite(value) and 0.0 <= value <= 1000.0):
            raise InvalidInputError(f"{flag} must be a time in [0, 1000] ms, got {value}")
    if args.rrd is not None:
        raise InvalidInputError("--rrd: the clock comparison writes no recording (`estim track --time-offsets "
                                "estimate --rrd FILE` records one flight)")
    if getattr(args, "workers", None) not in (None, 1) or getattr(args, "scheduler", None) is not None:
        raise InvalidInputError("--workers / --scheduler: the clock comparison runs in this process (about a second "
                                "a throw)")
    if args.mode not in (None, "analytic"):
        raise InvalidInputError("--clock-offsets-ms runs analytic detections (the truth is the model's flight)")
    methods = METHODS if args.estimators is None else tuple(n.strip() for n in args.estimators.split(","))
    result = compare_clocks(scenario, n_throws=args.throws, seed=args.seed, exposure_lag_s=1e-3 * args.exposure_lag_ms,
                            offset_max_s=1e-3 * args.clock_offsets_ms, methods=methods, progress=not args.quiet)
    print(result.table())
    outputs.write_json(args.json, result.as_dict())
    return 0
