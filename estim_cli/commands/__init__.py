"""One module per command of `estim`, each with ``add_parser(sub)``; none imports `sim` on import.

`scenarios`, `estimators`, `dataset` (make, info), `rig` (show, view), `view`, `track`, `compare`, `bench` (sim,
estimators, jacnet, geometry), `catch`, `design` (rig), `jacnet` (the experiments, tower, learn), `sweep`, `flights`, `demo`.
"""

from estim_cli.commands import (
    bench,
    catch,
    compare,
    dataset,
    demo,
    design,
    estimators,
    flights,
    jacnet,
    rig,
    scenarios,
    sweep,
    track,
    view,
)

__all__ = ["COMMAND_MODULES"]

# in the order `estim --help` lists them
COMMAND_MODULES = (scenarios, estimators, dataset, rig, view, track, bench, compare, catch, design, jacnet, sweep,
                   flights, demo)
