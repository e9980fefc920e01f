"""``estim flights``: real measured flights, the bundled table-tennis benchmark and any file of recorded flights.

    estim flights table-tennis [--frames N | --window-s S] [--backend B] [--ablations] [--json OUT] [--rrd OUT]
    estim flights evaluate FILE [--table auto|z=Z] [--frames N | --window-s S] [--z-cross-m Z] [--folds K]
                                [--seed S] [--json OUT] [--rrd OUT]
    estim flights learn FILE --out PRIORS.json [--table auto|z=Z] [--frames N | --window-s S] [--z-cross-m Z]
    estim flights predict --priors PRIORS.json FILE [--json OUT] [--rrd OUT]

FILE is a points file (`estim.io.load_detections`: ``t_s, x_m, y_m, z_m, shot_id``, CSV or
Parquet) in a frame whose z is up (docs/flights.md). ``table-tennis`` is ``evaluate`` on the
bundled data with its own folds and crossing height (z = 0.25 m). Needs only estim: it imports
neither `sim` nor pybullet.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from estim.errors import EstimError
from estim.validation import as_float, as_int
from estim_cli.args import Subcommands, add_executor_options, executor
from estim_cli.outputs import Outputs

MAX_FRAMES = 60
MAX_WINDOW_S = 2.0
_TABLE = re.compile(r"\s*z\s*=\s*(\S+)\s*\Z")


def add_parser(sub: Subcommands) -> None:
    """Add ``estim flights table-tennis | evaluate | learn | predict``."""
    flights = sub.add_parser("flights", help="real measured flights: the table-tennis benchmark, or any file of "
                             "recorded flights (k-fold CV, learn priors, predict)")
    fsub = flights.add_subparsers(dest="flights_command", required=True)

    tt = fsub.add_parser("table-tennis", help="the bundled 167 shots at 125 Hz: 5-fold CV against the published "
                         "predictors")
    _window_options(tt)
    _backend_option(tt)
    tt.add_argument("--ablations", action="store_true",
                    help="also run no priors / drag only / no table fit / no calibration (vectorised LM)")
    tt.add_argument("--data", type=Path, help="folder of the CSV files (default: the copy shipped with estim)")
    tt.add_argument("--seed", type=int, default=0, help="seed of the paired bootstrap against the published "
                    "predictors (default 0)")
    _output_options(tt, rrd=True)
    add_executor_options(tt)
    tt.set_defaults(run=run_table_tennis)

    ev = fsub.add_parser("evaluate", help="k-fold CV on a points file of recorded flights (t_s, x_m, y_m, z_m, "
                         "shot_id)")
    ev.add_argument("file", type=Path, help="points file (CSV, or Parquet for .parquet), z up")
    _data_options(ev)
    ev.add_argument("--folds", type=int, default=5, help="cross-validation folds (default 5)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the shots' split into folds (default 0; 5 folds "
                    "and seed 0 on the bundled data written as a points file are its own folds)")
    _backend_option(ev)
    _output_options(ev, rrd=True)
    add_executor_options(ev)
    ev.set_defaults(run=run_evaluate)

    le = fsub.add_parser("learn", help="learn priors from every shot of a points file")
    le.add_argument("file", type=Path, help="points file (CSV, or Parquet for .parquet), z up")
    le.add_argument("--out", type=Path, required=True, help="the priors file to write (.json)")
    _data_options(le)
    le.add_argument("--force", action="store_true", help="overwrite an existing priors file")
    le.add_argument("--quiet", action="store_true", help="print only the file written")
    le.set_defaults(run=run_learn)

    pr = fsub.add_parser("predict", help="predict the crossing of every shot of a points file with learned priors")
    pr.add_argument("file", type=Path, help="points file (CSV, or Parquet for .parquet), in the priors' frame")
    pr.add_argument("--priors", type=Path, required=True, help="a priors file of `estim flights learn`")
    _backend_option(pr)
    _output_options(pr, rrd=True)
    pr.set_defaults(run=run_predict)


def _window_options(p: argparse.ArgumentParser) -> None:
    win = p.add_mutually_exclusive_group()
    win.add_argument("--frames", type=int, help="frames each prediction sees (default 20)")
    win.add_argument("--window-s", type=float, metavar="S",
                     help="or the seconds from a flight's first frame each prediction sees (any rate alike)")


def _data_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--table", default="auto", metavar="auto|z=Z", help="the table: found from the bounces (auto, "
                   "default) or level with its playing surface at z = Z [m]")
    _window_options(p)
    p.add_argument("--z-cross-m", type=float, metavar="Z", help="the crossing height, a z of the file's frame [m] "
                   "(default 0.25 above the table's playing surface)")


def _backend_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", default="gtsam", choices=("gtsam", "lm", "ukf"),
                   help="MAP fit: GTSAM factor graph (default), vectorised LM (fast), or filterpy UKF")


def _output_options(p: argparse.ArgumentParser, *, rrd: bool) -> None:
    p.add_argument("--json", type=Path, help="write per-shot predictions and the summary as JSON")
    if rrd:
        p.add_argument("--rrd", type=Path, help="write a Rerun recording of every predicted shot")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _window(args: argparse.Namespace) -> tuple[int | None, float | None]:
    """(n_frames, window_s) of --frames / --window-s, checked."""
    if args.window_s is not None:
        s = as_float(args.window_s, "--window-s [s]", positive=True)
        if s > MAX_WINDOW_S:
            raise EstimError(f"--window-s must be at most {MAX_WINDOW_S:g} s (the flight before its bounce), got {s:g}")
        return None, s
    return as_int(20 if args.frames is None else args.frames, "--frames", min=4, max=MAX_FRAMES), None


def _table(text: str):  # -> "auto" | estim.Table
    from estim.flights.benchmark import given_table

    if text.strip() == "auto":
        return "auto"
    m = _TABLE.match(text)
    if not m:
        raise EstimError(f"--table must be auto or z=Z (a level table, playing surface at height Z [m]), got {text!r}")
    try:
        z = float(m.group(1))
    except ValueError:
        raise EstimError(f"--table z= must be a number [m], got {m.group(1)!r}") from None
    if not math.isfinite(z):
        raise EstimError(f"--table z= must be finite [m], got {m.group(1)!r}")
    return given_table(z)


def _z_cross(args: argparse.Namespace) -> float | None:
    return None if args.z_cross_m is None else as_float(args.z_cross_m, "--z-cross-m [m]")


def _write_rrd(outputs: Outputs, path: Path | None, data, result, table) -> None:
    if path is None:
        return
    from estim.recording.flights import write_flights_recording

    write_flights_recording(outputs.staged(path), data, result, table=table)
    outputs.say_recording(path)


def run_table_tennis(args: argparse.Namespace, outputs: Outputs) -> int:
    """Run `estim.flights.benchmark.run_benchmark` on the bundled data (and the ablations), print
    `format_report`, write --json (`to_json`) and --rrd."""
    from estim.flights.benchmark import format_report, prepare, run_ablations, run_benchmark, to_json
    from estim.io.flights import load_table_tennis
    from estim.parallel import executor_scope

    n_frames, window_s = _window(args)
    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    data = load_table_tennis(args.data)
    prep = prepare(data)
    with executor_scope(executor(args)) as spec:  # one cluster for the benchmark and the ablations
        result = run_benchmark(prep, n_frames=n_frames, window_s=window_s, backend=args.backend, executor=spec,
                               progress=not args.quiet, seed=args.seed)
        ablations = (run_ablations(prep, n_frames=n_frames, window_s=window_s, executor=spec, seed=args.seed)
                     if args.ablations else None)
    print(format_report(result, ablations))
    outputs.write_json(args.json, to_json(result, ablations))
    _write_rrd(outputs, args.rrd, data, result, None)
    return 0


def _load(path: Path, n_folds: int | None = None, seed: int = 0):
    from estim.flights.benchmark import with_folds
    from estim.io.flights import load_recorded_flights

    data = load_recorded_flights(path)
    return data if n_folds is None else with_folds(data, n_folds, seed)


def run_evaluate(args: argparse.Namespace, outputs: Outputs) -> int:
    """k-fold CV (`run_benchmark`) on a points file: print `format_report`, write --json and --rrd."""
    from estim.flights.benchmark import format_report, prepare, run_benchmark, to_json

    n_frames, window_s = _window(args)
    table = _table(args.table)
    z_cross = _z_cross(args)
    n_folds = as_int(args.folds, "--folds", min=2)
    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    data = _load(args.file, n_folds, args.seed)
    prep = prepare(data, table=table, z_cross_m=z_cross)
    result = run_benchmark(prep, n_frames=n_frames, window_s=window_s, backend=args.backend, executor=executor(args),
                           progress=not args.quiet)
    result.summary["fold_seed"] = args.seed
    print(format_report(result))
    outputs.write_json(args.json, to_json(result))
    _write_rrd(outputs, args.rrd, data, result, prep.table)
    return 0


def run_learn(args: argparse.Namespace, outputs: Outputs) -> int:
    """Priors from every shot of a points file (`learn_priors`), saved with `save_priors`."""
    from estim.flights.benchmark import learn_priors, preparation_summary, prepare
    from estim.flights.priors_file import SavedPriors, save_priors

    n_frames, window_s = _window(args)
    table = _table(args.table)
    z_cross = _z_cross(args)
    outputs.check(args.out, "--out", ".json")
    data = _load(args.file)
    prep = prepare(data, table=table, z_cross_m=z_cross)
    priors = learn_priors(prep, n_frames=n_frames, window_s=window_s)
    save_priors(SavedPriors(priors, n_frames, window_s, prep.z_cross_m, prep.table_given, str(args.file)),
                outputs.staged(args.out))                       # published when the command succeeds
    if not args.quiet:
        fits = preparation_summary(prep)["whole_flight_fits"]
        why = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in fits["skipped"].items()) or "none"
        print(f"{data}: priors from {len(priors.shot_ids)} shots' whole-flight fits (skipped: {why}); crossing "
              f"z = {prep.z_cross_m:.3f} m; each prediction sees "
              + (f"the first {n_frames} frames" if window_s is None else f"the first {window_s:g} s"))
    print(f"wrote {args.out}")
    return 0


def run_predict(args: argparse.Namespace, outputs: Outputs) -> int:
    """Predict every shot of a points file with saved priors (`predict_all`): print the report, write --json and --rrd."""
    from estim.flights.benchmark import format_report, predict_all, prepare, to_json
    from estim.flights.priors_file import load_priors

    outputs.check(args.json, "--json", ".json")
    outputs.check(args.rrd, "--rrd", ".rrd")
    saved = load_priors(args.priors)
    data = _load(args.file)
    table = saved.priors.table.with_bounce(saved.priors.bounce)
    prep = prepare(data, table=table, z_cross_m=saved.z_cross_m)
    result = predict_all(prep, saved.priors, n_frames=saved.n_frames, window_s=saved.window_s, backend=args.backend)
    print(format_report(result))
    outputs.write_json(args.json, to_json(result))
    _write_rrd(outputs, args.rrd, data, result, table)
    return 0
