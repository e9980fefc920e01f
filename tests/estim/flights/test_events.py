"""The scored event: our reading of the measured flights reproduces the published statuses and times."""

from __future__ import annotations

import numpy as np

from estim.flights.events import CROSSING_Z_M, measured_events


def test_statuses_and_crossing_times_match_the_published_ones(tt_data):
    published = tt_data.scores_of("Hybrid-GP")
    dt = []
    for shot in tt_data.evaluated:
        ev = measured_events(shot.track)
        pub = published[shot.shot_id]
        assert ev.status == pub.status, shot.shot_id
        if ev.status == "ok":
            dt.append(ev.crossing_t_s - pub.crossing_t_s)
            assert ev.crossing_p_world[2] == CROSSING_Z_M
            assert shot.track.t_s[ev.bounce_index] < ev.crossing_t_s
    assert len(dt) == 158
    assert np.abs(dt).max() < 5.1e-5  # the published times have 4 decimals
