"""A design sweep as a Rerun recording: its curves over the grid, its table and its figure.

Entities (under ``sweep``):

=====================================  ==================================================
``sweep/catch_rate_pct/<line>``        catch rate [%] of each point of one line
``sweep/catch_rate_pct/<line>/ci95``   its 95 % Wilson interval (two series: low, high)
``sweep/crossing_rmse_mm/<line>``      crossing RMSE [mm] (points with a prediction only)
``sweep/table``                        `SweepResult.table` as a text document
``sweep/figure``                       the figure as a PNG, when one is given
=====================================  ==================================================

A line is one value of the second parameter (``<name>=<value>``), or ``all`` when the
sweep has one line (one parameter, or a second with one value): the lines of the figure. The curves run over the first
parameter's index on the sequence timeline ``<parameter>_index``; everything else is
static.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from estim.recording.streams import recording_to

if TYPE_CHECKING:
    from estim.evaluation.sweep import SweepResult

SWEEP_ENTITY = "sweep"
SWEEP_CATCH_RATE_ENTITY = "sweep/catch_rate_pct"
SWEEP_RMSE_ENTITY = "sweep/crossing_rmse_mm"
SWEEP_FIGURE_ENTITY = "sweep/figure"
SWEEP_TABLE_ENTITY = "sweep/table"


def sweep_timeline(result: SweepResult) -> str:
    """The sequence timeline of a sweep's curves: ``<first parameter>_index``."""
    return f"{result.parameters[0]}_index"


def sweep_lines(result: SweepResult) -> list[str]:
    """The names of the sweep's lines: ``<second parameter>=<value>`` each, or ``["all"]`` when there is one line."""
    n2 = len(result.grids[1]) if len(result.parameters) == 2 else 1
    if n2 == 1:
        return ["all"]
    return [f"{result.parameters[1]}={v:g}" for v in result.grids[1]]


def sweep_blueprint(result: SweepResult) -> rrb.Blueprint:
    """The layout of a sweep: the two curves on the left, the figure and the table on the right."""
    timeline = sweep_timeline(result)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.TimeSeriesView(origin=SWEEP_CATCH_RATE_ENTITY, name=f"catch rate [%] vs {timeline}"),
                         rrb.TimeSeriesView(origin=SWEEP_RMSE_ENTITY, name=f"crossing RMSE [mm] vs {timeline}")),
            rrb.Vertical(rrb.Spatial2DView(origin=SWEEP_FIGURE_ENTITY, name="figure (95 % intervals)"),
                         rrb.TextDocumentView(origin=SWEEP_TABLE_ENTITY, name="table")),
        ),
        collapse_panels=True,
    )


def log_sweep(rec: rr.RecordingStream, result: SweepResult, *, png: bytes | None = None) -> None:
    """Log a sweep into `rec` (the module docstring lists the entities).

    Parameters
    ----------
    rec : rerun.RecordingStream
        An open stream (`estim.recording.new_recording` with its outputs set).
    result : estim.evaluation.sweep.SweepResult
        The finished sweep; its points in grid order (the last parameter varies fastest).
    png : bytes, optional
        The sweep's figure, PNG-encoded, logged as an image.
    """
    import matplotlib

    timeline = sweep_timeline(result)
    lines = sweep_lines(result)
    n2 = len(lines)
    colors = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.9, n2))[:, :3]  # the figure's colours
    for j, line in enumerate(lines):
        rgb = tuple(int(255 * c) for c in colors[j])
        rate, band, rmse = (f"{SWEEP_CATCH_RATE_ENTITY}/{line}", f"{SWEEP_CATCH_RATE_ENTITY}/{line}/ci95",
                            f"{SWEEP_RMSE_ENTITY}/{line}")
        rec.log(rate, rr.SeriesLines(names=f"catch rate, {line}", colors=rgb, widths=2), static=True)
        rec.log(band, rr.SeriesLines(names=[f"{line} 95 % low", f"{line} 95 % high"], colors=[rgb, rgb],
                                     widths=[0.5, 0.5]), static=True)
        rec.log(rmse, rr.SeriesLines(names=f"RMSE, {line}", colors=rgb, widths=2), static=True)
        for i in range(len(result.grids[0])):
            p = result.points[i * n2 + j]
            rec.set_time(timeline, sequence=i)
            rec.log(rate, rr.Scalars([100 * p.catch_rate]))
            rec.log(band, rr.Scalars([100 * p.catch_rate_ci[0], 100 * p.catch_rate_ci[1]]))
            if p.n_predicted:
                rec.log(rmse, rr.Scalars([1e3 * p.crossing_rmse_m]))
    rec.log(SWEEP_TABLE_ENTITY, rr.TextDocument(result.table(), media_type="text/plain"), static=True)
    if png is not None:
        rec.log(SWEEP_FIGURE_ENTITY, rr.EncodedImage(contents=png, media_type="image/png"), static=True)


def write_sweep_recording(path: str | Path, result: SweepResult, *, png: bytes | None = None,
                          overwrite: bool = False) -> Path:
    """Write a sweep's recording (`log_sweep`, `sweep_blueprint`) to an ``.rrd`` file.

    The file appears under `path` only once it is complete (`estim.recording.recording_to`);
    its recording id is ``sweep-<scenario>-seed<seed>``, so the same sweep gives the same file.

    Returns
    -------
    Path
        The written file.
    """
    with recording_to(path, blueprint=sweep_blueprint(result), overwrite=overwrite,
                      recording_id=f"sweep-{result.scenario}-seed{result.seed}") as rec:
        log_sweep(rec, result, png=png)
    return Path(path)
