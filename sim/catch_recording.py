"""The Rerun recording of `estim catch --rrd`: one throw, caught by each estimator of a run.

The simulator's side of `estim.recording.write_catch_recording`: the columns of the
`sim.catch.CatchResult` frames (predictions, errors, the arm each estimator drove).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.analytic import pixel_track
from sim.catch import CatchResult
from sim.scenario import Scenario

__all__ = ["record_catch"]


def record_catch(path: Path | None, scenario: Scenario, results: CatchResult | list[CatchResult], *,
                 overwrite: bool = False, spawn: bool = False) -> Path | None:
    """`out/catch.rrd`: one throw caught by each estimator of `results` (the same throw, one result per
    estimator): images with detections, the true ball and crossing, each estimator's predicted crossing with
    its 3-sigma ellipsoid (3-D and in the catch-plane view), its error, the thesis baseline's error, and the
    arm each estimator drove (`estim.recording.write_catch_recording`); on a table-tennis scenario also the
    table, each frame's predicted path through the bounce and the predicted bounce
    (`sim.catch_recording_table`)."""
    from estim import recording

    results = [results] if isinstance(results, CatchResult) else list(results)
    if scenario.table_spec is not None:  # the table, the predicted paths through the bounce
        from sim.catch_recording_table import record_table_catch

        return record_table_catch(path, scenario, results, overwrite=overwrite, spawn=spawn)
    first, n = results[0], scenario.n_frames
    track = pixel_track(np.array([f.t_s for f in first.frames[:n]]), np.array([f.uv_px for f in first.frames[:n]]))

    def column(result: CatchResult, key: str) -> np.ndarray:
        return np.array([getattr(f, key) for f in result.frames])

    series, arms = [], {}
    for r in results:
        frames, t = column(r, "frame"), column(r, "t_s")
        series.append(recording.EstimateSeries(r.estimator, frames, t, column(r, "crossing_error_m"),
                                               column(r, "predicted_crossing"), column(r, "predicted_cov")))
        arms[r.estimator] = recording.ArmSeries(frames, t, column(r, "link_world"), column(r, "capture_world"),
                                                column(r, "target_world"), column(r, "arm_to_target_m"))
    if "thesis" not in arms and len(scenario.cameras) == 2:  # the thesis baseline (stereo only): its error only
        series.append(recording.EstimateSeries("thesis", column(first, "frame"), column(first, "t_s"),
                                               column(first, "thesis_error_m")))
    names = "-".join(r.estimator for r in results)
    return recording.write_catch_recording(
        path, scenario.rig, scenario.catch_plane, track, column(first, "ball_world")[:n], first.true_crossing,
        series, images=first.images, capture_radius_m=first.capture_radius_m, ball_radius_m=scenario.ball.radius_m,
        arms=arms, recording_id=f"catch-{scenario.name}-seed{first.seed}-{names}", overwrite=overwrite, spawn=spawn)
