"""Gross outliers in one camera's image track (`image_outliers`): a false detection is suspect, the
frames next to a bounce's kink are not, and a noise figure set too low does not make every frame
suspect."""

from __future__ import annotations

import numpy as np
import pytest

from estim.ballistic.image_outliers import MIN_FRAMES, suspect_frames, whitened_residuals

T = np.arange(16) * 0.04          # 25 Hz


def _bouncing_track(rng: np.random.Generator, sigma_px: float) -> np.ndarray:
    """An image path like a bounce seen from the side: u steady, v falling then rising, the kink
    between frames 9 and 10 (a jump of 60 px/frame in v's rate), plus noise."""
    t_b = 0.5 * (T[9] + T[10])
    u = 100.0 + 900.0 * T + 150.0 * T * T
    v = np.where(T < t_b, 200.0 + 400.0 * T + 700.0 * T**2,
                 200.0 + 400.0 * t_b + 700.0 * t_b**2 + (400.0 + 1400.0 * t_b - 1500.0) * (T - t_b) + 700.0 * (T - t_b) ** 2)
    return np.stack([u, v], axis=1) + rng.normal(scale=sigma_px, size=(T.size, 2))


@pytest.mark.parametrize("seed", range(5))
def test_a_clean_track_with_a_bounce_has_no_suspect(seed):
    uv = _bouncing_track(np.random.default_rng(seed), 2.0)
    assert not suspect_frames(T, uv, 2.0).any()


@pytest.mark.parametrize("index", [0, 3, 9, 10, 15])
def test_a_false_detection_is_suspect_wherever_it_falls(index):
    """At either end, and on either side of the kink."""
    uv = _bouncing_track(np.random.default_rng(1), 2.0)
    uv[index] += [180.0, -140.0]
    suspect = suspect_frames(T, uv, 2.0)
    assert suspect[index]
    # its neighbours may lose their own stretches to it, at most those two frames of each side
    assert suspect.sum() <= 3


def test_two_false_detections_are_both_suspect():
    uv = _bouncing_track(np.random.default_rng(2), 2.0)
    uv[4] = [700.0, 50.0]
    uv[12] = [20.0, 500.0]
    assert set(np.flatnonzero(suspect_frames(T, uv, 2.0))) == {4, 12}


def test_a_noise_figure_too_low_does_not_make_every_frame_suspect():
    """Detections with 4 px of noise, sigma given as 0.5 px: the track's own typical residual sets
    the scale."""
    uv = _bouncing_track(np.random.default_rng(3), 4.0)
    assert not suspect_frames(T, uv, 0.5).any()
    uv[6] += [300.0, 0.0]
    assert np.flatnonzero(suspect_frames(T, uv, 0.5)).tolist() == [6]


def test_short_tracks_and_bad_noise_have_no_suspects():
    uv = _bouncing_track(np.random.default_rng(4), 2.0)
    uv[1] += 500.0
    assert not suspect_frames(T[:MIN_FRAMES - 1], uv[:MIN_FRAMES - 1], 2.0).any()
    for sigma in (0.0, -1.0, float("nan")):
        assert not suspect_frames(T, uv, sigma).any()


def test_whitened_residuals_are_unit_scale_on_pure_noise():
    """On a quadratic path (no model error) each residual is whitened by the prediction's spread:
    the median over many frames is the median of a 2-D standard normal's radius."""
    t = np.arange(400) * 0.01
    uv = np.stack([3.0 + 50.0 * t, 1.0 - 20.0 * t * t], axis=1) + np.random.default_rng(5).normal(scale=1.5, size=(400, 2))
    d = whitened_residuals(t, uv, 1.5)
    # the smallest of six predictions is below one prediction's median, yet of the same order
    assert 0.3 < np.median(d) < 1.1774
