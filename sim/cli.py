"""The `estim` command line: datasets, recordings, benchmarks and the demo.

    estim scenarios                                   list the built-in scenarios
    estim dataset make SCENARIO --out FILE [--seed N] [--throws N] [--render | --analytic] [--images] [--force]
    estim dataset info FILE                           what a dataset file holds
    estim view FILE --rrd OUT.rrd [--spawn] [--force] a Rerun recording of a dataset
    estim compare SCENARIO [--throws N] [--seed S] [--estimators E,...] [--json OUT] [--rrd OUT]
                                                      every ballistic estimator vs truth and the bound
    estim bench sim [--json OUT]                      rendering, detection and triangulation speed
    estim bench estimators [--json OUT]               cost per update, batch smoothing growth
    estim bench jacnet [--json OUT]                   Jacobian-network lookup, fit and storage
    estim bench geometry [--json OUT]                 camera model and triangulation vs OpenCV
    estim catch [--scenario S] [--estimator E] [--seed N] [--throws N] [--json OUT] [--rrd OUT] [--spawn]
                                                      the closed loop: catch a thrown ball with the arm
    estim jacnet [--fit F] [--seed N] [--render] [--quick] [--workers N] [--json OUT] [--rrd OUT]
                                                      the network of Jacobians: the paper's Tables I, II, bump
    estim jacnet tower [--blocks N] [--runs R] [--seed S] [--json OUT] [--rrd OUT] [--force]
                                                      towers of blocks from vision alone (pixels, motor counts)
    estim jacnet learn [--positionings N] [--seed S] [--json OUT]
                                                      the learning network against the fixed one after a bump
    estim flights table-tennis [--frames N] [--backend B] [--ablations] [--json OUT] [--rrd OUT]
                                                      real flights: 5-fold CV against the published predictors
    estim demo [--out-dir out]                        the main job: `estim catch` of lund2002 into out/

Errors the user can fix (a bad scenario field, an existing output file, a
corrupt dataset) print one line naming the problem and exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence
from pathlib import Path

try:  # importing estim takes a second: Ctrl-C then is a clean exit too (nothing is written yet)
    from estim.errors import EstimError, OutputExistsError
    from estim.io.atomic import atomic_output, check_output_path, sigterm_raises, write_json_atomic
    from estim.validation import as_float, as_int
except KeyboardInterrupt:
    sys.stderr.write("estim: interrupted\n")
    raise SystemExit(130) from None

# The outputs of the running command: each is written to a temporary file and published under its
# name only when the command succeeds (see `_staged`); set by `main`.
_OUTPUTS: contextlib.ExitStack | None = None


def _refuse_to_overwrite(*paths: Path | None, force: bool) -> None:
    """Before the run: each output's folder exists and is writable, it is not a folder, and a file
    the user already has is replaced only with --force."""
    for out in paths:
        if out is not None:
            check_output_path(out, overwrite=force)


def _check_output(path: Path | None, flag: str, suffix: str, *, force: bool) -> None:
    """`_refuse_to_overwrite` for one output, which must also end in `suffix`."""
    if path is not None:
        check_output_path(path, overwrite=force, suffix=suffix, what=flag)


def _staged(path: Path | None, force: bool) -> Path | None:
    """A fresh temporary name (not yet a file) for a writer of `path`, published as `path` only when
    the command succeeds: --force replaces the old file only once the new one is whole, and an error
    or Ctrl-C leaves nothing. The writer must be told overwrite=False (its target is new)."""
    if path is None:
        return None
    if _OUTPUTS is None:
        raise RuntimeError("_staged is for commands run through main()")
    return _OUTPUTS.enter_context(atomic_output(path, overwrite=force, what=str(path), create=False))


def _check_common_args(args: argparse.Namespace) -> None:
    """The arguments several commands share, checked in CLI words before anything runs."""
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


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other user error: ``estim: error: ...``, status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        where = self.prog.removeprefix("estim").strip()
        self.exit(2, f"estim: error: {where + ': ' if where else ''}{message} (see `{self.prog} --help`)\n")


def _add_executor_options(p: argparse.ArgumentParser) -> None:
    """--workers / --scheduler: where the throws run (`estim.parallel`); never changes a result."""
    p.add_argument("--workers", type=int, help="run on a Dask LocalCluster of N worker processes "
                   "(default 1: a plain loop, no Dask)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://host:8786")


def _executor(args: argparse.Namespace):  # noqa: ANN202 (an estim.parallel.ExecutorSpec)
    from estim.parallel import executor_from_cli

    return executor_from_cli(args.workers, args.scheduler)


def _add_dataset_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="make or inspect dataset files")
    dsub = p.add_subparsers(dest="dataset_command", required=True)
    make = dsub.add_parser("make", help="simulate throws of a scenario into one dataset file")
    make.add_argument("scenario", help="built-in scenario name (see `estim scenarios`) or a .toml path")
    make.add_argument("--out", required=True, type=Path, help="output file (.npz)")
    make.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    make.add_argument("--throws", type=int, default=1, help="number of throws (default 1)")
    mode = make.add_mutually_exclusive_group()
    mode.add_argument("--render", dest="mode", action="store_const", const="render",
                      help="detect the ball in images rendered by pybullet")
    mode.add_argument("--analytic", dest="mode", action="store_const", const="analytic",
                      help="project the true ball and add the scenario's noise (fast)")
    make.add_argument("--images", action="store_true", help="store the rendered images (with --render)")
    make.add_argument("--force", action="store_true", help="overwrite an existing output file")
    make.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_executor_options(make)
    info = dsub.add_parser("info", help="print what a dataset file holds")
    info.add_argument("file", type=Path)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import builtin_scenarios, load_scenario

    for name, path in sorted(builtin_scenarios().items()):
        s = load_scenario(path)
        print(f"{name:10s} {s.description}")
        print(f"{'':10s} {path}")
    return 0


def _cmd_dataset_make(args: argparse.Namespace) -> int:
    from estim.errors import DatasetError
    from estim.io import save_dataset
    from sim.generate import make_dataset
    from sim.scenario import load_scenario

    _check_output(args.out, "--out", ".npz", force=args.force)
    scenario = load_scenario(args.scenario)
    mode = args.mode or scenario.noise.mode
    if args.images and mode != "render":
        raise DatasetError("--images needs rendered detections (--render)")
    ds = make_dataset(scenario, seed=args.seed, n_throws=args.throws, mode=mode, keep_images=args.images,
                      progress=not args.quiet, executor=_executor(args))
    path = save_dataset(ds, args.out, overwrite=args.force)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB): {ds}")
    return 0


def _cmd_dataset_info(args: argparse.Namespace) -> int:
    import numpy as np

    from estim.io import load_dataset

    ds = load_dataset(args.file)
    print(ds)
    for cam in ds.rig.cameras:
        print(f"  {cam}")
    first = ds.throws[0]
    detected = np.mean([t.track.detected.mean() for t in ds.throws])
    rate = f"{1 / np.diff(first.t_s).mean():.2f} Hz" if first.t_s.shape[0] > 1 else "one frame"
    print(f"  frames: {first.t_s.shape[0]} at {rate}; detected {100 * detected:.1f} % of camera-frames")
    print("  versions: " + (", ".join(f"{k} {v}" for k, v in sorted(ds.versions.items())) or "unknown"))
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from estim.io import load_dataset
    from estim.recording import write_dataset_recording

    rrd = args.rrd
    if rrd is None and not args.spawn:
        raise EstimError("give --rrd OUT.rrd to write a recording, or --spawn to open the viewer (or both)")
    _check_output(rrd, "--rrd", ".rrd", force=args.force)
    ds = load_dataset(args.file)
    path = write_dataset_recording(ds, _staged(rrd, args.force), overwrite=False, spawn=args.spawn)
    if path is not None:
        from estim.recording import viewer_hint

        print(f"wrote {rrd} ({path.stat().st_size / 1024:.0f} KiB); open it with `{viewer_hint(rrd)}`")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from sim.compare import compare
    from sim.scenario import load_scenario

    _check_output(args.json, "--json", ".json", force=args.force)
    _check_output(args.rrd, "--rrd", ".rrd", force=args.force)
    scenario = load_scenario(args.scenario)
    if args.sigma_px is not None:
        scenario = scenario.with_noise(sigma_px=args.sigma_px)
    estimators = None
    if args.estimators is not None:
        from estim.ballistic import registry
        from sim.compare import default_estimators

        rows = {row.name: row for row in default_estimators(scenario)}  # e.g. "gtsam_known_drag"
        estimators = [rows.get(name.strip()) or registry.parse(name.strip()) for name in args.estimators.split(",")]
    result = compare(scenario, n_throws=args.throws, seed=args.seed, mode=args.mode, estimators=estimators,
                     progress=not args.quiet, rrd=_staged(args.rrd, args.force), overwrite=False,
                     executor=_executor(args))
    print(result.table())
    _report_outputs(args, result.as_dict())
    return 0


def _report_outputs(args: argparse.Namespace, as_json: object) -> None:
    """Write --json (atomically, `as_json`) and say where --json and --rrd went."""
    if args.json is not None:
        write_json_atomic(args.json, as_json, overwrite=args.force)
        print(f"wrote {args.json}")
    if args.rrd is not None:
        from estim.recording import viewer_hint

        print(f"wrote {args.rrd}; open it with `{viewer_hint(args.rrd)}`")


def _cmd_bench(args: argparse.Namespace) -> int:
    from sim import bench

    runners = {"sim": bench.run_sim_bench, "estimators": bench.run_estimator_bench, "jacnet": bench.run_jacnet_bench}
    if args.bench_command == "geometry":
        from sim.bench_geometry import run_geometry_bench

        runners["geometry"] = run_geometry_bench
    _check_output(args.json, "--json", ".json", force=args.force)
    report = runners[args.bench_command](quick=args.quick)
    print(report.table())
    if args.json is not None:
        write_json_atomic(args.json, report.as_dict(), overwrite=args.force)
        print(f"wrote {args.json}")
    return 0


def _cmd_catch(args: argparse.Namespace) -> int:
    from estim.parallel import prepare_local_workers

    _check_output(args.json, "--json", ".json", force=args.force)
    _check_output(args.rrd, "--rrd", ".rrd", force=args.force)
    executor = _executor(args)
    prepare_local_workers(executor, ["sim.catch_runs"])  # --workers N: they import while this process does

    import numpy as np

    from sim.catch import best_estimator, catch_estimators, frame_table, record_catch
    from sim.catch_runs import run_catches
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    names = args.estimator.split(",") if args.estimator is not None else [best_estimator(scenario)]
    for name in names:
        if name not in catch_estimators():
            raise EstimError(f"--estimator must be one or more of {', '.join(catch_estimators())}, got {name!r}")
    mode = args.mode or ("render" if args.throws == 1 else scenario.noise.mode)
    if args.throws < 1:
        raise EstimError(f"--throws must be >= 1, got {args.throws}")
    report: dict = {"scenario": scenario.name, "seed": args.seed, "mode": mode, "throws": {}, "catch_rate": {}}
    recorded = []  # the first throw of each estimator
    runs = run_catches(scenario, names, args.throws, seed=args.seed, mode=mode, executor=executor,
                       progress=args.throws > 1 and not args.quiet, keep_first_images=args.rrd is not None or args.spawn)
    for name in names:
        results = runs[name]
        # wall times are measurements, not results: printed, not in the JSON (identical for any --workers)
        report["throws"][name] = [{k: v for k, v in r.as_dict().items() if k != "wall_time_s"} for r in results]
        report["catch_rate"][name] = float(np.mean([r.caught for r in results]))  # also for one throw
        recorded.append(results[0])
        if args.throws == 1:
            r = results[0]
            print(f"{scenario}; estimator {name}, {mode} detections")
            print(frame_table(r))
        else:
            caught = [r.caught for r in results]
            firsts = [r.first_frame_within_radius for r in results if r.first_frame_within_radius is not None]
            ratio = np.mean([r.wall_time_s / r.flight_time_s for r in results])
            outcomes = {o: sum(r.outcome == o for r in results) for o in ("caught", "missed", "unreachable", "lost")}
            print(f"{name:10s} catch rate {100 * np.mean(caught):5.1f} % ({outcomes}); median first frame with "
                  f"the prediction inside the capture radius {np.median(firsts) if firsts else float('nan'):.0f}; "
                  f"wall time {ratio:.2f} x flight")
    if args.rrd is not None or args.spawn:  # every estimator asked for, on the first throw
        from estim.recording import viewer_hint

        record_catch(_staged(args.rrd, args.force), scenario, recorded, overwrite=False, spawn=args.spawn)
        if args.rrd is not None:
            print(f"wrote {args.rrd}; open it with `{viewer_hint(args.rrd)}`")
    if args.json is not None:
        write_json_atomic(args.json, report, overwrite=args.force)
        print(f"wrote {args.json}")
    return 0


def _cmd_jacnet(args: argparse.Namespace) -> int:
    from sim.jacnet_experiments import run_experiments

    _check_output(args.json, "--json", ".json", force=args.force)
    _check_output(args.rrd, "--rrd", ".rrd", force=args.force)
    _check_output(args.samples_out, "--samples-out", ".npz", force=args.force)
    executor = _executor(args)
    report = run_experiments(args.fit, seed=args.seed, mode="render" if args.render else "analytic",
                             scale_case=not args.quick, quick=args.quick, progress=not args.quiet,
                             rrd=_staged(args.rrd, args.force), samples_out=_staged(args.samples_out, args.force),
                             executor=executor)
    print(report.table())
    # wall times are measurements, not results: printed, not in the JSON (identical for any --workers)
    _report_outputs(args, report.as_dict(timings=False))
    return 0


def _no_executor_for(args: argparse.Namespace, command: str) -> None:
    """`estim jacnet`'s --workers / --scheduler are its grid's and runs'; refuse them before a subcommand
    that runs in this process, instead of ignoring them."""
    if args.workers is not None or args.scheduler is not None:
        raise EstimError(f"--workers / --scheduler apply to `estim jacnet` (the grid measurement and the "
                         f"Table I runs), not to `estim jacnet {command}`, which runs in this process")


def _cmd_jacnet_tower(args: argparse.Namespace) -> int:
    from sim.workcell.tower import run_towers
    from sim.workcell.tower_recording import TowerRecorder

    _no_executor_for(args, "tower")
    as_int(args.blocks, "--blocks", min=2, max=8)
    as_int(args.runs, "--runs", min=1, max=1000)
    _check_output(args.json, "--json", ".json", force=args.force)
    _check_output(args.rrd, "--rrd", ".rrd", force=args.force)
    recorder = TowerRecorder(_staged(args.rrd, args.force)) if args.rrd is not None else None
    try:
        report = run_towers(args.blocks, args.runs, args.seed, progress=not args.quiet,
                            recorder_factory=None if recorder is None else (lambda k: recorder if k == 0 else None))
    finally:
        if recorder is not None:
            recorder.finish()
    print(report.table())
    _report_outputs(args, report.as_dict())
    return 0


def _cmd_jacnet_learn(args: argparse.Namespace) -> int:
    from sim.workcell.learning_run import run_learning

    _no_executor_for(args, "learn")
    as_int(args.positionings, "--positionings", min=1, max=10000)
    _check_output(args.json, "--json", ".json", force=args.force)
    report = run_learning(seed=args.seed, n_positionings=args.positionings)
    print(report.table())
    if args.json is not None:
        write_json_atomic(args.json, report.as_dict(), overwrite=args.force)
        print(f"wrote {args.json}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    import time

    from sim.scenario import load_scenario
    from sim.sweep import PARAMETERS, run_sweep, write_outputs

    outputs = {"--csv": (args.csv, ".csv"), "--png": (args.png, ".png"), "--rrd": (args.rrd, ".rrd"),
               "--json": (args.json, ".json")}
    for flag, (path, suffix) in outputs.items():
        _check_output(path, flag, suffix, force=args.force)
    grid: dict[str, list[float]] = {}
    for spec in args.vary:
        name, sep, values = spec.partition("=")
        if not sep or name not in PARAMETERS:
            raise EstimError(f"--vary must be NAME=V1,V2,... with NAME one of {', '.join(PARAMETERS)}, got {spec!r}")
        try:
            grid[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise EstimError(f"--vary {name}: values must be comma-separated numbers, got {values!r}") from None
    scenario = load_scenario(args.scenario)
    t0 = time.perf_counter()
    result = run_sweep(scenario, grid, args.throws, estimator=args.estimator, seed=args.seed,
                       mode=args.mode or "analytic", executor=_executor(args), progress=not args.quiet)
    wall_s = time.perf_counter() - t0
    print(result.table())
    n = len(result.points) * result.n_throws
    print(f"{len(result.points)} points x {result.n_throws} throws = {n} throws in {wall_s:.1f} s wall time")
    write_outputs(result, csv_path=args.csv, png_path=args.png, rrd_path=args.rrd, overwrite=args.force)
    if args.json is not None:
        write_json_atomic(args.json, result.as_dict(), overwrite=args.force)
    for path, _ in outputs.values():
        if path is not None:
            print(f"wrote {path}")
    return 0


def _cmd_flights(args: argparse.Namespace) -> int:
    from estim.flights.benchmark import format_report, prepare, run_ablations, run_benchmark, to_json
    from estim.io.flights import load_table_tennis
    from estim.parallel import executor_scope

    as_int(args.frames, "--frames", min=4, max=60)
    _check_output(args.json, "--json", ".json", force=args.force)
    _check_output(args.rrd, "--rrd", ".rrd", force=args.force)
    data = load_table_tennis(args.data)
    prep = prepare(data)
    with executor_scope(_executor(args)) as executor:  # one cluster for the benchmark and the ablations
        result = run_benchmark(prep, n_frames=args.frames, backend=args.backend, executor=executor)
        ablations = run_ablations(prep, n_frames=args.frames, executor=executor) if args.ablations else None
    print(format_report(result, ablations))
    if args.json is not None:
        write_json_atomic(args.json, to_json(result, ablations), overwrite=args.force)
        print(f"wrote {args.json}")
    if args.rrd is not None:
        from estim.flights.recording import write_flights_recording
        from estim.recording import viewer_hint

        path = write_flights_recording(_staged(args.rrd, args.force), data, result)
        print(f"wrote {args.rrd} ({path.stat().st_size / 1024:.0f} KiB); {viewer_hint(args.rrd)}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    out = args.out_dir
    if out.exists() and not out.is_dir():
        raise EstimError(f"--out-dir {out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EstimError(f"--out-dir {out}: cannot make the folder: {exc.strerror or exc}") from None
    argv = ["--scenario", "lund2002", "--rrd", str(out / "catch.rrd"), "--json", str(out / "catch.json"), "--force"]
    return _cmd_catch(build_parser().parse_args(["catch", *argv] + (["--spawn"] if args.spawn else [])))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="estim", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("scenarios", help="list the built-in scenarios")
    _add_dataset_parser(sub)
    view = sub.add_parser("view", help="write a Rerun recording of a dataset (or open the viewer)")
    view.add_argument("file", type=Path, help="dataset file (.npz)")
    view.add_argument("--rrd", type=Path, help="recording to write (.rrd)")
    view.add_argument("--spawn", action="store_true", help="also open the Rerun viewer")
    view.add_argument("--force", action="store_true", help="overwrite an existing recording")
    bench = sub.add_parser("bench", help="benchmarks (measured, not asserted)")
    bsub = bench.add_subparsers(dest="bench_command", required=True)
    for name, text in (("sim", "rendering, analytic detection and triangulation throughput"),
                       ("estimators", "ballistic estimators: cost per update and batch smoothing growth"),
                       ("jacnet", "Jacobian network: lookup + Newton step, fits, storage"),
                       ("geometry", "projection, undistortion and triangulation against OpenCV")):
        b = bsub.add_parser(name, help=text)
        b.add_argument("--json", type=Path, help="also write the numbers as JSON")
        b.add_argument("--force", action="store_true", help="overwrite an existing --json file")
        b.add_argument("--quick", action="store_true", help="fewer repetitions and smaller cases (a smoke test)")
    cmp_ = sub.add_parser("compare", help="every ballistic estimator on the same seeded throws")
    cmp_.add_argument("scenario", help="built-in scenario name or a .toml path")
    cmp_.add_argument("--throws", type=int, default=20, help="number of seeded throws (default 20)")
    cmp_.add_argument("--seed", type=int, default=0)
    mode = cmp_.add_mutually_exclusive_group()
    mode.add_argument("--render", dest="mode", action="store_const", const="render")
    mode.add_argument("--analytic", dest="mode", action="store_const", const="analytic")
    cmp_.add_argument("--sigma-px", type=float, help="override the scenario's pixel noise [px]")
    cmp_.add_argument("--estimators", help="estimator names <backend>[_drag][_spin] or rows of the default table "
                      "(e.g. gtsam_known_drag), comma-separated (default: every one that fits the scenario)")
    cmp_.add_argument("--json", type=Path, help="write the results as JSON")
    cmp_.add_argument("--rrd", type=Path, help="write a Rerun recording of the first throw")
    cmp_.add_argument("--force", action="store_true", help="overwrite existing outputs")
    cmp_.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_executor_options(cmp_)
    catch = sub.add_parser("catch", help="catch a thrown ball: cameras, estimator, arm, in closed loop")
    catch.add_argument("--scenario", default="lund2002", help="built-in scenario name or .toml path")
    catch.add_argument("--estimator", help="estimator name(s) <backend>[_drag][_spin], comma-separated; batch ones "
                       "are re-run on the frames so far (default: the best for the scenario: isam2, or ukf_drag "
                       "with drag)")
    catch.add_argument("--seed", type=int, default=0)
    catch.add_argument("--throws", type=int, default=1, help="number of seeded throws (a Monte Carlo when > 1)")
    cmode = catch.add_mutually_exclusive_group()
    cmode.add_argument("--render", dest="mode", action="store_const", const="render",
                       help="detect in rendered images (default for one throw)")
    cmode.add_argument("--analytic", dest="mode", action="store_const", const="analytic",
                       help="projected detections with the scenario's noise (default for --throws > 1)")
    catch.add_argument("--json", type=Path, help="write `caught` per throw and `catch_rate` per estimator")
    catch.add_argument("--rrd", type=Path, help="write a Rerun recording of the (first) throw")
    catch.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    catch.add_argument("--force", action="store_true", help="overwrite existing outputs")
    catch.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_executor_options(catch)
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
    _add_executor_options(jac)  # the grid measurement and the Table I / bump runs
    jsub = jac.add_subparsers(dest="jacnet_command")
    tower = jsub.add_parser("tower", help="towers of blocks built from vision alone (Valencia 1996, section 5)")
    tower.add_argument("--blocks", type=int, default=4, help="blocks per tower (default 4)")
    tower.add_argument("--runs", type=int, default=5, help="seeded towers (default 5)")
    tower.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    tower.add_argument("--json", type=Path, help="write the runs as JSON")
    tower.add_argument("--rrd", type=Path, help="write a Rerun recording of the first tower")
    tower.add_argument("--force", action="store_true", help="overwrite existing outputs")
    tower.add_argument("--quiet", action="store_true", help="no progress lines")
    learn = jsub.add_parser("learn", help="learning on against off after the paper's camera bump")
    learn.add_argument("--positionings", type=int, default=60, help="targets after the bump (default 60)")
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--json", type=Path, help="write both curves as JSON")
    learn.add_argument("--force", action="store_true", help="overwrite existing outputs")
    sweep = sub.add_parser("sweep", help="catch rate and crossing RMSE against one or two design parameters")
    sweep.add_argument("scenario", help="built-in scenario name or a .toml path")
    sweep.add_argument("--vary", action="append", required=True, metavar="NAME=V1,V2,...",
                       help="a swept parameter and its values (once or twice): sigma_px, rate_hz, baseline_m, "
                       "latency_s, outlier_probability")
    sweep.add_argument("--throws", type=int, default=50, help="seeded throws per grid point (default 50)")
    sweep.add_argument("--seed", type=int, default=0)
    sweep.add_argument("--estimator", help="online estimator (default: the best for the scenario)")
    smode = sweep.add_mutually_exclusive_group()
    smode.add_argument("--render", dest="mode", action="store_const", const="render")
    smode.add_argument("--analytic", dest="mode", action="store_const", const="analytic",
                       help="projected detections with the scenario's noise (default)")
    sweep.add_argument("--csv", type=Path, help="write one row per grid point")
    sweep.add_argument("--png", type=Path, help="write the figure (confidence bands: Wilson, bootstrap)")
    sweep.add_argument("--rrd", type=Path, help="write a Rerun recording of the curves")
    sweep.add_argument("--json", type=Path, help="write the points as JSON")
    sweep.add_argument("--force", action="store_true", help="overwrite existing outputs")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_executor_options(sweep)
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
    _add_executor_options(flights)
    demo = sub.add_parser("demo", help="the main job: `estim catch` of lund2002 with its recording in out/")
    demo.add_argument("--out-dir", type=Path, default=Path("out"), help="where to write (default ./out; rewritten)")
    demo.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    return parser


_COMMANDS = {
    ("scenarios", None): _cmd_scenarios,
    ("dataset", "make"): _cmd_dataset_make,
    ("dataset", "info"): _cmd_dataset_info,
    ("view", None): _cmd_view,
    ("bench", "sim"): _cmd_bench,
    ("bench", "estimators"): _cmd_bench,
    ("bench", "jacnet"): _cmd_bench,
    ("bench", "geometry"): _cmd_bench,
    ("compare", None): _cmd_compare,
    ("catch", None): _cmd_catch,
    ("jacnet", None): _cmd_jacnet,
    ("jacnet", "tower"): _cmd_jacnet_tower,
    ("jacnet", "learn"): _cmd_jacnet_learn,
    ("sweep", None): _cmd_sweep,
    ("flights", None): _cmd_flights,
    ("demo", None): _cmd_demo,
}


def _cli_words(message: str) -> str:
    """A library message in the words of the command line, on one line."""
    message = message.replace("pass overwrite=True (CLI: --force)", "add --force")
    message = message.replace("pass overwrite=True", "add --force").replace("overwrite=True", "--force")
    return " ".join(line.strip() for line in message.splitlines() if line.strip())


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command. A user error prints one line ``estim: error: ...`` and returns 2; Ctrl-C
    returns 130 and SIGTERM exits 143, both leaving no output half-written."""
    global _OUTPUTS
    args = build_parser().parse_args(argv)
    sub = (getattr(args, "dataset_command", None) or getattr(args, "bench_command", None)
           or getattr(args, "jacnet_command", None))
    try:
        with sigterm_raises(), contextlib.ExitStack() as outputs:
            _OUTPUTS = outputs
            _check_common_args(args)
            return _COMMANDS[(args.command, sub)](args)
    except OutputExistsError as exc:
        print(f"estim: error: {exc.path} already exists; add --force to overwrite it", file=sys.stderr)
        return 2
    except EstimError as exc:
        print(f"estim: error: {_cli_words(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("estim: interrupted; no output was left half-written", file=sys.stderr)
        return 130
    except OSError as exc:  # a disk full, a file vanished: the user's to fix, not a traceback
        where = f": {exc.filename}" if exc.filename else ""
        print(f"estim: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    finally:
        _OUTPUTS = None


if __name__ == "__main__":
    sys.exit(main())
