"""The `estim` command line: datasets, recordings, comparisons, the catch, benchmarks and the demo.

    estim scenarios                                   list the built-in scenarios
    estim estimators [--markdown]                     the backends, what each can do, every estimator name
    estim dataset make SCENARIO --out FILE [--seed N] [--throws N] [--render | --analytic] [--images] [--force]
    estim dataset info FILE                           what a dataset file holds
    estim view FILE --rrd OUT.rrd [--spawn] [--force] a Rerun recording of a dataset
    estim compare SCENARIO [--throws N] [--seed S] [--estimators E,...] [--clock-offsets-ms M] [--json OUT] [--rrd OUT]
                                                      every ballistic estimator vs truth and the bound
    estim bench sim [--json OUT]                      rendering, detection and triangulation speed
    estim bench estimators [--json OUT]               cost per update, batch smoothing growth
    estim bench jacnet [--json OUT]                   Jacobian-network lookup, fit and storage
    estim bench geometry [--json OUT]                 camera model and triangulation vs OpenCV
    estim bench bounce [--json OUT]                   tracking through a bounce: update and batch cost
    estim track --rig FILE... --detections FILE [--estimator E] [--table z=Z] [--plane y=Y]
                [--time-offsets zero|estimate] [--json OUT] [--rrd OUT]
                                                      one flight of your own detections: trajectory, bounces, crossing
    estim catch [--scenario S] [--estimator E] [--seed N] [--throws N] [--json OUT] [--rrd OUT] [--spawn]
                                                      the closed loop: catch a thrown ball with the arm
    estim design rig [--scenario S] [--cameras N] [--objective O] [--region BOX] [--json OUT] [--out RIG] [--rrd OUT]
                                                      camera poses of the smallest Cramér-Rao bound of the catch
    estim jacnet [--fit F] [--seed N] [--render] [--quick] [--workers N] [--json OUT] [--rrd OUT]
                                                      the network of Jacobians: the paper's Tables I, II, bump
    estim jacnet tower [--blocks N] [--runs R] [--seed S] [--json OUT] [--rrd OUT] [--force]
                                                      towers of blocks from vision alone (pixels, motor counts)
    estim jacnet learn [--positionings N] [--seed S] [--json OUT]
                                                      the learning network against the fixed one after a bump
    estim sweep SCENARIO --vary NAME=V1,V2,... [--throws N] [--csv OUT] [--png OUT] [--rrd OUT] [--json OUT]
                                                      catch rate and crossing RMSE against design parameters
    estim flights table-tennis [--frames N] [--backend B] [--ablations] [--json OUT] [--rrd OUT]
                                                      real flights: 5-fold CV against the published predictors
    estim flights evaluate FILE [--table auto|z=Z] [--window-s S | --frames N] [--z-cross-m Z] [--json OUT]
                                                      the same on any file of recorded flights (points format)
    estim flights learn FILE --out PRIORS.json / estim flights predict --priors PRIORS.json FILE
    estim demo [--out-dir out] [--force]              the main job: `estim catch` of lund2002 into out/

A package of its own, beside `estim` and `sim`: `estim` never imports the simulator, and
the commands that need only `estim` (`flights`, `track`, `bench estimators`, `bench geometry`,
`bench jacnet`, `bench bounce`) import neither `sim` nor pybullet; the others import `sim` when they run.
Modules: `app` (the parser and `main`), `args` (the parser class and the arguments several
commands share), `outputs` (output files checked before a run, staged, published on
success) and `commands` (one module per command, each thin over library calls).

Errors the user can fix (a bad scenario field, an existing output file, a corrupt
dataset) print one line ``estim: error: ...`` with the library's own message and exit
with status 2; Ctrl-C exits 130, SIGTERM 143, leaving no output half-written.
"""

from estim_cli.app import main

__all__ = ["main"]
