"""``estim catch``: the closed loop, a thrown ball caught by the arm, once or as a Monte Carlo."""

from __future__ import annotations

import argparse
from pathlib import Path

from estim.errors import EstimError
from estim_cli.args import Subcommands, add_executor_options, add_mode_options, executor
from estim_cli.outputs import Outputs


def add_parser(sub: Subcommands) -> None:
    """Add ``estim catch``."""
    catch = sub.add_parser("catch", help="catch a thrown ball: cameras, estimator, arm, in closed loop")
    catch.add_argument("--scenario", default="lund2002", help="built-in scenario name or .toml path")
    catch.add_argument("--estimator", help="estimator name(s) <backend>[_drag][_spin], comma-separated; batch ones "
                       "are re-run on the frames so far (default: the best for the scenario: isam2, or ukf_drag "
                       "with drag; ukf_drag_spin_bounce on a table, where the names must end in _bounce)")
    catch.add_argument("--rig", type=Path, help="replace the scenario's cameras by a rig file (estim.io.load_rig: "
                       "e.g. `estim design rig --out`)")
    catch.add_argument("--seed", type=int, default=0)
    catch.add_argument("--throws", type=int, default=1, help="number of seeded throws (a Monte Carlo when > 1)")
    add_mode_options(catch, "detect in rendered images (default for one throw)",
                     "projected detections with the scenario's noise (default for --throws > 1)")
    catch.add_argument("--json", type=Path, help="write `caught` per throw and `catch_rate` per estimator")
    catch.add_argument("--rrd", type=Path, help="write a Rerun recording of the (first) throw")
    catch.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    catch.add_argument("--force", action="store_true", help="overwrite existing outputs")
    catch.add_argument("--quiet", action="store_true", help="no progress bar")
    catch.add_argument("--render-once", action="store_true", help="rendered Monte Carlo: render each throw once, "
                       "in a world without the arm, and run every estimator on its detections")
    add_executor_options(catch)
    catch.set_defaults(run=run)


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `sim.catch_runs.run_catches`, print the frame table (one throw) or one summary line per
    estimator, write --json (`sim.catch_report.catch_report`) and --rrd (every estimator, throw 0)."""
    from estim.parallel import prepare_local_workers

    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    spec = executor(args)
    prepare_local_workers(spec, ["sim.catch_runs"])  # --workers N: they import while this process does

    from sim.catch import best_estimator, catch_estimators, frame_table
    from sim.catch_recording import record_catch
    from sim.catch_report import catch_report, monte_carlo_summary
    from sim.catch_runs import run_catches
    from sim.catch_table import check_table_estimator
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.rig is not None:
        import dataclasses

        from estim.io import load_rig

        scenario = dataclasses.replace(scenario, cameras=tuple(load_rig(args.rig).cameras))
    names = args.estimator.split(",") if args.estimator is not None else [best_estimator(scenario)]
    for name in names:
        check_table_estimator(scenario, name)
        if name not in catch_estimators(scenario):
            raise EstimError(f"--estimator must be one or more of {', '.join(catch_estimators(scenario))}, "
                             f"got {name!r}")
    mode = args.mode or ("render" if args.throws == 1 else scenario.noise.mode)
    record = args.rrd is not None or args.spawn
    runs = run_catches(scenario, names, args.throws, seed=args.seed, mode=mode, executor=spec,
                       progress=args.throws > 1 and not args.quiet, keep_first_images=record,
                       render_once=args.render_once)
    for name in names:
        if args.throws == 1:
            print(f"{scenario}; estimator {name}, {mode} detections")
            print(frame_table(runs[name][0], scenario.catch_plane))
        else:
            print(monte_carlo_summary(name, runs[name]))
    if record:  # every estimator asked for, on the first throw
        record_catch(outputs.staged(args.rrd), scenario, [runs[name][0] for name in names], overwrite=False,
                     spawn=args.spawn)
        outputs.say_recording(args.rrd)
    outputs.write_json(args.json, catch_report(scenario.name, args.seed, mode, {name: runs[name] for name in names}))
    return 0
